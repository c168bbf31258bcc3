"""What the paper could not see: its controllers on a true dead time, its GA
re-run there, and its Conclusion 3 (convergence) with paper-style boxes."""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from pidjax import paper
from pidjax.analysis.evaluation import margins, simulate
from pidjax.analysis.measures import INDEX_NAMES, UNSTABLE_PENALTY, Indices, step_metrics_from_response
from pidjax.analysis.settings import Loop
from pidjax.models.delay import DFR2, Exact
from pidjax.models.plants import FOPDT
from pidjax.scale.sweep import sweep
from pidjax.tuning.settings import GA

# The same loop with a true dead time (indices as textbook integrals), and
# the paper's DFR loop; the check computes both models' indices as
# integrals, so that they compare directly.
TRUE_LOOP = Loop(delay_model=Exact(), convention="integral", dt=paper.DT, horizon=paper.HORIZON)
DFR_LOOP = Loop(delay_model=DFR2(), convention="integral", dt=paper.DT, horizon=paper.HORIZON)
# A run "reaches" a value when it is at most 0.1 % above it.
REACHED = 1.001
# Paper-style boxes: per delay and gain, the range the Ziegler-Nichols and
# Iterative Method gains span, widened by this factor each way.
PAPER_BOX_WIDEN = 2.0
ARMS = (
    ("paper box", "per delay, the range of the ZN and IM gains widened 2x each way; (Kp, Ki, Kd) genes; uniform start"),
    ("auto box, gains", "bounds='auto', encoding='gains', warm_start=False"),
    ("pidjax default", "bounds='auto', encoding='log-time', warm_start=True"),
)
_STEP_FIELDS = ("overshoot_percent", "settling_time", "rise_time", "peak_time")


def _value(value, stable):
    return float(value) if stable else None


def _order(values, labels):
    """Method labels best first; unstable ones (None) last, in input order."""
    ranked = sorted((v, i) for i, v in enumerate(values) if v is not None)
    return [labels[i] for _, i in ranked] + [labels[i] for i, v in enumerate(values) if v is None]


def _kendall_tau(first, second):
    """Kendall's tau between two orderings of the same labels."""
    position = {label: k for k, label in enumerate(second)}
    ranks = [position[label] for label in first]
    n = len(ranks)
    concordant = sum(1 for i in range(n) for j in range(i + 1, n) if ranks[i] < ranks[j])
    pairs = n * (n - 1) // 2
    return (2 * concordant - pairs) / pairs


def _both_models(stacked, dfr_margins):
    """The controllers ``stacked (methods, delays, 3)`` in the DFR and the
    true-delay loop: per model its indices, step measures and margins as
    dicts of ``(methods, delays)`` arrays, and its step responses."""
    delays = np.asarray(paper.DELAYS)
    flat = FOPDT(1.0, 1.0, np.tile(delays, stacked.shape[0]))
    shape = stacked.shape[:2]
    plant = FOPDT(1.0, 1.0, delays)
    reports, trajectories = {}, {}
    for model, loop in (("dfr", DFR_LOOP), ("true", TRUE_LOOP)):
        response = simulate(stacked, plant, loop=dataclasses.replace(loop, convention="integral"), indices=True)
        if model == "dfr" and dfr_margins is not None:
            margin = dfr_margins
        else:
            margin = margins(stacked.reshape(-1, 3), flat, loop=loop)
        # Indices and step measures from the one simulation (integral action
        # makes every final value 1).
        indices = Indices(*(np.asarray(v) for v in response.indices))
        steps = step_metrics_from_response(response.time, response.output, np.ones(shape), stable=indices.stable)
        reports[model] = [
            {k: np.asarray(v).reshape(shape) for k, v in group._asdict().items()} for group in (indices, steps, margin)
        ]
        trajectories[model] = response
    return reports, trajectories


def _rankings(reports, stable, names) -> list:
    """Per delay and index, the methods ``names`` in order in each model,
    whether the best is the same, and Kendall's tau between the orders."""
    ranking = []
    for j, delay in enumerate(paper.DELAYS):
        for name in INDEX_NAMES:
            orders = {}
            for model in ("dfr", "true"):
                values = [_value(reports[model][0][name][k, j], stable[model][k, j]) for k in range(len(names))]
                orders[model] = _order(values, names)
            ranking.append(
                {
                    "delay": float(delay),
                    "index": name.upper(),
                    "order_dfr": " < ".join(orders["dfr"]),
                    "order_true": " < ".join(orders["true"]),
                    "same_best": orders["dfr"][0] == orders["true"][0],
                    "kendall_tau": _kendall_tau(orders["dfr"], orders["true"]),
                }
            )
    return ranking


