"""Throughput of ``pidjax.evaluate`` against python-control and population-vectorised numpy.

Controllers are the Ziegler-Nichols gains of ``exp(-L s) / (s + 1)`` (from the
dfr2 approximant, as in the paper), each gain scaled by its own factor drawn
uniformly from [0.5, 1.2]; 1501 samples (dt = 0.01 s, horizon 15 s), default
("integral") convention, the integrals of the continuous error; the
baselines compute the trapezoid of their samples, so their agreement with
pidjax includes the sampled indices' own error. Throughput counts every
(controller, delay) pair. ``--conventions-only`` times only the integral
convention against the sampled one.

A plain C loop of the same indices (``experiments/c/pid_loop.c``: classical
Runge-Kutta at ``dt / substeps``, the indices integrated along with the
state, one controller after another) is compiled by the benchmark with the
system's C compiler, ``-O3 -std=c99 -fPIC -shared`` (see ``_c_loop.py``),
and called through ctypes, the whole batch in one call on one core. On
dfr2 at L = 0.1 and the true dead time at L = 0.1 and 0.01 it runs at the
fewest substeps whose worst relative index error against a fine reference
is at most pidjax's own against the same reference, and pidjax's
throughput per core (on every core, divided by their number) is compared
with the C loop's on one. ``--c-only`` runs only that comparison.

    python experiments/bench_evaluator.py [--quick] [--float32] [--conventions-only | --c-only]
"""

from __future__ import annotations

import argparse
import importlib
import pathlib
import statistics
import sys
from functools import partial

import _c_loop
import control
import jax
import numpy as np
import scipy.linalg
from _bench import alternated, check_repeats, fmt, load_average, parser, table, timed, timed_once, write_report

import pidjax

NAME = "bench_evaluator"
SEED = 0
FACTORS = (0.5, 1.2)
DT = pidjax.paper.DT
HORIZON = pidjax.paper.HORIZON
N_SAMPLES = int(round(HORIZON / DT)) + 1
# The paper's eq. 7: exp(-L s) ~ M(-L s) / M(L s), M(x) = 1 + 0.49 x + 0.0954 x^2.
DFR2 = (0.0954, 0.49)
PADE_ORDER = 10
# Trapezoidal nodes per sample of the numpy exact-delay reference. The target
# compares with the fewest nodes that hold the exact model's 0.5 % at L = 0.1
# (two: at one node the worst index is about 0.5 % off, at two about 0.13 %),
# at the target's 10 000 controllers; ten nodes, far more accurate than pidjax's
# default, are timed as well. The accuracy section of the output measures every
# one of them against FINE_NODES.
REFERENCE_NODES = 10
MATCHED_NODES = 2
FINE_NODES = 100
# Nodes per delay of the reference integrals that pidjax's are checked against.
INTEGRAL_NODES = 100
SETTINGS = {"L=0.1": 0.1, "9 delays": np.array(pidjax.paper.DELAYS), "L=0.01": 0.01, "L=0.0997": 0.0997}
CASES = (("dfr2", "L=0.1"), ("dfr2", "9 delays"), ("exact", "L=0.1"), ("exact", "9 delays"), ("exact", "L=0.01"))
# A delay that no substeps align at dt = 0.01: the integrals take its own
# grid, the sampled convention the sample grid at 4 times the steps.
CONVENTION_CASES = (*CASES, ("exact", "L=0.0997"))
TARGETS = {"dfr2": 100_000, "exact": 20_000}
RATIO_TARGETS = {"python-control": 1000, "numpy": 10}
# Rounds of the alternating pidjax / python-control / numpy calls behind the target ratios.
ALTERNATING_ROUNDS = 5
DELAY_MODELS = {"dfr2": pidjax.DFR2(), "exact": pidjax.Exact()}
# The C loop's cases and the substeps per sample it tries, fewest first.
C_CASES = (("dfr2", "L=0.1"), ("exact", "L=0.1"), ("exact", "L=0.01"))
C_SUBSTEPS = (1, 2, 4, 8, 16, 32)
# The C loop's own reference, at these substeps and twice as many
# (Richardson), over the first C_MATCH controllers, where the tests' would
# take minutes; it is checked against theirs on the first controllers.
C_FINE_SUBSTEPS = 64
C_MATCH = 1000
NO_COMPILER = "no C compiler ($CC, cc, gcc or clang)"


def plant(setting):
    return pidjax.FOPDT(1.0, 1.0, SETTINGS[setting])


_ZN = {}


def gains(setting, n):
    """``(n, 3)`` or ``(n, 9, 3)`` gains; the first rows do not depend on ``n``."""
    if setting not in _ZN:
        _ZN[setting] = np.asarray(
            pidjax.rules.ziegler_nichols_closed_loop(plant(setting), delay_model=pidjax.DFR2()), float
        )
    zn = _ZN[setting]
    return zn * np.random.default_rng(SEED).uniform(*FACTORS, size=(n, *zn.shape))


def pairs(setting, n):
    """Flat (controller, delay) pairs of ``gains(setting, n)``: gains (P, 3), delays (P,)."""
    g = gains(setting, n)
    delays = np.broadcast_to(SETTINGS[setting], g.shape[:-1]).reshape(-1)
    return g.reshape(-1, 3), delays


def sampled_indices(error, dt):
    """The five indices by the trapezoid of sampled errors ``(..., n)`` (pidjax's "sampled" convention)."""
    t = np.arange(error.shape[-1]) * dt
    ise = np.trapezoid(error**2, dx=dt, axis=-1)
    return {
        "mse": ise / t[-1],
        "iae": np.trapezoid(np.abs(error), dx=dt, axis=-1),
        "ise": ise,
        "itae": np.trapezoid(t * np.abs(error), dx=dt, axis=-1),
        "itse": np.trapezoid(t * error**2, dx=dt, axis=-1),
    }


