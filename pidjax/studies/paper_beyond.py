"""What the paper could not see: its controllers on a true dead time, its GA
re-run there, and its Conclusion 3 (convergence) with paper-style boxes."""

from __future__ import annotations

import dataclasses

import numpy as np

from pidjax import paper
from pidjax.analysis.evaluation import margins, simulate
from pidjax.analysis.measures import INDEX_NAMES, UNSTABLE_PENALTY, Indices, step_metrics_from_response
from pidjax.analysis.settings import Loop
from pidjax.models.delay import DFR2, Exact
from pidjax.models.plants import FOPDT
from pidjax.scale.sweep import sweep
from pidjax.studies import plots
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
# The step measures that are times of an event (the 5 % settling, the 95 %
# rise, the peak). One that did not happen within the horizon reports the
# horizon itself (a peak at the last sample: the response still rises),
# which is no time: the tables leave it blank (None) and means leave it out.
EVENT_TIMES = ("settling_time", "rise_time", "peak_time")
_TOLERANCE = f"at most {100 * (REACHED - 1):g} % above it"
_BLANK = (
    f"Blank: an unstable loop, or a time whose event did not happen within the {paper.HORIZON:g} s horizon "
    "(the response never settles, reaches 95 % or peaks in it)."
)
CAPTIONS = {
    "true_delay_measures": (
        "**True dead time: measures.** The seven controllers, tuned in the paper's DFR model, in that model "
        "(`_dfr`) and on the true dead time (`_true`), per delay: the gains, the DFR's jump y(0+) at t = 0+ "
        "(Kd / (1 + Kd); a true dead time has none), stability, the step measures (overshoot in %; 5 % settling, "
        "0-95 % rise and peak times in s), the maximum sensitivity Ms and the critical Kp (the paper's SM). "
        f"Unit setpoint step, sampled every {paper.DT:g} s up to {paper.HORIZON:g} s. {_BLANK}"
    ),
    "true_delay_indices": (
        "**True dead time: indices.** Every index of every controller at every delay as the integral of the "
        "continuous error (ISE = integral of e^2 dt and so on, MSE = ISE / 15 s), in the DFR model and on the true "
        "dead time, and their ratio; not Table 2's plain sums of the samples, which are about 100 times larger. "
        "Blank: an unstable loop."
    ),
    "true_delay_ranking": (
        "**True dead time: ranking.** Per delay and index, the seven controllers from best to worst (`<`) in the "
        "DFR model and on the true dead time, by the integrals of true_delay_indices (unstable ones last), whether "
        "the best is the same, and Kendall's tau between the two orders (1: the same order)."
    ),
    "true_delay_ga": (
        "**The GA on the true dead time.** Per delay and index, the GA-optimal gains in the DFR model (`_dfr`) and "
        "on the true dead time (`_true`, integral indices, population 100, no refinement); the DFR optimum's index on "
        "the true dead time, the true optimum's, and how much worse the first is (%); the true optimum's step "
        f"measures (overshoot in %, times in s) and Ms. {_BLANK}"
    ),
    "bounds_study": (
        "**Conclusion 3, measured.** Per delay, index and arm (how the GA's box and start are chosen, see "
        "bounds_study_totals), over {seeds} runs: how many reach the paper's value and the best value any run "
        f"found in the cell (reaching: {_TOLERANCE}), the best, median and worst run over that best, the runs "
        "without a stable candidate, the best over the paper's value, and whether the best lies in the paper-style "
        "box."
    ),
    "bounds_study_totals": (
        "**Conclusion 3, per arm.** Over all cells and {seeds} runs each: the share of runs reaching the best value "
        f"found in their cell and the paper's value (reaching: {_TOLERANCE}), the cells where no run or every run "
        "reaches the best, and the largest worst run over the best."
    ),
}


def within_horizon(times):
    """Where event times (see :data:`EVENT_TIMES`) are before the horizon's
    last sample, that is where the event happened within it."""
    return np.asarray(times, float) < paper.HORIZON - paper.DT / 2


def _value(value, stable):
    return float(value) if stable else None


