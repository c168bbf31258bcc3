"""The AMIGO test batch (pidjax.benchmarks.amigo_batch) tuned by pidjax.sweep,
against the AMIGO rule on each process's FOPDT (Skogestad's half rule) and
against SIMC.

Each process is first scaled in time to an ultimate period of 1 (``G(s)``
becomes ``G(s / Tu)``, its delay ``L / Tu``): the batch spans time constants
from 0.005 to 1000 s, and one loop (sample time, horizon) then fits every
process; IAE scales with time, so every ratio below is that of the process
itself. The rules' controllers (AMIGO on the FOPDT of Skogestad's half
rule, its integrating-process form on an IPDT; SIMC on the SOPDT, or FOPDT
or IPDT, of the half rule) are evaluated on the true loops first. Then two
tunings of the ideal PID on the true dead time, one sweep over the
whole batch each: the IAE of a unit load step at the plant input, and the
IAE of a unit setpoint step, each under Ms <= min(1.4, the Ms of each rule
that applies), per process: never above AMIGO's own design point, nor above
either rule's robustness, so that every ratio compares at the same or lower
Ms. Setpoint weight 1 for all.

Prints, and writes to ``--out``: per process the bound, the Ms and IAE of
the tuned, AMIGO and SIMC controllers and the ratios tuned / rule, the
median ratios per family, a figure of the ratios, and the wall time of the
whole batch (cold: compilation included); ``summary.json`` also holds each
controller's gains on the time-scaled process.

    python experiments/amigo_batch.py [--quick] [--families P1,P4] [--processes 'P1 T=0.3,P1 T=0.5']
        [--population 100] [--generations 300] [--steps 200] [--out amigo-results]

The search is the library's default (GA 100 x 300, then 200 refinement
steps) unless the options say otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

import pidjax

# The rules' gains in float64, so that their loops are evaluated in float64 too
# (float32 gains would keep float32 arithmetic).
jax.config.update("jax_enable_x64", True)

MS_BOUND = 1.4
HORIZON = 30.0  # ultimate periods
DT = 0.02


def scaled(plant, period):
    """``plant`` with time in units of ``period``: ``G(s / period)`` (the
    coefficient of ``s^k`` divided by ``period^k``), its delay ``L / period``."""

    def powers(coefficients):
        coefficients = np.asarray(coefficients, float)
        return coefficients / period ** np.arange(coefficients.size)[::-1]

    return pidjax.TransferFunction(powers(plant.num), powers(plant.den), plant.delay / period)


def rule_gains(name, plant):
    """The rule's controller, or None where the rule does not apply."""
    try:
        gains = np.asarray((pidjax.rules.amigo if name == "amigo" else pidjax.rules.simc)(plant), float)
    except ValueError:
        return None
    return gains if np.all(np.isfinite(gains)) else None


def _rule_measures(gains, plants, loop):
    """Per process ``(Ms, load IAE, setpoint IAE)`` of a rule's controllers
    (None where the rule does not apply or its loop is unstable), the whole
    batch in one call of each (one compilation, not one per process)."""
    applies = [k for k, g in enumerate(gains) if g is not None]
    out = [(None, None, None)] * len(gains)
    if not applies:
        return out
    batch = pidjax.stack([plants[k] for k in applies])
    found = np.stack([gains[k] for k in applies])
    margins = pidjax.margins(found, batch, loop=loop)
    load = pidjax.evaluate(found, batch, loop=loop, response="load").iae
    setpoint = pidjax.evaluate(found, batch, loop=loop).iae
    for i, k in enumerate(applies):
        if bool(margins.stable[i]):
            out[k] = (float(margins.ms[i]), float(load[i]), float(setpoint[i]))
    return out


