"""The paper's whole GA study (9 delays x 5 indices, population 100, 300
generations, paper mode) as one ``pidjax.sweep`` call, against a pygad GA
whose fitness is a python-control simulation of the same loop.

pidjax is timed in this fresh process, so its first call includes tracing
and compilation; a second call gives the steady time, and a third adds the
gradient refinement. pygad runs a reduced budget (a few generations of a
small population on a few cells); its evaluations per second give the
extrapolated time of the full study (45 runs x 30 000 evaluations) and the
ratio to pidjax's wall time including compilation.

    python experiments/bench_ga.py [--quick] [--pygad-generations 10]
"""

from __future__ import annotations

import sys
import time

import _bench
import control
import jax
import numpy as np
import pygad

jax.config.update("jax_enable_x64", True)

import pidjax  # noqa: E402
from pidjax import paper  # noqa: E402

TARGET_S = 30.0
DFR2 = (0.0954, 0.49)


def control_index(gains, delay, index):
    """The paper's index of one controller by python-control (DFR loop, plain sums)."""
    kp, ki, kd = gains
    a2, a1 = DFR2
    c = control.tf([kd, kp, ki], [1, 0])
    loop = c * control.tf([1], [1, 1]) * control.tf([a2 * delay**2, -a1 * delay, 1], [a2 * delay**2, a1 * delay, 1])
    t = np.arange(int(round(paper.HORIZON / paper.DT)) + 1) * paper.DT
    e = 1.0 - control.step_response(control.feedback(loop, 1), T=t).outputs
    if not np.all(np.isfinite(e)) or np.max(np.abs(e)) > 1e6:
        return pidjax.UNSTABLE_PENALTY
    sums = {"ise": np.sum(e**2), "iae": np.sum(np.abs(e)), "itae": np.sum(t * np.abs(e)), "itse": np.sum(t * e**2)}
    sums["mse"] = sums["ise"] / t.size
    return float(sums[index])


def pygad_rate(cells, population, generations):
    """Evaluations per second of pygad with the python-control fitness."""
    evaluations, seconds = 0, 0.0
    for delay, index in cells:
        ku, tu = (float(v) for v in pidjax.ultimate(pidjax.FOPDT(1.0, 1.0, delay), delay_model=pidjax.DFR2()))
        space = [{"low": 0.0, "high": ku}, {"low": 0.0, "high": 2 * ku / tu}, {"low": 0.0, "high": 0.25 * ku * tu}]
        count = [0]

        def fitness(_ga, solution, _idx, delay=delay, index=index, count=count):
            count[0] += 1
            return -control_index(solution, delay, index)

        ga = pygad.GA(
            num_generations=generations,
            num_parents_mating=population // 2,
            sol_per_pop=population,
            num_genes=3,
            gene_space=space,
            fitness_func=fitness,
            random_seed=0,
            suppress_warnings=True,
        )
        start = time.perf_counter()
        ga.run()
        seconds += time.perf_counter() - start
        evaluations += count[0]
    return evaluations, seconds


def main():
    p = _bench.parser(__doc__.splitlines()[0], "bench_ga")
    p.add_argument("--pygad-population", type=int, default=20)
    p.add_argument("--pygad-generations", type=int, default=10)
    args = p.parse_args()
    _bench.check_repeats(p, args)
    load = _bench.load_average()
    delays = paper.DELAYS[:2] if args.quick else paper.DELAYS
    generations = 10 if args.quick else 300
    ga = pidjax.GA(population=100, generations=generations)
    cells = len(delays) * len(pidjax.INDEX_NAMES)
    study = {"delays": list(delays), "cells": cells, "population": 100, "generations": generations}

    def run(refine):
        start = time.perf_counter()
        search = (ga, pidjax.Refine()) if refine else ga
        table = pidjax.sweep(delays, pidjax.INDEX_NAMES, 1, loop=paper.LOOP, search=search)
        return table, time.perf_counter() - start

    table, first = run(False)
    _, steady = run(False)
    refined, with_refinement = run(True)
    published = paper.table2_ga()
    ratios = [r.ga_value / published[(r.delay, r.index)] for r in table.results]
    refined_ratios = [r.value / published[(r.delay, r.index)] for r in refined.results]
    evaluations = cells * 100 * generations
    pidjax_row = {
        "wall_s_including_compile": first,
        "wall_s_steady": steady,
        "wall_s_with_refinement_first_call": with_refinement,
        "evaluations": evaluations,
        "evaluations_per_s_steady": evaluations / steady,
        "worst_ratio_to_paper_ga": max(ratios),
        "worst_ratio_to_paper_refined": max(refined_ratios),
        "cells_above_paper_by_0.1_percent": int(sum(r > 1.001 for r in ratios)),
    }
    print(f"pidjax, {cells} cells x 100 x {generations} in one sweep call, paper mode, 1 seed:")
    print(f"  first call (tracing + compile + run): {first:.1f} s   target <= {TARGET_S:.0f} s")
    print(f"  second call: {steady:.1f} s ({evaluations / steady:,.0f} evaluations/s)")
    print(f"  with the refinement (its compile included): {with_refinement:.1f} s")
    print(f"  worst GA / paper {max(ratios):.4f}, refined / paper {max(refined_ratios):.4f}")

    picked = [(d, n) for d in (0.1, 1.0) for n in ("itae",)][: 1 if args.quick else 2]
    count, seconds = pygad_rate(picked, args.pygad_population, 1 if args.quick else args.pygad_generations)
    rate = count / seconds
    full = cells * 100 * 300
    extrapolated = full / rate
    ratio = extrapolated / first if not args.quick else None
    steady_ratio = extrapolated / steady if not args.quick else None
    baseline = {
        "cells": picked,
        "population": args.pygad_population,
        "generations": args.pygad_generations,
        "evaluations": count,
        "seconds": seconds,
        "evaluations_per_s": rate,
        "full_study_evaluations": full,
        "extrapolated_full_study_s": extrapolated,
        "ratio_extrapolated_to_pidjax_first_call": ratio,
        "ratio_extrapolated_to_pidjax_second_call": steady_ratio,
    }
    print(f"pygad + python-control, {count} evaluations in {seconds:.1f} s: {rate:.1f} evaluations/s")
    print(f"  the full study ({full:,} evaluations) extrapolated: {extrapolated / 3600:.1f} h")
    if ratio is not None:
        print(f"  ratio to pidjax's first call: {ratio:,.0f} x; to its second call: {steady_ratio:,.0f} x")
    met = first <= TARGET_S
    if not args.quick:
        print(f"target (<= {TARGET_S:.0f} s including compile): {'MET' if met else 'NOT MET'}")
    _bench.write_report(args, "bench_ga", load, "float64", study, pidjax=pidjax_row, pygad=baseline)
    return 0 if met or args.quick else 1


if __name__ == "__main__":
    sys.exit(main())