def _step_value(name, value, stable):
    """A step measure for the tables: None when unstable or, for an event
    time, when the event did not happen within the horizon."""
    value = _value(value, stable)
    if value is None or (name in EVENT_TIMES and not within_horizon(value)):
        return None
    return value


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
                    row[f"{name}_{model}"] = _step_value(name, reports[model][1][name][k, j], stable[model][k, j])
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
                row[f"{step_name}_true"] = (
                    None if found is None else _step_value(step_name, found.step_metrics[step_name], True)
                )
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
            inside = best.gains is not None and bool(np.all((box[j, 0] <= best.gains) & (best.gains <= box[j, 1])))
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


def true_delay_figures(check, labels, reoptimised=None) -> dict:
    """``true_delay_steps.png``, ``true_delay_indices.png`` and, with the
    re-optimised study, ``true_delay_gains.png``: ``{file name: Figure}``,
    unsaved (see :func:`~pidjax.studies.plots.save_figures`)."""
    figures = {
        "true_delay_steps.png": _steps_figure(check, labels),
        "true_delay_indices.png": _indices_figure(check, labels),
    }
    if reoptimised is not None:
        figures["true_delay_gains.png"] = _gains_figure(reoptimised["rows"])
    return figures


def _model_handles():
    from matplotlib.lines import Line2D

    return [
        Line2D([], [], color="0.3", ls="--", label="DFR model (the paper's)"),
        Line2D([], [], color="0.3", ls="-", label="true dead time"),
    ]


def _steps_figure(check, labels):
    from matplotlib.lines import Line2D

    delays = np.asarray(paper.DELAYS)
    methods = list(labels)
    shown = [m for m in ("ziegler_nichols", "ga_ISE", "ga_ITAE") if m in methods]
    time_axis = np.asarray(check["trajectories"]["dfr"].time)
    dfr = np.asarray(check["trajectories"]["dfr"].output)
    true = np.asarray(check["trajectories"]["true"].output)
    fig = plots.new_figure(figsize=(13, 10.5))
    for j, ax in enumerate(fig.subplots(3, 3).ravel()):
        for method in shown:
            k = methods.index(method)
            color = plots.method_style(method, k)["color"]
            ax.plot(time_axis, dfr[k, j], "--", lw=1.2, color=color)
            # An unstable true-delay response would take the axis away.
            ax.plot(time_axis, np.clip(true[k, j], -1, 3), "-", lw=1.2, color=color)
        ax.set_xlim(0, min(3.0, 0.3 + 10 * delays[j]))
        ax.set_ylim(-0.2, 2.2)
        ax.axhline(1.0, color="k", lw=0.6)
        ax.set_title(f"L = {delays[j]:g} s")
        ax.set_xlabel("time t (s)")
        ax.set_ylabel("output y")
    handles = [Line2D([], [], color=plots.method_style(m, methods.index(m))["color"], label=labels[m]) for m in shown]
    handles += _model_handles() + [Line2D([], [], color="k", lw=0.6, label="setpoint")]
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=plots.LEGEND_SIZE)
    fig.suptitle(
        "The paper's controllers in its DFR model (dashed) and on the true dead time (solid):\n"
        "the DFR jumps at t = 0+ and undershoots, a dead time holds y at 0 for L seconds"
    )
    return fig


def _indices_figure(check, labels):
    delays = np.asarray(paper.DELAYS)
    methods = list(labels)
    ratio = {(r["method"], r["delay"], r["index"]): r["ratio_true_to_dfr"] for r in check["indices"]}
    fig = plots.new_figure(figsize=(13, 7.5))
    axes = fig.subplots(2, 3, sharex=True, sharey=True).ravel()
    handles = []
    unstable = False
    for ax, name in zip(axes[:-1], INDEX_NAMES, strict=True):
        values = {m: [ratio[(labels[m], float(d), name.upper())] for d in delays] for m in methods}
        change = {m: np.array([np.nan if v is None else 100 * (v - 1) for v in values[m]]) for m in methods}
        for k, method in enumerate(methods):
            style = plots.method_style(method, k)
            label = plots.method_label(method, labels[method], change)
            (line,) = ax.plot(delays, change[method], ms=5, label=label, **style)
            if name == INDEX_NAMES[0]:
                handles.append(line)
            lost = [d for d, v in zip(delays, values[method], strict=True) if v is None]
            plots.mark_missing(ax, lost, style["color"])
            unstable |= bool(lost)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xscale("log")
        ax.set_title(name.upper() + (" (= ISE / 15 s: the same change)" if name == "mse" else ""))
        ax.set_xlabel("delay L (s)")
        ax.set_ylabel("true delay against DFR (%)")
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.yaxis.set_tick_params(labelleft=True)
    plots.plain_log(axes[0], "x")
    if unstable:
        handles.append(plots.missing_handle("unstable on the true delay (drawn at the top)"))
    plots.legend_axes(axes[-1], handles, title="controller (tuned in the DFR model)")
    fig.suptitle("Each index on the true dead time against the DFR model, 100 (true / DFR - 1) %, both as integrals")
    return fig


