"""Where float32 is safe: pidjax's results in float32 against float64.

Every comparison runs the same controllers twice, once with float64 inputs and
once with float32 inputs (gains and plant fields; pidjax computes in the
gains' dtype, so both run in one process with ``jax_enable_x64`` on). The
controllers are the plant's Ziegler-Nichols gains (closed loop, from the
delay model under test), each gain scaled by its own factor drawn uniformly
from [0.3, 1.2]; only those the float64 run finds stable are compared, and a
controller whose stability verdict differs between the two runs counts as a
flip.

1. ``evaluate``, all five indices, on FOPDT(1, 1, L) for the delay models
   dfr2, pade (order 4) and exact, L = 0.01, 0.1, 1, 5: at the default
   sampling (dt 0.01 s, horizon 15 s), and one factor changed at a time
   (dt 0.001 s; horizon 100 s). The float32 speed-up is the ratio of the
   median wall times of repeated calls after compilation (a batch this
   small runs on one core, below pidjax's thread split).
2. ``evaluate`` on an SOPDT(1, 1, 0.5, 0.1) and an IPDT(1, 0.1), default sampling.
3. ``evaluate(response="load")`` on FOPDT(1, 1, 0.1), exact delay.
   In 1 to 3, beside the worst error over all stable controllers, the worst
   over those with Ms <= 3.
4. ``step_metrics`` (overshoot in percentage points, times in seconds and
   samples) and ``margins`` (gain and phase margin, Ms), exact delay, the
   four delays together.
5. ``sweep`` (small GA, no refinement) with ``GA(precision="float64")`` (its
   default) and ``"float32"`` (the GA in float32): the float64 value of the
   float32-tuned gains against the float64-tuned value, beside the spread
   between two seeds.

Run: python experiments/float32_safety.py [--controllers 500] [--repeats 5]
[--population 30] [--generations 40] [--output experiments/results/float32_safety.md]
"""

from __future__ import annotations

import argparse
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from _bench import RESULTS, load_average, timed  # noqa: E402

import pidjax  # noqa: E402
from pidjax.internal import delay_model_of  # noqa: E402

SEED = 0
FACTORS = (0.3, 1.2)
DELAYS = (0.01, 0.1, 1.0, 5.0)
MODELS = ("dfr2", "pade", "exact")
PADE_ORDER = 4
# (dt, horizon): the default, then one factor changed at a time.
SAMPLINGS = ((0.01, 15.0), (0.001, 15.0), (0.01, 100.0))
OTHER_PLANTS = (pidjax.SOPDT(1.0, 1.0, 0.5, 0.1), pidjax.IPDT(1.0, 0.1))
LOAD_PLANT = pidjax.FOPDT(1.0, 1.0, 0.1)
TUNE_DELAYS = (0.01, 0.1, 0.5, 1.0)
TUNE_INDICES = ("IAE", "ITAE")
# Verdicts: relative error (overshoot: percentage points / 100, the error as
# a fraction of the unit step), and for times the error in samples.
SAFE, MARGINAL = 1e-4, 1e-3
# Near the edge of stability an index is ill-conditioned: its relative
# change is its condition number times that of the inputs, which float32
# rounds to 6e-8 (the plant's fields) before any arithmetic. The worst error
# over the controllers with Ms <= WELL_CONDITIONED_MS (every tuned optimum of
# the paper's study, and any robust design) is shown beside the worst over all.
WELL_CONDITIONED_MS = 3.0
SAFE_SAMPLES, MARGINAL_SAMPLES = 1, 10
STEP_FIELDS = {
    "overshoot": "overshoot_percent",
    "rise time": "rise_time",
    "settling time": "settling_time",
    "peak time": "peak_time",
}
MARGIN_FIELDS = {"gain margin": "gain_margin", "phase margin": "phase_margin", "Ms": "ms"}
TUNING_HEADERS = [
    "L",
    "index",
    "float64",
    "float32 (own)",
    "float32 gains in float64",
    "ratio",
    "float64 seed 1 ratio",
    "float32 seed 1 ratio",
    "gains",
]
HEADERS = [
    "what",
    "setting",
    "n",
    "worst",
    f"worst, Ms <= {WELL_CONDITIONED_MS:g} (n)",
    "median",
    "worst at",
    "flips",
    "float32 speed-up",
    "verdict",
]