def agreement(baseline, reference):
    """Relative differences from pidjax's indices, over the members pidjax judges stable."""
    stable = reference["stable"]
    rel = {
        k: float(np.max(np.abs(baseline[k][stable] - reference[k][stable]) / np.abs(reference[k][stable])))
        for k in pidjax.INDEX_NAMES
    }
    return {"max_rel_diff": rel, "worst_index": max(rel, key=rel.get), "excluded_unstable": int(np.sum(~stable))}


# ------------------------------------------------------------------ baselines


def control_loop(kp, ki, kd, delay, model):
    c = control.tf([kd, kp, ki], [1, 0])
    g = control.tf([1], [1, 1])
    if model == "dfr2":
        a2, a1 = DFR2
        d = control.tf([a2 * delay**2, -a1 * delay, 1], [a2 * delay**2, a1 * delay, 1])
    else:
        d = control.tf(*control.pade(delay, PADE_ORDER))
    return control.feedback(c * g * d, 1)


def python_control_indices(g, delays, model):
    """One controller at a time, as a python-control user would."""
    time = np.arange(N_SAMPLES) * DT
    errors = [
        1.0 - control.step_response(control_loop(kp, ki, kd, delay, model), T=time).outputs
        for (kp, ki, kd), delay in zip(g, delays, strict=True)
    ]
    return sampled_indices(np.stack(errors), DT)


def polymul(a, b):
    """Row-wise products of polynomials with descending coefficients, ``(P, na) x (P, nb)``."""
    out = np.zeros((a.shape[0], a.shape[1] + b.shape[1] - 1))
    for i in range(a.shape[1]):
        out[:, i : i + b.shape[1]] += a[:, i : i + 1] * b
    return out


def dfr2_discretised(g, delays):
    """``x[k+1] = E x[k] + g``, ``y[k] = c x[k] + d`` of every member's dfr2 loop, exact at DT."""
    a2, a1 = DFR2
    ones = np.ones_like(delays)
    numerator_d = np.stack([a2 * delays**2, -a1 * delays, ones], axis=1)
    denominator_d = np.stack([a2 * delays**2, a1 * delays, ones], axis=1)
    # T = C G D / (1 + C G D) with C = (Kd s^2 + Kp s + Ki) / s and G = 1 / (s + 1).
    numerator = polymul(g[:, [2, 0, 1]], numerator_d)
    denominator = polymul(np.broadcast_to([1.0, 1.0, 0.0], (len(g), 3)), denominator_d) + numerator
    a = denominator[:, 1:] / denominator[:, :1]
    b = numerator / denominator[:, :1]
    feedthrough = b[:, 0]
    c = b[:, 1:] - feedthrough[:, None] * a
    # Controllable canonical form, step input on the first state.
    n = a.shape[1]
    augmented = np.zeros((len(g), n + 1, n + 1))
    augmented[:, 0, :n] = -a * DT
    augmented[:, np.arange(1, n), np.arange(n - 1)] = DT
    augmented[:, 0, n] = DT
    discrete = scipy.linalg.expm(augmented)
    return discrete[:, :n, :n], discrete[:, :n, n], c, feedthrough


def numpy_dfr2_indices(g, delays):
    """The dfr2 loop for the whole population, one Python loop over the samples."""
    e_matrix, g_vector, c, feedthrough = dfr2_discretised(g, delays)
    x = np.zeros_like(g_vector)
    sums = {k: np.zeros(len(g)) for k in ("ise", "iae", "itae", "itse")}
    for k in range(N_SAMPLES):
        error = 1.0 - (np.einsum("bi,bi->b", c, x) + feedthrough)
        if k == 0:
            first = error
        t = k * DT
        sums["ise"] += error**2
        sums["iae"] += np.abs(error)
        sums["itae"] += t * np.abs(error)
        sums["itse"] += t * error**2
        x = np.einsum("bij,bj->bi", e_matrix, x) + g_vector
    t_last = (N_SAMPLES - 1) * DT
    ise = DT * (sums["ise"] - 0.5 * (first**2 + error**2))
    return {
        "mse": ise / t_last,
        "iae": DT * (sums["iae"] - 0.5 * (np.abs(first) + np.abs(error))),
        "ise": ise,
        "itae": DT * (sums["itae"] - 0.5 * t_last * np.abs(error)),
        "itse": DT * (sums["itse"] - 0.5 * t_last * error**2),
    }


def tests_module(name):
    """One of the tests' independent references: ``tests/reference.py``
    (the dead-time integration, the closed forms) or ``tests/loops.py``
    (the rational loops' polynomials)."""
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
    return importlib.import_module(name)


def numpy_exact_indices(g, delay, nodes):
    output = tests_module("reference").dead_time_reference(g, 1.0, 1.0, delay, DT, N_SAMPLES, nodes)
    return sampled_indices(1.0 - output, DT)


# ------------------------------------------------------------------ pidjax


def evaluator(g, p, model, threads=None, convention="integral"):
    def run():
        result = pidjax.evaluate(g, p, loop=pidjax.Loop(DELAY_MODELS[model], convention=convention), threads=threads)
        result.ise.block_until_ready()
        return result

    return run


def as_flat(result):
    flat = {k: np.asarray(getattr(result, k), float).reshape(-1) for k in pidjax.INDEX_NAMES}
    return flat | {"stable": np.asarray(result.stable).reshape(-1)}


def pidjax_row(model, setting, n, repeats, per_evaluation, budget, results):
    g = gains(setting, n)
    row = {"model": model, "setting": setting, "n": n, "evaluations": g[..., 0].size}
    estimate = None if per_evaluation is None else (1 + repeats) * per_evaluation * row["evaluations"]
    if estimate is not None and estimate > budget:
        row.update(skipped=True, estimated_s=estimate)
        print(f"  pidjax {model:5} {setting:8} N={n}: skipped (estimated {estimate:.0f} s > {budget:.0f} s)")
        return row
    timing = timed(evaluator(g, plant(setting), model), repeats)
    result = timing.pop("value")
    results[model, setting, n] = as_flat(result)
    row.update(timing, ctrl_per_s=row["evaluations"] / timing["median_s"], stable_fraction=float(result.stable.mean()))
    print(f"  pidjax {model:5} {setting:8} N={n}: {row['ctrl_per_s']:,.0f} ctrl/s, compile {row['compile_s']:.1f} s")
    return row