def true_delay_check(gains: dict, labels: dict, dfr_margins=None) -> dict:
    """The paper's controllers (DFR-tuned) on the true dead time.

    Every method's gains at every paper delay, evaluated as integrals with
    the second-order DFR approximant (the paper's model) and with the exact
    delay: stability, the jump ``y(0+)`` that the biproper approximant lets
    through an ideal derivative (``Kd / (1 + Kd)`` for this plant; a true
    dead time has none), each index, the step measures, Ms and the
    critical Kp (the paper's SM), and the ranking of the methods per delay
    and index in each model.

    ``dfr_margins``: the controllers' :class:`~pidjax.Margins` in the DFR
    model ``(methods, delays)``, when the caller has them already.

    Returns:
        ``{"measures", "indices", "ranking", "findings", "trajectories"}``:
        rows for the tables, a few counted findings and the two models' step
        responses (:class:`~pidjax.Trajectory`, ``(methods, delays, samples)``).
    """
    methods = list(gains)
    delays = np.asarray(paper.DELAYS)
    stacked = np.stack([gains[m] for m in methods])
    reports, trajectories = _both_models(stacked, dfr_margins)
    jump = np.asarray(trajectories["dfr"].output)[..., 0]
    stable = {model: reports[model][0]["stable"].astype(bool) for model in reports}

    measures, index_rows = [], []
    for k, method in enumerate(methods):
        for j, delay in enumerate(delays):
            row = {"method": labels[method], "delay": float(delay)}
            row.update(dict(zip(("kp", "ki", "kd"), map(float, stacked[k, j]), strict=True)))
            row.update(y0_dfr=float(jump[k, j]), stable_dfr=bool(stable["dfr"][k, j]))
            row["stable_true"] = bool(stable["true"][k, j])
            for name in _STEP_FIELDS:
                for model in ("dfr", "true"):
                    row[f"{name}_{model}"] = _value(reports[model][1][name][k, j], stable[model][k, j])
            for name in ("ms", "critical_kp"):
                for model in ("dfr", "true"):
                    row[f"{name}_{model}"] = _value(reports[model][2][name][k, j], stable[model][k, j])
            measures.append(row)
            for name in INDEX_NAMES:
                dfr = _value(reports["dfr"][0][name][k, j], stable["dfr"][k, j])
                true = _value(reports["true"][0][name][k, j], stable["true"][k, j])
                index_rows.append(
                    {
                        "method": labels[method],
                        "delay": float(delay),
                        "index": name.upper(),
                        "dfr": dfr,
                        "true": true,
                        "ratio_true_to_dfr": None if dfr is None or true is None else true / dfr,
                    }
                )
    ranking = _rankings(reports, stable, [labels[m] for m in methods])
    ga = [k for k, m in enumerate(methods) if m.startswith("ga_")]
    findings = {
        "unstable_on_true_delay": [
            f"{labels[methods[k]]} at L = {delays[j]}"
            for k in range(len(methods))
            for j in range(delays.size)
            if stable["dfr"][k, j] and not stable["true"][k, j]
        ],
        "largest_y0_dfr": float(np.max(jump[ga])),
        "cells_whose_best_method_changes": sum(not r["same_best"] for r in ranking),
        "cells": len(ranking),
        "median_kendall_tau": float(np.median([r["kendall_tau"] for r in ranking])),
    }
    return {
        "measures": measures,
        "indices": index_rows,
        "ranking": ranking,
        "findings": findings,
        "trajectories": trajectories,
    }


def true_delay_reoptimised(check: dict, seeds: int, generations: int, progress=None, population: int = 100) -> dict:
    """The paper's GA study re-run on the true dead time (integral indices,
    population 100, ``generations``, the best of ``seeds`` runs per cell, no
    refinement), beside the DFR optima of :func:`true_delay_check`: how the
    optimal gains move, and how much worse the DFR optimum does on the true
    delay than the true optimum.
    """
    table = sweep(
        paper.DELAYS,
        INDEX_NAMES,
        seeds,
        loop=TRUE_LOOP,
        search=GA(population=population, generations=generations),
        progress=_staged("true-delay GA", progress),
    )
    best = {}
    for cell, runs in table.by_cell().items():
        stable = [r for r in runs if r.gains is not None]
        if stable:
            best[cell] = min(stable, key=lambda r: r.value)
    dfr = {(r["delay"], r["method"]): r for r in check["measures"]}
    on_true = {(r["delay"], r["method"], r["index"]): r["true"] for r in check["indices"]}
    rows = []
    for delay in paper.DELAYS:
        for name in INDEX_NAMES:
            label = f"GA {name.upper()}"
            found = best.get((delay, name.upper()))
            row = {"delay": delay, "index": name.upper()}
            row.update({f"{g}_dfr": dfr[(delay, label)][g] for g in ("kp", "ki", "kd")})
            row.update(
                {f"{g}_true": None if found is None else found.gains[i] for i, g in enumerate(("kp", "ki", "kd"))}
            )
            mine = None if found is None else found.value
            theirs = on_true[(delay, label, name.upper())]
            row.update(dfr_optimum_on_true=theirs, true_optimum=mine)
            row["dfr_optimum_excess_percent"] = None if mine is None or theirs is None else 100 * (theirs / mine - 1)
            for step_name in _STEP_FIELDS:
                row[f"{step_name}_true"] = None if found is None else found.step_metrics[step_name]
            row["ms_true"] = None if found is None else found.margins["ms"]
            rows.append(row)
    return {"rows": rows, "results": table.results}