def cast(plant, dtype):
    """The plant with every field in ``dtype``, each rounded from its decimal
    value (a float64 run on the float32-rounded delay would lose the exact
    model's alignment of the delay to the internal step)."""
    return type(plant)(*(np.asarray(v, dtype) for v in plant))


def controllers(plant, model, n, rng):
    """``(n, *batch, 3)`` float32 gains around the plant's Ziegler-Nichols controller.

    Both runs get these float32 values (the float64 run exactly), so that the
    comparison measures the computation, not the rounding of the gains.
    """
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant, delay_model=delay_model_of(model, PADE_ORDER)))
    return (zn * rng.uniform(*FACTORS, size=(n, *zn.shape))).astype(np.float32)


def both(fn, gains, plant, repeats):
    """``fn(gains, plant)`` in float64 and in float32: (results, speed-up)."""
    runs = {}
    for dtype in (np.float64, np.float32):
        g, p = gains.astype(dtype), cast(plant, dtype)
        runs[dtype] = timed(lambda g=g, p=p: jax.block_until_ready(fn(g, p)), repeats)
    result64, result32 = runs[np.float64]["value"], runs[np.float32]["value"]
    # With x64 on, a float64 constant inside pidjax would promote the whole computation.
    assert np.asarray(result32[0]).dtype == np.float32, "the float32 run did not compute in float32"
    return result64, result32, runs[np.float64]["median_s"] / runs[np.float32]["median_s"]