def python_control_row(model, setting, n_pidjax, n_controllers, repeats, results):
    g, delays = pairs(setting, n_pidjax)
    g, delays = g[:n_controllers], delays[:n_controllers]
    timing = timed(partial(python_control_indices, g, delays, model), repeats)
    reference = {k: v[:n_controllers] for k, v in results[model, setting, n_pidjax].items()}
    row = {
        "model": model,
        "setting": setting,
        "controllers": n_controllers,
        "delay_model": "dfr2" if model == "dfr2" else f"pade({PADE_ORDER})",
        "agreement_with_pidjax": agreement(timing.pop("value"), reference),
    }
    row.update(timing, ctrl_per_s=n_controllers / timing["median_s"])
    print(f"  python-control {model:5} {setting:8}: {row['ctrl_per_s']:.1f} ctrl/s ({row['delay_model']})")
    return row


def numpy_label(row):
    nodes = f", {row['nodes_per_sample']} node(s)/sample" if "nodes_per_sample" in row else ""
    return f"numpy {row['model']:5} {row['setting']:8} N={row['n']}{nodes}"


def numpy_jobs(dfr2_sizes, exact_size):
    """dfr2 on L = 0.1 at every size and on the nine delays at the smallest; the exact reference with
    ``REFERENCE_NODES`` at ``exact_size`` (with ``MATCHED_NODES`` it runs in :func:`bench_alternating`)."""
    jobs = [("dfr2", "L=0.1", n, None) for n in dfr2_sizes] + [("dfr2", "9 delays", dfr2_sizes[0], None)]
    return jobs + [("exact", "L=0.1", exact_size, REFERENCE_NODES)]


def numpy_row(model, setting, n, nodes, repeats, results):
    g, delays = pairs(setting, n)
    row = {"model": model, "setting": setting, "n": n}
    if model == "exact":
        run = partial(numpy_exact_indices, g, SETTINGS["L=0.1"], nodes)
        row.update(method="tests/reference.py dead_time_reference", nodes_per_sample=nodes)
    else:
        run = partial(numpy_dfr2_indices, g, delays)
        row.update(method="expm of the augmented matrix, einsum loop over samples")
    row["evaluations"] = len(g)
    timing = timed(run, repeats)
    value = timing.pop("value")
    if model == "dfr2":
        row["discretise_median_s"] = timed(partial(dfr2_discretised, g, delays), repeats)["median_s"]
    if (model, setting, n) in results:
        reference = {k: v[: len(g)] for k, v in results[model, setting, n].items()}
        row["agreement_with_pidjax"] = agreement(value, reference)
    row.update(timing, ctrl_per_s=len(g) / timing["median_s"])
    print(f"  {numpy_label(row)}: {row['ctrl_per_s']:,.0f} ctrl/s")
    return row


def bench_cases(sizes, jobs, n_controllers, repeats, budget):
    """pidjax, python-control and numpy rows of every case, and pidjax's indices by (model, setting, N).

    The speed of this shared machine drifts by about 2x over minutes, so each
    baseline runs right after the pidjax size it is compared with.

    A size whose estimated cost exceeds ``budget`` s is skipped. With the
    defaults only the nine delays in the exact model reach it: their smallest
    delay sets the internal step of the whole batch, and their largest the
    length of the delay buffer.
    """
    pj_rows, pc_rows, np_rows, results = [], [], [], {}
    for model, setting in CASES:
        per_evaluation = None
        for n in sizes:
            row = pidjax_row(model, setting, n, repeats, per_evaluation, budget, results)
            pj_rows.append(row)
            if "min_s" in row:
                # The fastest call, which other load on the machine inflates least.
                per_evaluation = row["min_s"] / row["evaluations"]
            for job in jobs:
                if job[:3] == (model, setting, n):
                    np_rows.append(numpy_row(*job, repeats, results))
        pc_rows.append(python_control_row(model, setting, sizes[0], n_controllers, repeats, results))
    return pj_rows, pc_rows, np_rows, results


def reference_integrals(g, delay, nodes_per_delay):
    """The tests' fine-step integrals of the continuous error, Richardson-extrapolated over two steps."""
    reference = tests_module("reference")
    nodes = (nodes_per_delay, 2 * nodes_per_delay)
    coarse, fine = (reference.dead_time_integrals(g, 1.0, 1.0, delay, HORIZON, k) for k in nodes)
    out = reference.extrapolated(coarse, fine)
    return out | {"mse": out["ise"] / HORIZON}


def exact_accuracy(results, n_pidjax, integrals, fine_nodes):
    """Errors of pidjax's default exact model (the integrals) against the
    reference's ``integrals`` (of the first controllers, see
    :func:`reference_integrals`), and of the numpy reference's sampled
    indices against the same reference much finer: each against its own
    quantity."""
    n_controllers = len(integrals["ise"])
    g = gains("L=0.1", n_pidjax)[:n_controllers]
    ours = {k: v[:n_controllers] for k, v in results["exact", "L=0.1", n_pidjax].items()}
    integrals = integrals | {"stable": ours["stable"]}
    fine = numpy_exact_indices(g, SETTINGS["L=0.1"], fine_nodes) | {"stable": ours["stable"]}
    errors = {"pidjax default (integrals)": agreement(ours, integrals)}
    for nodes in sorted({1, MATCHED_NODES, REFERENCE_NODES}):
        errors[f"reference, {nodes} node(s)/sample"] = agreement(numpy_exact_indices(g, SETTINGS["L=0.1"], nodes), fine)
    return {"controllers": n_controllers, "fine_nodes_per_sample": fine_nodes, "errors": errors}


# ------------------------------------------------------------------ C loop