def paper_style_bounds(zn_gains, im_gains, widen: float = PAPER_BOX_WIDEN):
    """Per delay, the box the Ziegler-Nichols and Iterative Method gains span,
    from ``min / widen`` to ``max * widen`` in each of Kp, Ki, Kd; the paper
    chose its boxes "according to the Iterative Method and Ziegler-Nichols
    rule value range". ``(delays, 2, 3)``."""
    zn, im = np.asarray(zn_gains, float), np.asarray(im_gains, float)
    return np.stack([np.minimum(zn, im) / widen, np.maximum(zn, im) * widen], axis=1)


def _staged(prefix, progress):
    if progress is None:
        return None
    return lambda stage, done, total: progress(f"{prefix}: {stage}", done, total)


def bounds_study(default_runs: dict, box, seeds: int, generations: int, progress=None, population: int = 100) -> dict:
    """The paper's Conclusion 3, measured: ``seeds`` GA runs per cell in each
    of :data:`ARMS`; per cell and arm, how many runs reach the paper's value
    and the best value any run found (within 0.1 %), and their spread.

    ``default_runs`` holds the pidjax-default arm's runs by cell (the main
    study's); ``box`` is the paper-style ``(delays, 2, 3)`` box. Returns the
    rows, the totals per arm, every arm's runs by cell and each cell's best
    value.
    """
    search = GA(population=population, generations=generations, encoding="gains", warm_start=False)
    runs = {"pidjax default": default_runs}
    for arm, bounds in (("paper box", box), ("auto box, gains", "auto")):
        arm_search = dataclasses.replace(search, bounds=bounds)
        table = sweep(
            paper.DELAYS, INDEX_NAMES, seeds, loop=paper.LOOP, search=arm_search, progress=_staged(arm, progress)
        )
        runs[arm] = table.by_cell()
    published = paper.table2_ga()
    rows, best_values = [], {}
    for j, delay in enumerate(paper.DELAYS):
        for name in INDEX_NAMES:
            cell = (delay, name.upper())
            everything = [r for arm, _ in ARMS for r in runs[arm][cell]]
            best = min(everything, key=lambda r: r.ga_value)
            best_values[cell] = best.ga_value
            inside = bool(np.all((box[j, 0] <= best.gains) & (best.gains <= box[j, 1]))) if best.gains else False
            for arm, _ in ARMS:
                values = np.array([r.ga_value for r in runs[arm][cell]])
                found = values < UNSTABLE_PENALTY
                rows.append(
                    {
                        "delay": delay,
                        "index": name.upper(),
                        "arm": arm,
                        "runs": int(values.size),
                        "reach_paper": int(np.sum(values <= published[cell] * REACHED)),
                        "reach_best": int(np.sum(values <= best.ga_value * REACHED)),
                        "best_ratio_to_best": float(values.min() / best.ga_value),
                        "median_ratio_to_best": float(np.median(values) / best.ga_value),
                        "worst_ratio_to_best": float(values.max() / best.ga_value),
                        "no_stable_candidate": int(np.sum(~found)),
                        "best_ratio_to_paper": float(best.ga_value / published[cell]),
                        "best_inside_paper_box": inside,
                    }
                )
    totals = []
    for arm, definition in ARMS:
        mine = [r for r in rows if r["arm"] == arm]
        count = sum(r["runs"] for r in mine)
        totals.append(
            {
                "arm": arm,
                "definition": definition,
                "runs": count,
                "reach_best_percent": 100 * sum(r["reach_best"] for r in mine) / count,
                "reach_paper_percent": 100 * sum(r["reach_paper"] for r in mine) / count,
                "cells_never_reaching_best": sum(r["reach_best"] == 0 for r in mine),
                "cells_every_run_reaching_best": sum(r["reach_best"] == r["runs"] for r in mine),
                "largest_worst_ratio_to_best": max(r["worst_ratio_to_best"] for r in mine),
            }
        )
    return {"rows": rows, "totals": totals, "runs": runs, "best": best_values}


