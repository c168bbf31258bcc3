"""What a sampled controller loses against the continuous one.

For ``e^{-L s} / (s + 1)`` at ``--delays`` (default 0.1, 0.5 and 1 s), the
continuous PID with a derivative filter (``filter_time = L / 10``) is tuned
for the IAE under ``Ms <= 1.4``. Then, at the sample times ``L / 10``,
``L / 4`` and ``L / 2``:

- *as designed*: that controller discretised (Tustin for both terms) and
  run at the sample time, the continuous plant in the loop;
- *retuned*: the PID tuned again for the sampled loop itself (the sampled
  controller in the fitness, the same bound on the sampled loop's Ms).

Each tuning is the better of two searches: the GA on its automatic box,
and the GA on a box of a factor ``--focus`` either way around the
continuous optimum in ``(Kp, Ti, Td)`` (each with the refinement), so that
the ratios compare optima, not one search's luck. Every index is the
integral of the continuous error; Ms is that of the loop as it runs (the
sampled loop's from its pulse transfer function). One seed per search.

    python experiments/sampled_loss.py [--delays 0.1 0.5 1.0] [--population 60] [--generations 60]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

from _bench import RESULTS, table  # noqa: E402

import pidjax  # noqa: E402

FRACTIONS = (10, 4, 2)
BOUND = 1.4


def focused_box(gains, factor, delay):
    """The log-time box of a factor ``factor`` either way around ``gains``
    (Td at least ``delay / 1000``, so that a PI's box is not empty)."""
    kp, ki, kd = (float(g) for g in gains)
    centre = (kp, kp / ki, max(kd / kp, delay / 1000))
    return [[c / factor for c in centre], [c * factor for c in centre]]


def best_tuning(plant, loop, goal, stages, box):
    """The better of the automatic box's tuning and the focused one's (the
    lower constrained value)."""
    found = [pidjax.tune(plant, "IAE", loop=loop, goal=goal, search=stages(bounds)) for bounds in ("auto", box)]
    return min(found, key=lambda r: r.value)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--delays", type=float, nargs="+", default=[0.1, 0.5, 1.0])
    p.add_argument("--population", type=int, default=60)
    p.add_argument("--generations", type=int, default=60)
    p.add_argument("--refine-steps", type=int, default=100)
    p.add_argument("--focus", type=float, default=2.0)
    p.add_argument("--output", default=str(RESULTS / "sampled_loss.json"))
    args = p.parse_args()

    def stages(bounds):
        return (pidjax.GA(args.population, args.generations, bounds=bounds), pidjax.Refine(steps=args.refine_steps))

    goal = pidjax.Goal(constraints={"ms": BOUND})
    rows, report = [], []
    start = time.perf_counter()
    for delay in args.delays:
        plant = pidjax.FOPDT(1.0, 1.0, delay)
        options = pidjax.PIDOptions(filter_time=delay / 10)
        horizon = max(15.0, 20 * delay)
        # One grid for every loop of this delay: dt divides every sample time.
        dt = delay / 20
        continuous_loop = pidjax.Loop(dt=dt, horizon=horizon, options=options)
        # The continuous focused box is around the automatic box's optimum.
        first = pidjax.tune(plant, "IAE", loop=continuous_loop, goal=goal, search=stages("auto"))
        focused = pidjax.tune(
            plant, "IAE", loop=continuous_loop, goal=goal, search=stages(focused_box(first.gains, args.focus, delay))
        )
        continuous = min((first, focused), key=lambda r: r.value)
        box = focused_box(continuous.gains, args.focus, delay)
        rows.append([delay, "continuous", "-", f"{continuous.value:.5g}", "1", f"{continuous.margins['ms']:.3f}"])
        entry = {"delay": delay, "continuous": {"iae": continuous.value, "gains": continuous.gains.tolist()}}
        for fraction in FRACTIONS:
            ts = delay / fraction
            sampled = options._replace(sample_time=ts, integral_method="tustin", derivative_method="tustin")
            loop = pidjax.Loop(dt=dt, horizon=horizon, options=sampled)
            gains = continuous.gains[None]
            as_designed = float(pidjax.evaluate(gains, plant, loop=loop).iae[0])
            designed_ms = float(pidjax.margins(gains, plant, loop=loop).ms[0])
            retuned = best_tuning(plant, loop, goal, stages, box)
            for label, value, ms in (
                ("as designed", as_designed, designed_ms),
                ("retuned", retuned.value, retuned.margins["ms"]),
            ):
                ratio = value / continuous.value
                rows.append([delay, label, f"L/{fraction}", f"{value:.5g}", f"{ratio:.3f}", f"{ms:.3f}"])
            entry[f"L/{fraction}"] = {
                "sample_time": ts,
                "as_designed": {"iae": as_designed, "ms": designed_ms},
                "retuned": {"iae": retuned.value, "ms": retuned.margins["ms"], "gains": retuned.gains.tolist()},
            }
        report.append(entry)
    print(table(["L", "controller", "Ts", "IAE", "IAE / continuous", "Ms"], rows))
    elapsed = time.perf_counter() - start
    print(f"\n{elapsed:.0f} s; GA {args.population} x {args.generations}, {args.refine_steps} refinement steps")
    pathlib.Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    with open(args.output, "w") as handle:
        json.dump({"bound": BOUND, "rows": report, "seconds": elapsed}, handle, indent=2)


if __name__ == "__main__":
    main()