def rational_reference(g, delay):
    """The dfr2 loop's integrals by the tests' closed-form reference (the
    step response from the loop's eigenvalues, Gauss-Legendre between the
    roots of ``e``), one controller at a time."""
    reference, loops = tests_module("reference"), tests_module("loops")
    plant_poly, delay_poly = loops.plant_polynomials("fopdt"), loops.delay_polynomials("dfr2", delay)
    rows = [reference.rational_integrals(*loops.closed_loop(k, plant_poly, delay_poly), HORIZON) for k in g]
    out = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    return out | {"mse": out["ise"] / HORIZON}


def c_extrapolated(c_loop, model, g, delay, substeps):
    """The C loop at ``substeps`` and twice as many, Richardson-extrapolated (it is fourth order)."""
    coarse, fine = (c_loop.indices(model, g, delay, DT, N_SAMPLES, k) for k in (substeps, 2 * substeps))
    return {k: (16.0 * fine[k] - coarse[k]) / 15.0 for k in coarse}


def c_references(c_loop, n_match, integrals):
    """Per C case, the C loop's own fine reference (:func:`c_extrapolated` at
    ``C_FINE_SUBSTEPS``) for the first ``n_match`` controllers, and the
    checks of that reference against the tests' independent ones on the
    first controllers at L = 0.1: the true dead time's ``integrals`` (see
    :func:`reference_integrals`) and dfr2's closed form."""
    references = {
        case: c_extrapolated(c_loop, case[0], gains(case[1], n_match), SETTINGS[case[1]], C_FINE_SUBSTEPS)
        for case in C_CASES
    }
    few = len(integrals["ise"])
    g, delay = gains("L=0.1", few), SETTINGS["L=0.1"]
    independent = {
        "exact": (f"tests/reference.py, {INTEGRAL_NODES} and {2 * INTEGRAL_NODES} nodes/delay, Richardson", integrals),
        "dfr2": ("tests/reference.py rational_integrals (closed form)", rational_reference(g, delay)),
    }
    checks = []
    for model, (name, theirs) in independent.items():
        ours = {k: v[:few] for k, v in references[model, "L=0.1"].items()}
        a = agreement(ours, theirs | {"stable": np.ones(few, bool)})
        checks.append({"model": model, "setting": "L=0.1", "against": name, "controllers": few, **a})
    return references, checks


def worst_error(a):
    """The largest relative difference in an :func:`agreement`."""
    return a["max_rel_diff"][a["worst_index"]]


def bench_c(c_loop, n, n_match, integrals, rounds):
    """pidjax against the C loop on ``C_CASES``, ``n`` controllers.

    The C loop's worst relative index error over the first ``n_match``
    controllers (those pidjax judges stable) against each case's fine
    reference (see :func:`c_references`), at every one of ``C_SUBSTEPS``;
    it is timed at the fewest whose error is at most pidjax's own against
    the same reference (the most where none is). The worst error needs
    many controllers: pidjax's grows with the sample, the worst at large
    derivative gains (docs/benchmarks.md#c-loop gives the figures). pidjax (every core) and the C loop (one) then
    alternate call by call, after a warm-up call each, so that the drift of
    this shared machine's speed hits both alike; the per-core ratio is the
    median over ``rounds`` of the per-round ratios of rates per core.
    """
    cores = pidjax.available_cores()
    references, checks = c_references(c_loop, n_match, integrals)
    out = {"compiler": c_loop.version, "command": c_loop.command, "cores": cores, "reference_checks": checks}
    for model, setting in C_CASES:
        g, delay = gains(setting, n), SETTINGS[setting]
        ours = evaluator(g, plant(setting), model)
        indices = as_flat(ours())
        stable = indices["stable"][:n_match]
        reference = references[model, setting] | {"stable": stable}
        pidjax_error = agreement({k: v[:n_match] for k, v in indices.items()}, reference)
        c_errors = {
            k: agreement(c_loop.indices(model, g[:n_match], delay, DT, N_SAMPLES, k), reference) for k in C_SUBSTEPS
        }
        substeps = next(
            (k for k in C_SUBSTEPS if worst_error(c_errors[k]) <= worst_error(pidjax_error)), C_SUBSTEPS[-1]
        )
        theirs = partial(c_loop.indices, model, g, delay, DT, N_SAMPLES, substeps)
        c_indices, c_first_s = timed_once(theirs)
        times = alternated((ours, theirs), rounds)
        ours_s, theirs_s = (statistics.median(t) for t in zip(*times, strict=True))
        row = {
            "model": model,
            "setting": setting,
            "n": n,
            "reference": f"the C loop at {C_FINE_SUBSTEPS} and {2 * C_FINE_SUBSTEPS} substeps, Richardson",
            "match_controllers": n_match,
            "excluded_unstable": int(np.sum(~stable)),
            "pidjax_error": pidjax_error,
            "c_errors": c_errors,
            "substeps": substeps,
            "matched": worst_error(c_errors[substeps]) <= worst_error(pidjax_error),
            "c_agreement_with_pidjax": agreement(c_indices, indices),
            "c_first_s": c_first_s,
            "times_s": times,
            "pidjax_ctrl_per_s": n / ours_s,
            "pidjax_ctrl_per_s_per_core": n / ours_s / cores,
            "c_ctrl_per_s": n / theirs_s,
            "ratio_per_core": statistics.median(b / (a * cores) for a, b in times),
        }
        out[f"{model} {setting}"] = row
        print(
            f"  C {model:5} {setting:8} N={n}: {substeps} substeps, {row['c_ctrl_per_s']:,.0f} ctrl/s on one core; "
            f"pidjax {row['pidjax_ctrl_per_s_per_core']:,.0f} ctrl/s per core, x{row['ratio_per_core']:.2f}"
        )
    return out


def c_comparison(n, integrals, rounds):
    """:func:`bench_c` on the first ``C_MATCH`` controllers (or all ``n``)
    where a C compiler is found, else a section that says there is none."""
    c_loop = _c_loop.build()
    if c_loop is None:
        return {"compiler": None, "note": NO_COMPILER}
    return bench_c(c_loop, n, min(n, C_MATCH), integrals, rounds)