def true_delay_figures(out, check, labels, reoptimised=None) -> list[str]:
    """``true_delay_steps.png``, ``true_delay_indices.png`` and, with the
    re-optimised study, ``true_delay_gains.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    delays = np.asarray(paper.DELAYS)
    methods = list(labels)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    written = []

    def save(fig, name):
        fig.savefig(os.path.join(out, name), dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(name)

    shown = [m for m in ("ziegler_nichols", "ga_ISE", "ga_ITAE") if m in methods]
    time_axis = np.asarray(check["trajectories"]["dfr"].time)
    dfr = np.asarray(check["trajectories"]["dfr"].output)
    true = np.asarray(check["trajectories"]["true"].output)
    fig, axes = plt.subplots(3, 3, figsize=(12, 9))
    for j, ax in enumerate(axes.ravel()):
        for method in shown:
            k, color = methods.index(method), colors[methods.index(method) % len(colors)]
            ax.plot(time_axis, dfr[k, j], "--", lw=1, color=color, label=f"{labels[method]}, DFR")
            ax.plot(
                time_axis, np.clip(true[k, j], -1, 3), "-", lw=1, color=color, label=f"{labels[method]}, true delay"
            )
        ax.set_xlim(0, min(3.0, 0.3 + 10 * delays[j]))
        ax.set_ylim(-0.2, 2.2)
        ax.axhline(1.0, color="k", lw=0.5)
        ax.set_title(f"L = {delays[j]} s")
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=6)
    fig.subplots_adjust(hspace=0.45)
    fig.suptitle("The paper's controllers: DFR model (dashed) against the true dead time (solid)")
    save(fig, "true_delay_steps.png")

    ratio = {(r["method"], r["delay"], r["index"]): r["ratio_true_to_dfr"] for r in check["indices"]}
    fig, axes = plt.subplots(1, 5, figsize=(18, 3.6), sharey=True)
    for ax, name in zip(axes, INDEX_NAMES, strict=True):
        for k, method in enumerate(methods):
            values = [ratio[(labels[method], float(d), name.upper())] for d in delays]
            shown_values = [np.nan if v is None else v for v in values]
            color = colors[k % len(colors)]
            ax.plot(delays, shown_values, "-o", ms=3, color=color, label=labels[method])
            lost = [d for d, v in zip(delays, values, strict=True) if v is None]
            ax.plot(lost, [1.0] * len(lost), "x", ms=8, color=color)
        ax.axhline(1.0, color="k", lw=0.5)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("delay L (s)")
        ax.set_title(f"{name.upper()}: true delay / DFR (x: unstable)")
    axes[0].legend(fontsize=6)
    save(fig, "true_delay_indices.png")

    if reoptimised is not None:
        rows = reoptimised["rows"]
        fig, axes = plt.subplots(1, 3, figsize=(15, 4))
        for ax, gain in zip(axes, ("kp", "ki", "kd"), strict=True):
            for k, name in enumerate(INDEX_NAMES):
                mine = [r for r in rows if r["index"] == name.upper()]
                color = colors[k % len(colors)]
                ax.plot(delays, [r[f"{gain}_dfr"] for r in mine], "--", color=color, label=f"{name.upper()}, DFR")
                true_values = [np.nan if r[f"{gain}_true"] is None else r[f"{gain}_true"] for r in mine]
                ax.plot(delays, true_values, "-o", ms=3, color=color, label=f"{name.upper()}, true delay")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("delay L (s)")
            ax.set_title(f"GA-optimal {gain.capitalize()}")
        axes[0].legend(fontsize=6)
        save(fig, "true_delay_gains.png")
    return written


def bounds_figure(out, study) -> str:
    """``bounds_study.png``: every run's value over the best any run found, per cell and arm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    delays = np.asarray(paper.DELAYS)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, axes = plt.subplots(1, 5, figsize=(18, 3.8), sharey=True)
    offsets = dict(zip((a for a, _ in ARMS), (0.93, 1.0, 1.07), strict=True))
    for ax, name in zip(axes, INDEX_NAMES, strict=True):
        for k, (arm, _) in enumerate(ARMS):
            xs, ys = [], []
            for delay in delays:
                cell = (float(delay), name.upper())
                xs += [delay * offsets[arm]] * len(study["runs"][arm][cell])
                ys += [r.ga_value / study["best"][cell] for r in study["runs"][arm][cell]]
            ax.plot(xs, ys, "o", ms=3, alpha=0.5, color=colors[k], label=arm)
        ax.axhline(REACHED, color="k", lw=0.5)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("delay L (s)")
        ax.set_title(f"GA {name.upper()}: run / best found")
    axes[0].legend(fontsize=7)
    path = "bounds_study.png"
    fig.savefig(os.path.join(out, path), dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
