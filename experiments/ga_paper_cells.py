"""The paper's GA study in paper mode, many seeds: every cell against Table 2.

One ``pidjax.sweep`` call runs the 9 delays x 5 indices x N seeds (population
100, 300 generations, dfr2, plain sums), with the gradient refinement after
it. For the GA's value and the refined value, per cell: the worst and best
ratio to the paper's GA value over the seeds; overall: the worst cell and the
runs above the paper's value by more than 0.1 %.

    python experiments/ga_paper_cells.py [--seeds 20] [--encoding log-time|gains] [--no-warm-start]
"""

from __future__ import annotations

import argparse
import time

import _bench
import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

import pidjax  # noqa: E402
from pidjax import paper  # noqa: E402

TOLERANCE = 1.001


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--encoding", default="log-time", choices=pidjax.ENCODINGS)
    parser.add_argument("--no-warm-start", action="store_true")
    parser.add_argument("--generations", type=int, default=300)
    parser.add_argument("--output", default=None, help="JSON file (default results/ga_paper_cells*.json)")
    args = parser.parse_args()
    load = _bench.load_average()
    ga = pidjax.GA(
        population=100, generations=args.generations, encoding=args.encoding, warm_start=not args.no_warm_start
    )
    start = time.perf_counter()
    table = pidjax.sweep(paper.DELAYS, pidjax.INDEX_NAMES, args.seeds, loop=paper.LOOP, search=(ga, pidjax.Refine()))
    seconds = time.perf_counter() - start
    published = paper.table2_ga()
    rows = table.rows
    cells = [(d, n.upper()) for d in paper.DELAYS for n in pidjax.INDEX_NAMES]
    target = np.array([published[c] for c in cells])
    ga = np.array([r.ga_value for r in table.results]).reshape(len(cells), args.seeds) / target[:, None]
    refined = np.array([r.value for r in table.results]).reshape(len(cells), args.seeds) / target[:, None]
    unstable = sum(r["status"] != "ok" for r in rows)
    warm = "warm start" if not args.no_warm_start else "uniform initial population"
    print(f"{len(rows)} runs ({len(cells)} cells x {args.seeds} seeds) in one sweep: {seconds:.1f} s")
    print(f"encoding {args.encoding!r}, {warm}, population 100, {args.generations} generations, paper mode")
    print(f"{'L':>6} {'index':5} {'GA worst':>9} {'GA best':>9} {'refined worst':>13} {'refined best':>12}")
    for i, (d, n) in enumerate(cells):
        print(f"{d:>6} {n:5} {ga[i].max():9.4f} {ga[i].min():9.4f} {refined[i].max():13.4f} {refined[i].min():12.4f}")
    summary = {}
    for label, ratios in (("GA", ga), ("GA + refinement", refined)):
        worst_cell = int(np.argmax(ratios.max(axis=1)))
        spread = ratios.max(axis=1) / ratios.min(axis=1)
        above = int(np.sum(ratios > TOLERANCE))
        summary[label] = {
            "worst_ratio": float(ratios.max()),
            "worst_cell": list(cells[worst_cell]),
            "runs_above_paper_by_0.1_percent": above,
            "cells_with_a_run_above": int(np.sum(ratios.max(axis=1) > TOLERANCE)),
            "largest_spread_over_seeds": float(spread.max()),
            "median_spread_over_seeds": float(np.median(spread)),
        }
        print(
            f"{label}: worst ratio {ratios.max():.5f} (L = {cells[worst_cell][0]}, {cells[worst_cell][1]}); "
            f"runs above the paper by > 0.1 %: {above} of {ratios.size}; spread over seeds (worst / best) "
            f"median {np.median(spread):.4f}, largest {spread.max():.4f}"
        )
    print(f"runs with no stable candidate: {unstable}")
    suffix = ("" if args.encoding == "log-time" else "_gains") + ("_cold" if args.no_warm_start else "")
    output = args.output or _bench.RESULTS / f"ga_paper_cells{suffix}.json"
    config = {"seeds": args.seeds, "encoding": args.encoding, "warm_start": not args.no_warm_start}
    config["generations"] = args.generations
    _bench.write_json(
        _bench.pathlib.Path(output),
        {
            "benchmark": "ga_paper_cells",
            "environment": _bench.environment(load),
            "config": config,
            "seconds": seconds,
            "summary": summary,
            "ga_ratio": ga.tolist(),
            "refined_ratio": refined.tolist(),
            "no_stable_candidate": unstable,
        },
    )


if __name__ == "__main__":
    main()