def print_c(c_section):
    """The C loop's table: accuracy at every substep count, and throughput per core at the chosen one."""
    if "command" not in c_section:
        print(f"\nC loop: {NO_COMPILER}; not run")
        return
    rows = [v for v in c_section.values() if isinstance(v, dict) and "substeps" in v]
    print(
        f"\nC loop (experiments/c/pid_loop.c, {c_section['command']}; {c_section['compiler']}), one core, against "
        f"pidjax on every one of {c_section['cores']} cores, alternating call by call"
    )
    print(
        table(
            [
                "model",
                "setting",
                "N",
                "substeps",
                "C worst error",
                "pidjax worst error",
                "pidjax ctrl/s",
                "pidjax ctrl/s per core",
                "C ctrl/s",
                "pidjax/C per core",
            ],
            [
                [
                    r["model"],
                    r["setting"],
                    r["n"],
                    r["substeps"] if r["matched"] else f"{r['substeps']} (not matched)",
                    f"{worst_error(r['c_errors'][r['substeps']]):.1e} ({r['c_errors'][r['substeps']]['worst_index']})",
                    f"{worst_error(r['pidjax_error']):.1e} ({r['pidjax_error']['worst_index']})",
                    f"{r['pidjax_ctrl_per_s']:,.0f}",
                    f"{r['pidjax_ctrl_per_s_per_core']:,.0f}",
                    f"{r['c_ctrl_per_s']:,.0f}",
                    f"{r['ratio_per_core']:.2f}",
                ]
                for r in rows
            ],
        )
    )
    first = rows[0]
    print(
        f"Worst relative index error over the first {first['match_controllers']} controllers (pidjax-stable ones) "
        f"against {first['reference']}, by substeps:"
    )
    for r in rows:
        ladder = ", ".join(f"{k}: {worst_error(a):.1e}" for k, a in r["c_errors"].items())
        print(
            f"  {r['model']:5} {r['setting']:8}: C at {ladder}; pidjax {worst_error(r['pidjax_error']):.1e}; "
            f"C against pidjax at N={r['n']}: {worst_error(r['c_agreement_with_pidjax']):.1e}"
        )
    for check in c_section["reference_checks"]:
        print(
            f"  that reference against {check['against']}, {check['model']} {check['setting']}, "
            f"{check['controllers']} controllers: worst {worst_error(check):.1e} ({check['worst_index']})"
        )


# ------------------------------------------------------------------ threads


def bench_threads(n, repeats):
    """Every core (the default) against one, on L = 0.1. The two alternate call
    by call, so the drift of this shared machine's speed hits both alike; the
    speed-up is the median of the per-pair ratios."""
    out = {}
    for model in ("dfr2", "exact"):
        g, p = gains("L=0.1", n), plant("L=0.1")
        one, every = evaluator(g, p, model, threads=1), evaluator(g, p, model)
        one(), every()
        pairs_s = alternated((one, every), 2 * repeats)
        one_s, every_s = (statistics.median(t) for t in zip(*pairs_s, strict=True))
        out[model] = {
            "n": n,
            "cores": pidjax.available_cores(),
            "pairs_s": pairs_s,
            "one_thread": {"median_s": one_s, "ctrl_per_s": n / one_s},
            "default": {"median_s": every_s, "ctrl_per_s": n / every_s},
            "speedup": statistics.median(a / b for a, b in pairs_s),
        }
    return out


def bench_alternating(n, n_control, rounds):
    """The target ratios on L = 0.1, pidjax and each baseline alternating call
    by call so that the drift of this shared machine's speed hits all alike;
    each ratio is the median over ``rounds`` of the per-round ratios of rates.
    python-control runs its first ``n_control`` controllers, numpy all ``n``
    (the exact model with ``MATCHED_NODES``)."""
    out = {}
    for model in ("dfr2", "exact"):
        g, delays = pairs("L=0.1", n)
        ours = evaluator(g, plant("L=0.1"), model)
        control_run = partial(python_control_indices, g[:n_control], delays[:n_control], model)
        if model == "dfr2":
            numpy_run = partial(numpy_dfr2_indices, g, delays)
        else:
            numpy_run = partial(numpy_exact_indices, g, SETTINGS["L=0.1"], MATCHED_NODES)
        ours()
        rates = [
            {"pidjax": n / ours_s, "python-control": n_control / control_s, "numpy": n / numpy_s}
            for ours_s, control_s, numpy_s in alternated((ours, control_run, numpy_run), rounds)
        ]
        out[model] = {
            "n": n,
            "n_python_control": n_control,
            "numpy_nodes_per_sample": MATCHED_NODES if model == "exact" else None,
            "rates_ctrl_per_s": rates,
            "ratio_python_control": statistics.median(r["pidjax"] / r["python-control"] for r in rates),
            "ratio_numpy": statistics.median(r["pidjax"] / r["numpy"] for r in rates),
        }
        print(
            f"  alternating {model:5} L=0.1 N={n}: pidjax/python-control {out[model]['ratio_python_control']:,.0f} x, "
            f"pidjax/numpy {out[model]['ratio_numpy']:.1f} x"
        )
    return out


# ------------------------------------------------------------------ conventions