def relative_error(value32, value64):
    """``|float32 - float64| / |float64|``; 0 where they are equal (infinite margins included)."""
    a, b = np.asarray(value32, np.float64), np.asarray(value64, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        error = np.abs(a - b) / np.abs(b)
    return np.where(a == b, 0.0, np.where(np.isnan(error), np.inf, error))


def verdict(worst, flips, safe=SAFE, marginal=MARGINAL):
    # A stable controller judged unstable gets the 1e10 penalty: wrong by far.
    if flips or not worst < marginal:
        return "unsafe"
    return "safe" if worst < safe else "marginal"


def row(what, setting, n, worst, median, at, flips, speedup, judged, conditioned="-"):
    return [what, setting, n, worst, conditioned, median, at, flips, f"{speedup:.2f}", judged]


def compared(errors, at, flips, what, setting, speedup, well_conditioned=None):
    """A row from ``errors (n,)``, one per controller stable in both runs; ``at``
    names the worst; ``well_conditioned`` (n,) marks those with a small Ms."""
    worst = float(errors.max())
    median = f"{np.median(errors):.2g}"
    conditioned = "-"
    if well_conditioned is not None and well_conditioned.any():
        conditioned = f"{float(errors[well_conditioned].max()):.2g} ({int(well_conditioned.sum())})"
    judged = verdict(worst, flips)
    return row(what, setting, errors.size, f"{worst:.2g}", median, at, flips, speedup, judged, conditioned)


def index_row(what, setting, plant, model, rng, args, response="setpoint", **sampling):
    gains = controllers(plant, model, args.controllers, rng)

    loop = pidjax.Loop(delay_model_of(model, PADE_ORDER), **sampling)

    def run(g, p):
        return pidjax.evaluate(g, p, loop=loop, response=response)

    r64, r32, speedup = both(run, gains, plant, args.repeats)
    stable64, stable32 = np.asarray(r64.stable), np.asarray(r32.stable)
    both_stable = stable64 & stable32
    errors = np.stack([relative_error(getattr(r32, k), getattr(r64, k)) for k in pidjax.INDEX_NAMES])
    errors = errors[:, both_stable]
    at = pidjax.INDEX_NAMES[int(np.argmax(errors.max(axis=1)))].upper()
    flips = int(np.sum(stable64 != stable32))
    # Ms does not depend on the sampling: the loop's delay model alone.
    ms = np.asarray(pidjax.margins(gains.astype(np.float64), plant, loop=pidjax.Loop(loop.delay_model)).ms)
    ms = ms[both_stable]
    # Each row's programs are its own: freed, as the hundreds of them had
    # exhausted LLVM's code memory before the last rows.
    jax.clear_caches()
    return compared(errors.max(axis=0), at, flips, what, setting, speedup, ms <= WELL_CONDITIONED_MS)


def index_rows(rng, args):
    rows = []
    for model in MODELS:
        for delay in DELAYS:
            plant = pidjax.FOPDT(1.0, 1.0, delay)
            for dt, horizon in SAMPLINGS:
                setting = f"{model}, FOPDT L = {delay:g}, dt {dt:g}, {horizon:g} s"
                rows.append(index_row("evaluate", setting, plant, model, rng, args, dt=dt, horizon=horizon))
    for plant in OTHER_PLANTS:
        for model in MODELS:
            setting = f"{model}, {type(plant).__name__} {tuple(float(v) for v in plant)}, dt 0.01, 15 s"
            rows.append(index_row("evaluate", setting, plant, model, rng, args))
    setting = f"exact, FOPDT L = {LOAD_PLANT.delay:g}, dt 0.01, 15 s"
    rows.append(index_row("evaluate, load step", setting, LOAD_PLANT, "exact", rng, args, response="load"))
    return rows


def step_and_margin_rows(rng, args):
    """step_metrics and margins, exact delay, the four delays in one batch ``(n, 4)``."""
    plant = pidjax.FOPDT(1.0, 1.0, np.asarray(DELAYS))
    gains = controllers(plant, "exact", args.controllers, rng)
    dt = 0.01
    plants = f"exact, FOPDT L = {', '.join(f'{d:g}' for d in DELAYS)}"
    setting = f"{plants}, dt {dt:g}, 15 s"
    rows = []

    s64, s32, speedup = both(
        lambda g, p: pidjax.step_metrics(g, p, loop=pidjax.Loop(dt=dt)), gains, plant, args.repeats
    )
    stable64 = np.asarray(s64.stable)
    flips = int(np.sum(stable64 != np.asarray(s32.stable)))
    stable = stable64 & np.asarray(s32.stable)
    where = np.broadcast_to(np.asarray(DELAYS), stable.shape)[stable]
    for label, field in STEP_FIELDS.items():
        error = np.abs(np.asarray(getattr(s32, field), np.float64) - np.asarray(getattr(s64, field)))[stable]
        worst, median = float(error.max()), float(np.median(error))
        at = f"L = {where[np.argmax(error)]:g}; {int(np.sum(error > 0))} differ"
        if field == "overshoot_percent":
            shown = f"{worst:.2g} points", f"{median:.2g} points"
            judged = verdict(worst / 100, flips)
        else:
            samples = int(np.round(worst / dt))
            shown = f"{worst:.2g} s ({samples} sample{'s' * (samples != 1)})", f"{median:.2g} s"
            judged = verdict(samples, flips, SAFE_SAMPLES + 0.5, MARGINAL_SAMPLES + 0.5)
        rows.append(row(f"step_metrics {label}", setting, error.size, *shown, at, flips, speedup, judged))

    m64, m32, speedup = both(pidjax.margins, gains, plant, args.repeats)
    stable64 = np.asarray(m64.stable)
    flips = int(np.sum(stable64 != np.asarray(m32.stable)))
    stable = stable64 & np.asarray(m32.stable)
    where = np.broadcast_to(np.asarray(DELAYS), stable.shape)[stable]
    for label, field in MARGIN_FIELDS.items():
        errors = relative_error(getattr(m32, field), getattr(m64, field))[stable]
        at = f"L = {where[np.argmax(errors)]:g}"
        rows.append(compared(errors, at, flips, f"margins {label}", plants, speedup))
    return rows


def sweeps(args):
    """Each sweep in float64 and in float32, for two seeds: a table and a wall time each.

    The second seed's sweep reuses the first one's compilation, so its wall time
    is the warm one; its values give the GA's own spread.
    """
    tables, seconds = {}, {}
    for dtype in pidjax.PRECISIONS:
        search = pidjax.GA(population=args.population, generations=args.generations, precision=dtype)
        for seed in (0, 1):
            start = time.perf_counter()
            tables[dtype, seed] = pidjax.sweep(TUNE_DELAYS, TUNE_INDICES, [seed], search=search).results
            seconds[dtype, seed] = time.perf_counter() - start
    return tables, seconds


def tuning_rows(args):
    """Per run: the float64 value of the float32-tuned gains over the float64-tuned value."""
    tables, seconds = sweeps(args)
    detail, excess = [], []
    runs = zip(tables["float64", 0], tables["float64", 1], tables["float32", 0], tables["float32", 1], strict=True)
    for r64, r64_seed, r32, r32_seed in runs:
        plant = pidjax.FOPDT(1.0, 1.0, r64.delay)
        rechecked = [
            float(getattr(pidjax.evaluate(np.asarray(r.gains, np.float64), plant), r64.index.lower()))
            for r in (r32, r32_seed)
        ]
        ratio = rechecked[0] / r64.value
        gains = float(np.max(np.abs(np.asarray(r32.gains) / np.asarray(r64.gains) - 1)))
        excess.append(ratio - 1)
        detail.append(
            [
                f"{r64.delay:g}",
                r64.index,
                f"{r64.value:.6g}",
                f"{r32.value:.6g}",
                f"{rechecked[0]:.6g}",
                f"{ratio:.6f}",
                f"{r64_seed.value / r64.value:.6f}",
                f"{rechecked[1] / r64.value:.6f}",
                f"{gains:.2g}",
            ]
        )
    worst = max(excess)
    setting = (
        f"exact, L = {', '.join(f'{d:g}' for d in TUNE_DELAYS)} x {', '.join(TUNE_INDICES)}, "
        f"GA {args.population} x {args.generations}, no refinement"
    )
    summary = row(
        "sweep: float64 value of float32-tuned gains / float64-tuned value - 1",
        setting,
        len(excess),
        f"{worst:.2g}",
        f"{np.median(excess):.2g}",
        "-",
        "-",
        seconds["float64", 1] / seconds["float32", 1],
        # A float32 run that happens to end lower is no error.
        verdict(max(worst, 0.0), 0),
    )
    return summary, detail, seconds


def markdown(headers, rows):
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    return "\n".join(lines + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows])


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--controllers", type=int, default=500, help="candidate controllers per setting")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls after the compiling one")
    parser.add_argument("--population", type=int, default=30)
    parser.add_argument("--generations", type=int, default=40)
    parser.add_argument("--output", type=pathlib.Path, default=RESULTS / "float32_safety.md")
    args = parser.parse_args()
    load = load_average()
    start = time.perf_counter()
    rng = np.random.default_rng(SEED)
    rows = index_rows(rng, args) + step_and_margin_rows(rng, args)
    summary, detail, sweep_seconds = tuning_rows(args)
    rows.append(summary)
    seconds = time.perf_counter() - start

    report = "\n\n".join(
        [
            "# float32 against float64",
            f"Controllers: Ziegler-Nichols gains scaled per gain by U{list(FACTORS)}, {args.controllers} drawn per "
            "setting, compared over those stable in both runs (n). Errors are relative (|f32 - f64| / |f64|, per "
            "controller the largest over the row's quantities) unless a unit is given; beside the worst, the worst "
            f"over the controllers with Ms <= {WELL_CONDITIONED_MS:g} (Ms of the loop as simulated), whose indices "
            "are well conditioned. Verdict, on the worst over all: safe if the worst "
            f"error < {SAFE:g}, marginal if < {MARGINAL:g}, else unsafe (overshoot: points / 100; times: safe within "
            f"{SAFE_SAMPLES} sample, marginal within {MARGINAL_SAMPLES}); any flip of the stability verdict is unsafe. "
            "float32 speed-up: median float64 time / median float32 time over repeated calls after compilation "
            "(evaluate: one core each); for the sweep, of the second seed's call (compiled by the first).",
            markdown(HEADERS, rows),
            "Tuning, per run: the float64-tuned value, the float32 tuner's own value, the float64 value of the "
            "float32-tuned gains and its ratio to the float64-tuned value; the same ratio for a second seed in "
            "float64 and in float32 (the GA's own spread; float32 runs re-evaluated in float64); the largest "
            "relative difference of the float32- and float64-tuned gains (seed 0).",
            markdown(TUNING_HEADERS, detail),
            "Sweep wall times (compilation included): "
            + ", ".join(f"{dtype} seed {seed} {v:.1f} s" for (dtype, seed), v in sweep_seconds.items())
            + f". Whole script {seconds:.0f} s; load average (1, 5, 15 min) {load} at start, "
            f"{load_average()} at end.",
        ]
    )
    print(report)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(report + "\n")


if __name__ == "__main__":
    main()