def _gains_figure(rows):
    from matplotlib.lines import Line2D

    delays = np.asarray(paper.DELAYS)
    units = {"kp": "Kp", "ki": "Ki (1/s)", "kd": "Kd (s)"}
    fig = plots.new_figure(figsize=(15, 4.8))
    axes = fig.subplots(1, 3, sharex=True)
    for ax, gain in zip(axes, ("kp", "ki", "kd"), strict=True):
        for k, name in enumerate(INDEX_NAMES):
            mine = [r for r in rows if r["index"] == name.upper()]
            color = f"C{k + 2}"  # each GA's colour in the study's order
            ax.plot(delays, [r[f"{gain}_dfr"] for r in mine], "--", color=color)
            true_values = [np.nan if r[f"{gain}_true"] is None else r[f"{gain}_true"] for r in mine]
            ax.plot(delays, true_values, "-o", ms=4, color=color)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("delay L (s)")
        ax.set_ylabel(units[gain])
        ax.set_title(f"GA-optimal {units[gain].split()[0]}")
        plots.plain_log(ax)
    handles = [Line2D([], [], color=f"C{k + 2}", label=f"GA {n.upper()}") for k, n in enumerate(INDEX_NAMES)]
    handles += _model_handles()
    fig.legend(handles=handles, loc="outside right upper", fontsize=plots.LEGEND_SIZE)
    fig.suptitle("The GA's optimal gains in the DFR model (dashed) and on the true dead time (solid)")
    return fig


def bounds_figures(study) -> dict:
    """``{"bounds_study.png": Figure}``, unsaved: every run's value above the
    best any run found, per cell and arm."""
    from matplotlib.lines import Line2D

    delays = np.asarray(paper.DELAYS)
    fig = plots.new_figure(figsize=(13, 7.5))
    axes = fig.subplots(2, 3, sharex=True, sharey=True).ravel()
    # The arms side by side at each delay, so that their runs do not hide each other.
    offsets = dict(zip((a for a, _ in ARMS), (0.93, 1.0, 1.07), strict=True))
    for ax, name in zip(axes[:-1], INDEX_NAMES, strict=True):
        for k, (arm, _) in enumerate(ARMS):
            xs, ys = [], []
            for delay in delays:
                cell = (float(delay), name.upper())
                xs += [delay * offsets[arm]] * len(study["runs"][arm][cell])
                ys += [100 * (r.ga_value / study["best"][cell] - 1) for r in study["runs"][arm][cell]]
            ax.plot(xs, ys, "o", ms=4, alpha=0.5, color=f"C{k}")
        ax.axhline(100 * (REACHED - 1), color="k", lw=0.6)
        ax.set_xscale("log")
        ax.set_title(f"GA {name.upper()}")
        ax.set_xlabel("delay L (s)")
        ax.set_ylabel("run above the best found (%)")
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.yaxis.set_tick_params(labelleft=True)
    plots.percent_above(axes[0], linear_below=0.01)
    plots.plain_log(axes[0], "x")
    handles = [Line2D([], [], marker="o", ls="none", color=f"C{k}", label=arm) for k, (arm, _) in enumerate(ARMS)]
    tolerance = 100 * (REACHED - 1)
    handles.append(Line2D([], [], color="k", lw=0.6, label=f"{tolerance:g} %: at or below counts as reaching it"))
    plots.legend_axes(axes[-1], handles, title="arm (how the GA's box and start are chosen)")
    fig.suptitle("Conclusion 3: every GA run's value above the best any run found in its cell")
    return {"bounds_study.png": fig}