def bench_conventions(n, rounds):
    """What the integrals of the continuous error (the default ``"integral"``
    convention) cost against the trapezoid of the samples (``"sampled"``):
    both conventions alternate call by call, warm, on every case; the cost is
    the median over ``rounds`` of the per-round ratios of times."""
    out = {}
    for model, setting in CONVENTION_CASES:
        g, p = gains(setting, n), plant(setting)
        runs = {c: evaluator(g, p, model, convention=c) for c in ("sampled", "integral")}
        compile_s = {c: timed_once(run)[1] for c, run in runs.items()}
        times = alternated(tuple(runs.values()), rounds)
        evaluations = g[..., 0].size
        sampled_s, integral_s = (statistics.median(t) for t in zip(*times, strict=True))
        row = {
            "evaluations": evaluations,
            "first_call_s": compile_s,
            "times_s": times,
            "sampled_ctrl_per_s": evaluations / sampled_s,
            "integral_ctrl_per_s": evaluations / integral_s,
            "cost_ratio": statistics.median(b / a for a, b in times),
        }
        out[f"{model} {setting}"] = row
        print(
            f"  conventions {model:5} {setting:8} N={n}: sampled {row['sampled_ctrl_per_s']:,.0f} ctrl/s, "
            f"integral {row['integral_ctrl_per_s']:,.0f} ctrl/s, cost x{row['cost_ratio']:.2f} "
            f"(first calls {compile_s['sampled']:.1f} s / {compile_s['integral']:.1f} s)"
        )
    return out


# ------------------------------------------------------------------ float32


def bench_float32(n_error, n_time, repeats):
    """Float32 against float64 on L = 0.1; x64 is switched on here whatever the flag."""
    out = {}
    with jax.enable_x64(True):
        p64 = plant("L=0.1")
        p32 = pidjax.FOPDT(*(np.float32(v) for v in p64))
        for model in ("dfr2", "exact"):
            g64 = gains("L=0.1", n_error)
            r64 = evaluator(g64, p64, model)()
            r32 = evaluator(g64.astype(np.float32), p32, model)()
            assert r32.ise.dtype == np.float32 and r64.ise.dtype == np.float64
            both = np.asarray(r64.stable) & np.asarray(r32.stable)
            errors = {}
            for k in pidjax.INDEX_NAMES:
                exact, single = np.asarray(getattr(r64, k))[both], np.asarray(getattr(r32, k), float)[both]
                rel = np.abs(single - exact) / np.abs(exact)
                errors[k] = {"max": float(rel.max()), "median": float(np.median(rel))}
            big = gains("L=0.1", n_time)
            t64 = timed(evaluator(big, p64, model), repeats)
            t32 = timed(evaluator(big.astype(np.float32), p32, model), repeats)
            for t in (t64, t32):
                t.pop("value")
            out[model] = {
                "n_error": n_error,
                "stable_mismatches": int(np.sum(np.asarray(r64.stable) != np.asarray(r32.stable))),
                "relative_error": errors,
                "n_time": n_time,
                "float64": t64 | {"ctrl_per_s": n_time / t64["median_s"]},
                "float32": t32 | {"ctrl_per_s": n_time / t32["median_s"]},
                "speedup_float32": t64["median_s"] / t32["median_s"],
            }
    return out


# ------------------------------------------------------------------ report


def find(rows, **keys):
    for row in rows:
        if all(row.get(k) == v for k, v in keys.items()) and not row.get("skipped"):
            return row
    return None


def summary_rows(pj_rows, pc_rows, np_rows, c_section):
    """The main table; the C loop's columns where it ran that case at that size, or why not."""
    rows = []
    for row in pj_rows:
        model, setting, n = row["model"], row["setting"], row["n"]
        pc = find(pc_rows, model=model, setting=setting)
        nodes = {"nodes_per_sample": REFERENCE_NODES} if model == "exact" else {}
        nu = find(np_rows, model=model, setting=setting, n=n, **nodes)
        rate = row.get("ctrl_per_s")
        pc_rate = pc and pc["ctrl_per_s"]
        np_rate = nu and nu["ctrl_per_s"]
        c_row = c_section.get(f"{model} {setting}")
        c_rate = c_row["c_ctrl_per_s"] if c_row and c_row["n"] == n else None
        per_core = rate / pidjax.available_cores() if rate else None
        rows.append(
            {
                "model": model,
                "setting": setting,
                "n": n,
                "evaluations": row["evaluations"],
                "pidjax_ctrl_per_s": rate,
                "compile_s": row.get("compile_s"),
                "python_control_ctrl_per_s": pc_rate,
                "numpy_ctrl_per_s": np_rate,
                "ratio_python_control": rate / pc_rate if rate and pc_rate else None,
                "ratio_numpy": rate / np_rate if rate and np_rate else None,
                "pidjax_ctrl_per_s_per_core": per_core,
                "c_ctrl_per_s": c_rate,
                "c_substeps": c_row["substeps"] if c_rate else None,
                "ratio_c_per_core": per_core / c_rate if per_core and c_rate else None,
            }
        )
    return rows


def targets(summary, np_rows, alternating, quick):
    """The evaluator's targets on L = 0.1 (``TARGETS``, ``RATIO_TARGETS``): rates from the table, ratios from the
    alternating calls (see :func:`bench_alternating`), and as extras the ratio
    to the exact model's ten-node numpy reference.

    A quick run measures nothing at scale, so it meets nothing.
    """
    checks = []

    def check(name, value, goal, unit):
        value = None if quick else value
        status = "NOT MEASURED" if value is None else ("MET" if value >= goal else "NOT MET")
        checks.append({"target": name, "goal": goal, "measured": value, "unit": unit, "status": status})

    def against_numpy(model, label="", **keys):
        measured = [
            r
            for r in np_rows
            if r["model"] == model and r["setting"] == "L=0.1" and "ctrl_per_s" in r
            if all(r.get(k) == v for k, v in keys.items())
        ]
        numpy = max(measured, key=lambda r: r["n"], default=None)
        if numpy is None:
            return check(f"{model} / numpy{label}", None, RATIO_TARGETS["numpy"], "x")
        rate = (find(summary, model=model, setting="L=0.1", n=numpy["n"]) or {}).get("pidjax_ctrl_per_s")
        ratio = rate / numpy["ctrl_per_s"] if rate else None
        return check(f"{model} / numpy at N={numpy['n']}{label}", ratio, RATIO_TARGETS["numpy"], "x")

    for model in ("dfr2", "exact"):
        row = find(summary, model=model, setting="L=0.1", n=10_000) or {}
        check(f"{model} ctrl/s at N=10000", row.get("pidjax_ctrl_per_s"), TARGETS[model], "ctrl/s")
        paired = alternating[model]
        n = paired["n"]
        goal = RATIO_TARGETS["python-control"]
        check(f"{model} / python-control at N={n}, alternating", paired["ratio_python_control"], goal, "x")
        label = f" ({MATCHED_NODES} nodes/sample, accuracy-matched)" if model == "exact" else ""
        check(f"{model} / numpy at N={n}, alternating{label}", paired["ratio_numpy"], RATIO_TARGETS["numpy"], "x")
        if model == "exact":
            against_numpy(model, f" (extra: {REFERENCE_NODES} nodes/sample)", nodes_per_sample=REFERENCE_NODES)
    return checks


