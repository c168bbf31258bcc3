"""Load-disturbance rejection, checked against published tuning rules.

1. Zhuang and Atherton (1993) fitted formulas to numerically found optima of
   ISE and ISTE (pidjax's ITSE), for the setpoint and for a load at the plant
   input, L/T from 0.1 to 1 (``pidjax.rules.zhuang_atherton``). pidjax's GA,
   run for the same index and objective on the same FOPDT with the true dead
   time, should reach their value or a little below it (a fit of optima is
   not itself optimal) with gains close to theirs.
2. AMIGO (Astrom and Hagglund, 2004) targets load rejection at Ms about 1.4.
   pidjax tunes the load IAE under Ms <= AMIGO's own Ms, and then jointly
   with the setpoint weight b for setpoint IAE + load IAE, in AMIGO's
   structure (c = 0): the load IAE it reaches against AMIGO's, and the
   setpoint IAE, each with its b (AMIGO's from its rule).

Run: python experiments/load_rejection.py [--delays 0.1 0.25 0.5 0.75 1.0]
[--population 100] [--generations 300] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import pidjax  # noqa: E402

TARGETS = {"disturbance": "load", "setpoint": "setpoint"}
# Zhuang-Atherton's criterion names and pidjax's index for each.
CRITERIA = {"ISE": "ISE", "ISTE": "ITSE"}


def _value(gains, plant, index, objective, options=None):
    step = "load" if objective == "load" else "setpoint"
    values = pidjax.evaluate(np.asarray(gains), plant, loop=pidjax.Loop(options=options), response=step)
    return np.asarray(getattr(values, index.lower()))


def zhuang_atherton_check(delays, search):
    rows = []
    for target, objective in TARGETS.items():
        table = pidjax.sweep(delays, list(CRITERIA.values()), 1, goal=pidjax.Goal(objective=objective), search=search)
        found = {(r.delay, r.index): r for r in table.results}
        for criterion, index in CRITERIA.items():
            plant = pidjax.FOPDT(1.0, 1.0, np.asarray(delays))
            rule = np.asarray(pidjax.rules.zhuang_atherton(plant, criterion=criterion, target=target))
            published = _value(rule, plant, index, objective)
            for j, delay in enumerate(delays):
                result = found[(float(delay), index)]
                rows.append(
                    {
                        "target": target,
                        "index": index,
                        "delay": float(delay),
                        "rule_value": float(published[j]),
                        "ga_value": result.value,
                        "ratio": result.value / float(published[j]),
                        "rule_gains": [float(g) for g in rule[j]],
                        "ga_gains": list(result.gains),
                        "largest_gain_difference_percent": float(
                            100 * np.max(np.abs(np.asarray(result.gains) / rule[j] - 1))
                        ),
                    }
                )
    return rows


def amigo_check(delays, search):
    rows = []
    for delay in delays:
        plant = pidjax.FOPDT(1.0, 1.0, float(delay))
        gains = np.asarray(pidjax.rules.amigo(plant))
        options = pidjax.rules.options("amigo", plant)
        ms = float(pidjax.margins(gains, plant).ms)
        load_tuned = pidjax.tune(
            plant, "IAE", goal=pidjax.Goal(objective="load", constraints={"ms": ms}), search=search
        )
        # AMIGO's structure: no setpoint in the derivative (c = 0).
        two_dof = pidjax.tune(
            plant,
            "IAE",
            loop=pidjax.Loop(options=pidjax.PIDOptions(derivative_setpoint_weight=0.0)),
            goal=pidjax.Goal(objective="combined", constraints={"ms": ms}, tune_setpoint_weight=True),
            search=search,
        )
        row = {"delay": float(delay), "amigo_ms": ms, "amigo_b": float(options.setpoint_weight)}
        row["amigo_load_iae"] = float(_value(gains, plant, "IAE", "load"))
        row["amigo_setpoint_iae"] = float(_value(gains, plant, "IAE", "setpoint", options))
        row["load_tuned_load_iae"] = load_tuned.value
        row["load_tuned_ms"] = load_tuned.margins["ms"]
        row["combined_b"] = two_dof.setpoint_weight
        row["combined_load_iae"] = two_dof.load["iae"]
        row["combined_setpoint_iae"] = two_dof.indices["iae"]
        row["combined_ms"] = two_dof.margins["ms"]
        rows.append(row)
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--delays", type=float, nargs="+", default=[0.1, 0.25, 0.5, 0.75, 1.0])
    parser.add_argument("--population", type=int, default=100)
    parser.add_argument("--generations", type=int, default=300)
    parser.add_argument("--out", help="folder for load_rejection.json")
    args = parser.parse_args()
    settings = {"population": args.population, "generations": args.generations}
    search = (pidjax.GA(**settings), pidjax.Refine())
    start = time.perf_counter()
    za = zhuang_atherton_check(args.delays, search)
    amigo = amigo_check(args.delays, search)
    seconds = time.perf_counter() - start

    print("Zhuang-Atherton optimum rules against pidjax's GA (true dead time, ratio GA / rule):")
    print("| target | index | L | rule | GA | ratio | largest gain difference |")
    print("|---|---|---|---|---|---|---|")
    for r in za:
        print(
            f"| {r['target']} | {r['index']} | {r['delay']:g} | {r['rule_value']:.5g} | {r['ga_value']:.5g} | "
            f"{r['ratio']:.4f} | {r['largest_gain_difference_percent']:.1f} % |"
        )
    print("\nAMIGO against pidjax under AMIGO's own Ms (IAE of the unit load step; setpoint IAE with each b):")
    print(
        "| L | AMIGO Ms | AMIGO load IAE | load-tuned load IAE | ratio | combined b | combined load IAE |"
        " AMIGO setpoint IAE (b) | combined setpoint IAE |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in amigo:
        print(
            f"| {r['delay']:g} | {r['amigo_ms']:.3f} | {r['amigo_load_iae']:.4f} | {r['load_tuned_load_iae']:.4f} | "
            f"{r['load_tuned_load_iae'] / r['amigo_load_iae']:.3f} | {r['combined_b']:.2f} | "
            f"{r['combined_load_iae']:.4f} | {r['amigo_setpoint_iae']:.4f} ({r['amigo_b']:g}) | "
            f"{r['combined_setpoint_iae']:.4f} |"
        )
    ratios = [r["ratio"] for r in za]
    print(f"\nGA / rule: median {np.median(ratios):.4f}, largest {max(ratios):.4f}; {seconds:.0f} s")
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "load_rejection.json"), "w") as handle:
            report = {"zhuang_atherton": za, "amigo": amigo, "settings": settings, "seconds": seconds}
            json.dump(report, handle, indent=2)


if __name__ == "__main__":
    main()