def _tuned(plants, bounds, response, loop, search):
    """Each process's tuning of the ``response``'s IAE under its own Ms
    bound, by label: one sweep over the whole batch."""
    goal = pidjax.Goal(objective=response, constraints={"ms": [bounds[label] for label in plants]})
    table = pidjax.sweep(plants=plants, indices=["IAE"], goal=goal, loop=loop, search=search)
    return dict(zip(plants, table.results, strict=True))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a GA of 20 x 20 and 20 refinement steps, a smoke run")
    parser.add_argument("--population", type=int, default=pidjax.GA.population)
    parser.add_argument("--generations", type=int, default=pidjax.GA.generations)
    parser.add_argument("--steps", type=int, default=pidjax.Refine.steps, help="refinement steps")
    parser.add_argument("--families", help="comma-separated families (P1 ... P9); default all")
    parser.add_argument("--processes", help="comma-separated processes by label, e.g. 'P1 T=0.3,P1 T=0.5'")
    parser.add_argument("--out", default="amigo-results")
    args = parser.parse_args()
    batch = pidjax.benchmarks.amigo_batch()
    if args.families:
        keep = set(args.families.split(","))
        batch = {label: plant for label, plant in batch.items() if label.split()[0] in keep}
    if args.processes:
        wanted = args.processes.split(",")
        unknown = [label for label in wanted if label not in batch]
        if unknown:
            raise SystemExit(f"--processes: no process {unknown[0]!r} in the batch; labels read like 'P1 T=0.3'")
        batch = {label: batch[label] for label in wanted}
    started = time.perf_counter()
    # One call for the whole batch: one compilation, not one per order.
    _, tu = pidjax.ultimate(pidjax.stack(list(batch.values())))
    periods = {label: float(t) for label, t in zip(batch, np.asarray(tu), strict=True)}
    plants = {label: scaled(plant, periods[label]) for label, plant in batch.items()}
    loop = pidjax.Loop(dt=DT, horizon=HORIZON)
    labels = list(plants)
    rules = {name: [rule_gains(name, plants[label]) for label in labels] for name in ("amigo", "simc")}
    measured = {name: _rule_measures(found, list(plants.values()), loop) for name, found in rules.items()}
    # Never above AMIGO's design point, nor above either rule's own Ms.
    bounds = {
        label: min([MS_BOUND] + [measured[name][k][0] for name in rules if measured[name][k][0]])
        for k, label in enumerate(labels)
    }
    if args.quick:
        args.population, args.generations, args.steps = 20, 20, 20
    search = (pidjax.GA(population=args.population, generations=args.generations), pidjax.Refine(steps=args.steps))
    tables = {response: _tuned(plants, bounds, response, loop, search) for response in ("load", "setpoint")}

    rows, gains = [], {}
    for k, label in enumerate(labels):
        row = {"process": label, "Tu": periods[label], "ms_bound": bounds[label]}
        load, setpoint = tables["load"][label], tables["setpoint"][label]
        # Kp, Ki, Kd on the time-scaled process, for checking a tuning afresh.
        gains[label] = {"load": load.gains, "setpoint": setpoint.gains} | {name: rules[name][k] for name in rules}
        gains[label] = {name: None if g is None else [float(v) for v in g] for name, g in gains[label].items()}
        row.update(tuned_status=load.status, tuned_ms=(load.margins or {}).get("ms"))
        row.update(tuned_load_iae=load.load["iae"] if load.load else None)
        row.update(tuned_setpoint_ms=(setpoint.margins or {}).get("ms"))
        row.update(tuned_setpoint_iae=setpoint.value if setpoint.status == "ok" else None)
        for name in ("amigo", "simc"):
            ms, load_iae, setpoint_iae = measured[name][k]
            row.update({f"{name}_ms": ms, f"{name}_load_iae": load_iae, f"{name}_setpoint_iae": setpoint_iae})
            for kind in ("load", "setpoint"):
                tuned, rule = row[f"tuned_{kind}_iae"], row[f"{name}_{kind}_iae"]
                row[f"{kind}_ratio_{name}"] = tuned / rule if tuned is not None and rule else None
        rows.append(row)
    seconds = time.perf_counter() - started

    os.makedirs(args.out, exist_ok=True)
    columns = list(rows[0])
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in rows:
        cells = [f"{v:.4g}" if isinstance(v, float) else ("-" if v is None else str(v)) for v in row.values()]
        lines.append("| " + " | ".join(cells) + " |")
    table = "\n".join(lines) + "\n"
    with open(os.path.join(args.out, "amigo_batch.md"), "w") as handle:
        handle.write(table)
    summary = {"processes": len(rows), "seconds": seconds, "search": repr(search)}
    for kind in ("load", "setpoint"):
        for name in ("amigo", "simc"):
            ratios = np.array([r[f"{kind}_ratio_{name}"] for r in rows if r.get(f"{kind}_ratio_{name}") is not None])
            if ratios.size:
                summary[f"{kind}_{name}"] = {
                    "compared": int(ratios.size),
                    "median_ratio": float(np.median(ratios)),
                    "best_ratio": float(np.min(ratios)),
                    "worst_ratio": float(np.max(ratios)),
                    "tuned_worse": int(np.sum(ratios > 1.0)),
                }
    families = _families(rows)
    with open(os.path.join(args.out, "families.md"), "w") as handle:
        handle.write(families)
    with open(os.path.join(args.out, "summary.json"), "w") as handle:
        json.dump({"summary": summary, "rows": rows, "gains": gains}, handle, indent=1)
    _figure(rows, os.path.join(args.out, "amigo_batch.png"))
    print(table)
    print(families)
    print(json.dumps(summary, indent=1))


def _families(rows):
    """Per family: its processes, and the median (and largest) ratio of the
    tuned IAE to each rule's, over the processes where the rule applies."""
    lines = [
        "| family | processes | load / AMIGO | load / SIMC | setpoint / AMIGO | setpoint / SIMC |",
        "|---|---|---|---|---|---|",
    ]
    for family in dict.fromkeys(r["process"].split()[0] for r in rows):
        members = [r for r in rows if r["process"].split()[0] == family]
        cells = []
        for key in ("load_ratio_amigo", "load_ratio_simc", "setpoint_ratio_amigo", "setpoint_ratio_simc"):
            ratios = [r[key] for r in members if r[key] is not None]
            cells.append(f"{np.median(ratios):.2f} (max {max(ratios):.2f})" if ratios else "-")
        lines.append(f"| {family} | {len(members)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _figure(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(12, 6.5), sharex=True)
    x = np.arange(len(rows))
    for ax, kind in zip(axes, ("load", "setpoint"), strict=True):
        for name, marker in (("amigo", "o"), ("simc", "s")):
            ratios = [r.get(f"{kind}_ratio_{name}") for r in rows]
            ax.plot(x, [np.nan if v is None else v for v in ratios], marker, ms=3.5, label=f"tuned / {name.upper()}")
        ax.axhline(1.0, color="gray", lw=0.8)
        ax.set_ylabel(f"{kind} IAE ratio")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    families = [r["process"].split()[0] for r in rows]
    starts = [k for k in range(len(rows)) if k == 0 or families[k] != families[k - 1]]
    axes[1].set_xticks(starts, [families[k] for k in starts])
    axes[1].set_xlabel("process (grouped by family)")
    axes[0].set_title(
        "The AMIGO batch: IAE of the tuned PID (Ms <= min(1.4, the rules' Ms)) over the rules'; "
        "below 1 the tuned is better"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