def c_cell(row, c_section):
    """The main table's C rate, with its substeps, or that no compiler was found."""
    if "command" not in c_section:
        return NO_COMPILER
    return fmt(row["c_ctrl_per_s"], ",.0f") + (f" ({row['c_substeps']} substeps)" if row["c_ctrl_per_s"] else "")


def print_report(summary, pc_rows, np_rows, accuracy, checks, float32, threads, c_section, counts):
    print()
    print(
        table(
            [
                "model",
                "setting",
                "N",
                "evals",
                "pidjax ctrl/s",
                "compile s",
                "python-control ctrl/s",
                "numpy ctrl/s",
                "pidjax/python-control",
                "pidjax/numpy",
                "pidjax ctrl/s per core",
                "C ctrl/s, one core",
                "pidjax/C per core",
            ],
            [
                [
                    r["model"],
                    r["setting"],
                    r["n"],
                    r["evaluations"],
                    fmt(r["pidjax_ctrl_per_s"], ",.0f") if r["pidjax_ctrl_per_s"] else "skipped",
                    fmt(r["compile_s"], ".1f"),
                    fmt(r["python_control_ctrl_per_s"], ".1f"),
                    fmt(r["numpy_ctrl_per_s"], ",.0f"),
                    fmt(r["ratio_python_control"], ",.0f"),
                    fmt(r["ratio_numpy"], ".1f"),
                    fmt(r["pidjax_ctrl_per_s_per_core"], ",.0f"),
                    c_cell(r, c_section),
                    fmt(r["ratio_c_per_core"], ".2f"),
                ]
                for r in summary
            ],
        )
    )
    print(
        f"python-control: {counts['n_control']} controllers one at a time; the exact model uses pade(L, {PADE_ORDER}) "
        "as its delay. numpy: dfr2 by expm + einsum loop; exact by tests/reference.py with "
        f"{REFERENCE_NODES} trapezoidal nodes per sample at N = {counts['n_reference']}, and in the alternating "
        f"ratios with {MATCHED_NODES} (the fewest within the exact model's 0.5 %). pidjax per core: its rate on "
        f"every one of {pidjax.available_cores()} cores divided by their number; C: experiments/c/pid_loop.c on one "
        "core at the substeps that match pidjax's accuracy (the C loop section)."
    )
    print("Agreement of the baselines' indices with pidjax's on the same controllers (pidjax-stable ones):")
    labelled = [(f"python-control {r['model']:5} {r['setting']:8} ({r['delay_model']})", r) for r in pc_rows]
    labelled += [(numpy_label(r), r) for r in np_rows]
    for label, r in labelled:
        if "agreement_with_pidjax" in r:
            a = r["agreement_with_pidjax"]
            worst = a["worst_index"]
            print(
                f"  {label}: ISE rel. diff {a['max_rel_diff']['ise']:.1e}, worst {worst} {a['max_rel_diff'][worst]:.1e}"
                f", {a['excluded_unstable']} unstable excluded"
            )
    for r in np_rows:
        if "discretise_median_s" in r:
            alone, whole = r["discretise_median_s"], r["median_s"]
            print(f"  {numpy_label(r)}: expm discretisation alone {alone:.3f} s, whole baseline {whole:.3f} s")

    print(
        f"\nexact-model accuracy, L=0.1, {counts['n_accuracy']} controllers: pidjax's integrals against the "
        f"reference's ({INTEGRAL_NODES} and {2 * INTEGRAL_NODES} nodes/delay, Richardson), the reference's sampled "
        f"indices against its own at {counts['fine_nodes']} nodes/sample"
    )
    for label, a in accuracy["errors"].items():
        worst = a["worst_index"]
        print(
            f"  {label:32}: ISE rel. error {a['max_rel_diff']['ise']:.1e}, worst {worst} {a['max_rel_diff'][worst]:.1e}"
        )

    print_c(c_section)

    print("\nTargets (L=0.1)")
    print(
        table(
            ["target", "goal", "measured", "status"],
            [
                [c["target"], f"{c['goal']:,} {c['unit']}", fmt(c["measured"], ",.0f") + " " + c["unit"], c["status"]]
                for c in checks
            ],
        )
    )

    print(f"\nthreads, L=0.1: the default (every one of {pidjax.available_cores()} cores) against one")
    print(
        table(
            ["model", "N", "one thread ctrl/s", "default ctrl/s", "speed-up"],
            [
                [
                    model,
                    v["n"],
                    f"{v['one_thread']['ctrl_per_s']:,.0f}",
                    f"{v['default']['ctrl_per_s']:,.0f}",
                    f"{v['speedup']:.2f}",
                ]
                for model, v in threads.items()
            ],
        )
    )

    print(f"\nfloat32 against float64, L=0.1, relative error over {counts['n_error']} controllers (both stable)")
    print(
        table(
            ["model", *(f"{k} max" for k in pidjax.INDEX_NAMES), *(f"{k} median" for k in pidjax.INDEX_NAMES)],
            [
                [
                    model,
                    *(f"{v['relative_error'][k]['max']:.1e}" for k in pidjax.INDEX_NAMES),
                    *(f"{v['relative_error'][k]['median']:.1e}" for k in pidjax.INDEX_NAMES),
                ]
                for model, v in float32.items()
            ],
        )
    )
    print(f"float32 timing at N={counts['n_time']}")
    print(
        table(
            ["model", "float64 ctrl/s", "float32 ctrl/s", "float32 speed-up", "stable mismatches"],
            [
                [
                    model,
                    f"{v['float64']['ctrl_per_s']:,.0f}",
                    f"{v['float32']['ctrl_per_s']:,.0f}",
                    f"{v['speedup_float32']:.2f}",
                    v["stable_mismatches"],
                ]
                for model, v in float32.items()
            ],
        )
    )


def _write_part(args, part, load, config, **sections):
    """The report of one part of the benchmark (``--conventions-only``,
    ``--c-only``), beside the full run's, named after the part."""
    output = args.output.with_name(f"{NAME}_{part}.json")
    precision = "float32" if args.float32 else "float64"
    write_report(argparse.Namespace(**{**vars(args), "output": output}), NAME, load, precision, config, **sections)


def main():
    p = parser(__doc__.split("\n\n")[0], NAME)
    p.add_argument("--case-budget", type=float, default=60.0, help="skip a size whose estimated cost exceeds this (s)")
    p.add_argument(
        "--conventions-only",
        action="store_true",
        help="only the cost of the integral convention against the sampled one, at N=10000 (or 20 with --quick)",
    )
    p.add_argument(
        "--c-only",
        action="store_true",
        help="only pidjax per core against the C loop on one, at N=10000 (or 20 with --quick)",
    )
    args = p.parse_args()
    if args.conventions_only and args.c_only:
        p.error("--conventions-only and --c-only exclude each other")
    check_repeats(p, args)
    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    if args.conventions_only:
        load = load_average()
        n = 20 if args.quick else 10_000
        print(f"load average at start (1, 5, 15 min): {load}")
        conventions = bench_conventions(n, ALTERNATING_ROUNDS)
        _write_part(
            args,
            "conventions",
            load,
            {"dt": DT, "horizon": HORIZON, "n": n, "rounds": ALTERNATING_ROUNDS},
            conventions=conventions,
            targets={m: {"goal": goal, **conventions[f"{m} L=0.1"]} for m, goal in TARGETS.items()},
        )
        return
    c_config = {
        "c_cases": [" ".join(c) for c in C_CASES],
        "c_substeps": C_SUBSTEPS,
        "c_fine_substeps": C_FINE_SUBSTEPS,
        "c_match_controllers": C_MATCH,
    }
    if args.c_only:
        load = load_average()
        n, n_accuracy = (20, 5) if args.quick else (10_000, 20)
        print(f"load average at start (1, 5, 15 min): {load}")
        integrals = reference_integrals(gains("L=0.1", n_accuracy), SETTINGS["L=0.1"], INTEGRAL_NODES)
        c_section = c_comparison(n, integrals, args.repeats)
        print_c(c_section)
        config = {"dt": DT, "horizon": HORIZON, "n": n, "n_accuracy": n_accuracy, **c_config}
        _write_part(args, "c", load, config, c_loop=c_section)
        return
    if args.quick:
        sizes, dfr2_numpy, exact_numpy, n_control = (20,), (20,), 20, 2
        n_error, n_time, n_accuracy, fine_nodes = 20, 20, 5, 20
    else:
        sizes, dfr2_numpy, exact_numpy, n_control = (100, 1000, 10_000), (1000, 10_000), 1000, 100
        n_error, n_time, n_accuracy, fine_nodes = 1000, 10_000, 20, FINE_NODES
    dtype = "float32" if args.float32 else "float64"
    load = load_average()
    print(
        f"pidjax.evaluate, {N_SAMPLES} samples, {dtype}, median of {args.repeats} calls after a warm-up, "
        f"on every one of {pidjax.available_cores()} cores (python-control and numpy run on one; see 'threads')"
    )
    print(f"load average at start (1, 5, 15 min): {load}")

    jobs = numpy_jobs(dfr2_numpy, exact_numpy)
    pj_rows, pc_rows, np_rows, results = bench_cases(sizes, jobs, n_control, args.repeats, args.case_budget)
    float32 = bench_float32(n_error, n_time, args.repeats)
    threads = bench_threads(n_time, args.repeats)
    alternating = bench_alternating(n_time, n_control, ALTERNATING_ROUNDS)
    integrals = reference_integrals(gains("L=0.1", n_accuracy), SETTINGS["L=0.1"], INTEGRAL_NODES)
    c_section = c_comparison(n_time, integrals, args.repeats)
    summary = summary_rows(pj_rows, pc_rows, np_rows, c_section)
    accuracy = exact_accuracy(results, sizes[0], integrals, fine_nodes)
    checks = targets(summary, np_rows, alternating, args.quick)
    counts = {
        "n_control": n_control,
        "n_reference": exact_numpy,
        "n_accuracy": n_accuracy,
        "fine_nodes": fine_nodes,
        "n_error": n_error,
        "n_time": n_time,
    }

    print_report(summary, pc_rows, np_rows, accuracy, checks, float32, threads, c_section, counts)

    write_report(
        args,
        NAME,
        load,
        dtype,
        {
            "case_budget_s": args.case_budget,
            "dt": DT,
            "horizon": HORIZON,
            "n_samples": N_SAMPLES,
            "seed": SEED,
            "factors": FACTORS,
            "delays": {k: np.asarray(v).tolist() for k, v in SETTINGS.items()},
            "pade_order": PADE_ORDER,
            "reference_nodes_per_sample": [REFERENCE_NODES, MATCHED_NODES],
            "fine_nodes_per_sample": fine_nodes,
            **c_config,
        },
        summary=summary,
        pidjax=pj_rows,
        python_control=pc_rows,
        numpy=np_rows,
        exact_accuracy=accuracy,
        targets=checks,
        float32=float32,
        threads=threads,
        alternating=alternating,
        c_loop=c_section,
    )


if __name__ == "__main__":
    main()
