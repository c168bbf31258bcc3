"""The paper's study end to end: its seven controllers at its nine delays,
Tables 1 and 2 beside the published numbers, and Figures 3 and 4."""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np
import optax

from pidjax import paper, rules
from pidjax._checks import check_integer
from pidjax.analysis.evaluation import evaluate
from pidjax.analysis.measures import INDEX_NAMES
from pidjax.models.delay import DFR2
from pidjax.models.plants import FOPDT
from pidjax.optim.refine import refine
from pidjax.scale.sweep import sweep
from pidjax.studies import paper_beyond as beyond
from pidjax.studies import plots
from pidjax.tuning.results import csv_text, markdown_text, plain
from pidjax.tuning.tune import measure

METHODS = ("ziegler_nichols", "iterative_method") + tuple(f"ga_{n.upper()}" for n in INDEX_NAMES)
LABELS = {"ziegler_nichols": "ZN", "iterative_method": "IM (reconstructed)"}
LABELS.update({f"ga_{n.upper()}": f"GA {n.upper()}" for n in INDEX_NAMES})
MEASURES = (
    ("overshoot_percent", "overshoot_percent", "overshoot (%)"),
    ("settling_time_5pct_s", "settling_time", "settling time, 5 % (s)"),
    ("rise_time_0_95_s", "rise_time", "rise time, 0-95 % (s)"),
    ("peak_time_s", "peak_time", "peak time (s)"),
    ("stability_margin", "critical_kp", "stability margin SM = Kp x GM"),
)
# The Iterative Method's reconstruction: multiples of the Ziegler-Nichols
# gains as starting points, then Adam in log-gain coordinates.
IM_STARTS = (
    (0.25, 0.05, 0.25),
    (0.5, 0.05, 1.0),
    (0.5, 0.2, 0.25),
    (1.0, 0.2, 0.25),
    (0.25, 0.2, 1.0),
    (1.0, 0.05, 1.0),
)
IM_SPAN = 1e3  # the fit's box: ZN gains / IM_SPAN to ZN gains * IM_SPAN
IM_STEPS = 200
IM_RATE = 0.02

_SETTING = (
    f"Paper mode: the DFR delay approximant, a unit setpoint step, the response sampled every {paper.DT:g} s "
    f"up to {paper.HORIZON:g} s."
)
_HORIZON_RULE = (
    f"A time whose event did not happen within the {paper.HORIZON:g} s horizon (the response never settles, "
    "reaches 95 % or peaks in it) is no time: its cell is blank"
)
TABLE1_CAPTION = (
    "**Table 1.** The paper's standard performance measures of the seven controllers, each the mean over the "
    "nine delays (L = 0.01 to 1 s) of the per-delay values in gains.md: pidjax's value (`pidjax`) beside the "
    "paper's Table 1 (`paper`) and `difference_percent` = 100 (pidjax / paper - 1). "
    f"{_SETTING} Units: overshoot in %; settling time (5 % band), rise time (0 to 95 %) and peak time in s; the "
    "stability margin SM = Kp x GM (GM the gain margin) has none. "
    f"{_HORIZON_RULE} in gains.md and is left out of the mean, and the cell then says over how many delays the "
    "mean is, e.g. `0.83 (8 of 9)` (column `delays_averaged` of table1.csv)."
)
TABLE2_CAPTION = (
    "**Table 2.** The five error indices of every controller at every delay, pidjax's value beside the paper's "
    "Table 2 where it gives one (every index of ZN and IM; of a GA controller only the index it minimised; blank "
    f"elsewhere). {_SETTING} The indices are plain sums over the 1501 samples of the error e_k = 1 - y(t_k), "
    "t_k = 0, 0.01, ..., 15 s, with no dt factor, the convention that reproduces the paper's numbers: "
    "ISE = sum e_k^2, IAE = sum |e_k|, ITAE = sum t_k |e_k|, ITSE = sum t_k e_k^2, MSE = ISE / 1501; the textbook "
    "integrals are about these sums times dt = 0.01. The controllers' gains are in gains.md."
)
GAINS_CAPTION = (
    "**Controllers.** The gains of the seven controllers at each delay, for the ideal parallel PID "
    "C(s) = Kp + Ki / s + Kd s (Ki in 1/s, Kd in s). ZN: the closed-loop Ziegler-Nichols rule at the DFR model's "
    "ultimate point; IM (reconstructed): the Iterative Method, fitted to its Table 2 indices (the paper gives only "
    "its outputs); GA X: the best GA run minimising index X. Beside them the Table 1 measures at that delay (the "
    f"values Table 1 averages, units as there). {_SETTING} {_HORIZON_RULE}."
)
# Two controllers whose values are this close (relative) are a tie: GA MSE
# and GA ISE reach the same optimum (MSE = ISE / 1501) up to rounding.
NEAR_TIE = 1e-6


def _log_indices(gains, plant):
    values = evaluate(gains, plant, loop=paper.LOOP)
    return jnp.log(jnp.stack([getattr(values, n) for n in INDEX_NAMES], axis=-1))


def reconstruct_iterative_method(steps: int = IM_STEPS):
    """(Kp, Ki, Kd) per paper delay whose five paper-mode indices best match
    the Iterative Method's row of Table 2, by least squares on their logs.

    The seed paper gives only the method's outputs, so this controller is a
    reconstruction: from each of :data:`IM_STARTS` (multiples of the
    Ziegler-Nichols gains), Adam (rate :data:`IM_RATE` in log gains, ``steps``
    steps) descends the mean
    squared log ratio through the differentiable simulator; the best fit per
    delay is kept.

    Returns:
        ``(gains (9, 3), residual (9,))``, the residual the root mean square
        of the five log ratios (0.01 is about 1 % per index).
    """
    delays = np.asarray(paper.DELAYS)
    published = paper.table2("iterative_method")
    target = np.log([[published[d][n.upper()] for n in INDEX_NAMES] for d in delays])
    zn = np.asarray(rules.ziegler_nichols_closed_loop(FOPDT(1.0, 1.0, delays), delay_model=DFR2()))
    starts = np.log(zn[:, None, :] * np.asarray(IM_STARTS)[None]).reshape(-1, 3)
    runs = np.repeat(np.arange(delays.size), len(IM_STARTS))
    lower, upper = np.log(zn[runs] / IM_SPAN), np.log(zn[runs] * IM_SPAN)
    fitted = _fit(starts, target[runs], delays[runs], lower, upper, steps)
    value = np.asarray(fitted.value).reshape(delays.size, len(IM_STARTS))
    best = np.argmin(value, axis=1)
    gains = np.exp(np.asarray(fitted.gains).reshape(delays.size, len(IM_STARTS), 3)[np.arange(delays.size), best])
    return gains, np.sqrt(value[np.arange(delays.size), best])


@functools.partial(jax.jit, static_argnames="steps")
def _fit(starts, goal, delays, lower, upper, steps):
    plant = FOPDT(1.0, 1.0, delays)

    def loss(log_gains):
        return jnp.mean((_log_indices(jnp.exp(log_gains), plant) - goal) ** 2, axis=-1)

    return refine(loss, starts, lower, upper, optimizer=optax.adam(IM_RATE), steps=steps)


def _ga_controllers(seeds, generations, progress):
    table = sweep(
        paper.DELAYS,
        INDEX_NAMES,
        seeds,
        loop=paper.LOOP,
        search=dataclasses.replace(paper.SEARCH, generations=generations),
        progress=progress,
    )
    per_cell = table.by_cell()
    best = {cell: min(runs, key=lambda r: r.ga_value) for cell, runs in per_cell.items()}
    return best, per_cell


def run_paper_study(
    out: str = "paper-results",
    *,
    seeds: int = 1,
    generations: int = 300,
    im_steps: int = IM_STEPS,
    figures: bool = True,
    true_delay: bool = False,
    bounds_study: bool = False,
    progress: Callable | None = None,
) -> dict:
    """Run the paper's study and write its tables, figures and summary to ``out``.

    The seven controllers at the nine delays in paper mode: Ziegler-Nichols
    (closed loop, DFR ultimate point), the Iterative Method (reconstructed, see
    :func:`reconstruct_iterative_method`) and the GA for each index
    (population 100, ``generations``, the best of ``seeds`` runs per cell,
    no refinement, as the paper's GA). Writes ``table1.md/.csv``,
    ``table2.md/.csv``, ``gains.md/.csv`` (every controller's gains and
    Table 1 measures per delay), ``convergence.md/.csv`` (each cell's best
    and worst run against the paper's GA value, and how many runs reach it),
    ``summary.json``, with ``figures`` PNGs (:func:`paper_figures`), and
    ``README.md``, an index with a line per file. Each table's Markdown opens
    with a caption; a time whose event did not happen within the horizon is
    blank (None in the summary) and left out of Table 1's means, which say
    over how many delays they are.

    What the paper could not see: ``true_delay_measures``,
    ``true_delay_indices`` and ``true_delay_ranking`` (.md/.csv) put the
    seven controllers on the true dead time (see
    :func:`~pidjax.studies.paper_beyond.true_delay_check`); with ``true_delay`` the
    GA study is re-run there (``true_delay_ga``); with ``bounds_study`` the
    GA runs ``seeds`` times per cell in paper-style boxes and in automatic
    ones (``bounds_study``, ``bounds_study_totals``; 20 seeds is the
    study's intended size).

    Returns:
        the summary (also in ``summary.json``).
    """
    check_integer("seeds", seeds, 1)
    os.makedirs(out, exist_ok=True)
    report = progress or (lambda stage, done, total: None)
    clock = time.perf_counter()
    gains, per_cell, residual = _controllers(seeds, generations, im_steps, progress, report)
    ours, margin = _measured(gains, report)
    summary, files = _paper_tables(out, ours, gains, per_cell, residual, seeds, generations)
    report("true dead time", 0, 1)
    check = beyond.true_delay_check(gains, LABELS, dfr_margins=margin)
    differing = _orders_differing(ours, check["indices"])
    check["findings"]["dfr_order_differs_from_table2_sums"] = differing
    for name in ("measures", "indices", "ranking"):
        caption = beyond.CAPTIONS[f"true_delay_{name}"]
        if name == "ranking":
            caption += _ranking_note(differing)
        files += _write_table(out, f"true_delay_{name}", check[name], caption)
    summary["true_delay"] = {k: check[k] for k in ("findings", "measures", "indices", "ranking")}
    report("true dead time", 1, 1)
    reoptimised = None
    if true_delay:
        reoptimised = beyond.true_delay_reoptimised(check, seeds, generations, progress)
        files += _write_table(out, "true_delay_ga", reoptimised["rows"], beyond.CAPTIONS["true_delay_ga"])
        summary["true_delay"]["reoptimised"] = reoptimised["rows"]
    study = None
    if bounds_study:
        box = beyond.paper_style_bounds(gains["ziegler_nichols"], gains["iterative_method"])
        study = beyond.bounds_study(per_cell, box, seeds, generations, progress)
        for name in ("bounds_study", "bounds_study_totals"):
            rows = study["rows" if name == "bounds_study" else "totals"]
            files += _write_table(out, name, rows, beyond.CAPTIONS[name].format(seeds=seeds))
        summary["bounds_study"] = {"paper_box": box.tolist(), "rows": study["rows"], "totals": study["totals"]}
    if figures:
        report("figures", 0, 1)
        # The check simulated the same DFR responses.
        drawn = paper_figures(ours, check["trajectories"]["dfr"], per_cell)
        drawn.update(beyond.true_delay_figures(check, LABELS, reoptimised))
        if study is not None:
            drawn.update(beyond.bounds_figures(study))
        summary["figures"] = plots.save_figures(out, drawn)
        files += summary["figures"]
        report("figures", 1, 1)
    summary["seconds"] = time.perf_counter() - clock
    with open(os.path.join(out, "summary.json"), "w", encoding="utf-8") as handle:
        json.dump(_plain(summary), handle, indent=2)
    _write_index(out, files + ["summary.json"], seeds, generations)
    return summary


def _controllers(seeds, generations, im_steps, progress, report):
    """The seven methods' gains at the nine delays ``{method: (9, 3)}``, the
    GA's runs per cell and the Iterative Method's fit residual."""
    delays = np.asarray(paper.DELAYS)
    plant = FOPDT(1.0, 1.0, delays)
    gains = {"ziegler_nichols": np.asarray(rules.ziegler_nichols_closed_loop(plant, delay_model=DFR2()))}
    # JAX keeps a float64 setting per thread: the fit's thread takes the caller's.
    x64 = bool(jax.config.jax_enable_x64)

    def fit():
        with jax.enable_x64(x64):
            return reconstruct_iterative_method(im_steps)

    def compile_later_stages():
        # The measures' and the true-delay check's programs depend on the
        # shapes of the gains, not their values: run once on stand-ins while
        # the GA still runs, which compiles them (or loads them from the
        # on-disk cache) for the real gains.
        with jax.enable_x64(x64):
            stand_in = {method: gains["ziegler_nichols"] for method in METHODS}
            _, margin = _measured(stand_in, lambda *_: None)
            beyond.true_delay_check(stand_in, LABELS, dfr_margins=margin)

    # The fit and the GA are independent and each compiled loop runs on one
    # core: the fit runs beside the GA, and then the later stages compile.
    report("Iterative Method fit", 0, 1)
    pool = ThreadPoolExecutor(max_workers=1)
    try:
        fitting = pool.submit(fit)
        compiling = pool.submit(compile_later_stages)
        best, per_cell = _ga_controllers(seeds, generations, progress)
        gains["iterative_method"], residual = fitting.result()
        report("Iterative Method fit", 1, 1)
        compiling.result()
    finally:
        # An error in the GA is raised at once, not after the fit.
        pool.shutdown(wait=False, cancel_futures=True)
    for name in INDEX_NAMES:
        gains[f"ga_{name.upper()}"] = np.array([best[(d, name.upper())].gains for d in delays])
    return gains, per_cell, residual


def _measured(gains, report):
    """Every method's indices and Table 1's measures in the paper's loop,
    ``{"indices", "measures"}`` of ``(7, 9)`` arrays, and the margins."""
    delays = np.asarray(paper.DELAYS)
    report("measures", 0, 1)
    stacked = np.stack([gains[m] for m in METHODS])  # (7, 9, 3)
    flat = FOPDT(1.0, 1.0, np.tile(delays, len(METHODS)))
    groups = measure(stacked.reshape(-1, 3), flat, paper.LOOP)
    indices, steps, margin = (type(g)(*(v.reshape(len(METHODS), delays.size) for v in g)) for g in groups)
    report("measures", 1, 1)
    sources = {key: (margin if key == "stability_margin" else steps, field) for key, field, _ in MEASURES}
    measures = {}
    for key, (group, field) in sources.items():
        values = np.asarray(getattr(group, field), float)
        if field in beyond.EVENT_TIMES:
            values = np.where(beyond.within_horizon(values), values, np.nan)
        measures[key] = values
    ours = {"indices": {n: np.asarray(getattr(indices, n)) for n in INDEX_NAMES}, "measures": measures}
    return ours, margin


def _paper_tables(out, ours, gains, per_cell, residual, seeds, generations):
    """Tables 1 and 2, the gains and the GA's convergence written to
    ``out``; the summary and the files written."""
    table1 = _table1(ours)
    table2 = _table2(ours)
    controllers = _gains_table(gains, ours)
    spread = _spread(per_cell)
    files = _write_table(out, "table1", table1, TABLE1_CAPTION, _table1_cells(table1))
    files += _write_table(out, "table2", table2, TABLE2_CAPTION)
    files += _write_table(out, "gains", controllers, GAINS_CAPTION)
    files += _write_table(out, "convergence", spread, _convergence_caption(seeds))
    convergence = {
        f"{d}/{n}": {
            "values": [r.ga_value for r in runs],
            "trace_best": [r.trace.best.tolist() for r in runs],
        }
        for (d, n), runs in per_cell.items()
    }
    summary = {
        "setting": {
            "delay_model": paper.LOOP.delay_model.name,
            "convention": paper.LOOP.convention,
            "dt": paper.DT,
            "horizon": paper.HORIZON,
            "seeds": seeds,
            "generations": generations,
            "population": paper.SEARCH.population,
        },
        "spread": spread,
        "gains": {m: gains[m].tolist() for m in METHODS},
        "iterative_method_fit_residual": residual.tolist(),
        "table1": table1,
        "table2": table2,
        "gains_table": controllers,
        "convergence": convergence,
    }
    return summary, files


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return plain(float(value))
    if isinstance(value, np.integer):
        return int(value)
    return value


def _spread(per_cell):
    """Per cell, over the seeds: the best and worst GA value against the
    paper's, and how many runs reach it (within :data:`~pidjax.studies.paper_beyond.REACHED`),
    as the paper's Conclusion 3 asks of its own runs."""
    published = paper.table2_ga()
    rows = []
    for (delay, name), runs in per_cell.items():
        values = np.array([r.ga_value for r in runs])
        target = published[(delay, name)]
        rows.append(
            {
                "delay": delay,
                "index": name,
                "runs": int(values.size),
                "best_ratio_to_paper": float(values.min() / target),
                "worst_ratio_to_paper": float(values.max() / target),
                "runs_at_or_below_paper": int(np.sum(values <= target * beyond.REACHED)),
            }
        )
    return rows


def _convergence_caption(seeds):
    tolerance = 100 * (beyond.REACHED - 1)
    return (
        f"**GA convergence.** Per (delay, index) cell, over its {seeds} GA run(s) (seeds): the best and the worst "
        "run's value over the paper's GA value for that cell (Table 2; below 1 is better than the paper's GA), and "
        f"how many runs are at or below the paper's value, within a tolerance: a run at most {tolerance:g} % above "
        f"it (value <= {beyond.REACHED:g} x the paper's) counts, so a ratio of 1.00002 is counted as at or below."
    )


def _table1(ours):
    """Averages over the nine delays, ours beside the paper's; a measure
    that did not happen within the horizon at a delay (NaN) is left out,
    ``delays_averaged`` counts the rest."""
    published = paper.table1()
    rows = []
    for key, _, label in MEASURES:
        for k, method in enumerate(METHODS):
            values = ours["measures"][key][k]
            counted = np.isfinite(values)
            mine = float(np.mean(values[counted])) if counted.any() else None
            theirs = published[key][method]
            rows.append(
                {
                    "measure": label,
                    "method": LABELS[method],
                    "pidjax": mine,
                    "delays_averaged": int(counted.sum()),
                    "paper": theirs,
                    "difference_percent": 100 * (mine / theirs - 1) if theirs and mine is not None else None,
                }
            )
    return rows


def table1_mean(row, digits: int = 6):
    """pidjax's mean in a Table 1 row to ``digits`` significant digits,
    saying over how many delays where some were left out, as ``0.83 (8 of
    9)``; ``-`` where none counted."""
    total = len(paper.DELAYS)
    mean = "-" if row["pidjax"] is None else f"{row['pidjax']:.{digits}g}"
    counted = row.get("delays_averaged", total)
    return mean if counted == total else f"{mean} ({counted} of {total})"


def _table1_cells(rows):
    """Table 1's Markdown rows: a mean over fewer than all the delays says
    over how many in its cell (:func:`table1_mean`)."""
    cells = []
    for row in rows:
        cell = {k: v for k, v in row.items() if k != "delays_averaged"}
        if row["delays_averaged"] < len(paper.DELAYS):
            cell["pidjax"] = table1_mean(row)
        cells.append(cell)
    return cells


def _gains_table(gains, ours):
    """Per method and delay its gains and Table 1's measures."""
    rows = []
    for k, method in enumerate(METHODS):
        for j, delay in enumerate(paper.DELAYS):
            row = {"method": LABELS[method], "delay": delay}
            row.update(dict(zip(("kp", "ki", "kd"), map(float, gains[method][j]), strict=True)))
            row.update({key: float(ours["measures"][key][k, j]) for key, _, _ in MEASURES})
            rows.append(row)
    return rows


def _orders_differing(ours, index_rows):
    """The (delay, index) cells where the DFR model's integrals (the
    ranking's, ``index_rows`` of the true-delay check) put one controller
    before another and Table 2's plain sums the other way round, near ties
    (:data:`NEAR_TIE`) aside."""

    def before(first, second):
        return first is not None and second is not None and first < second * (1 - NEAR_TIE)

    integral = {(r["method"], r["delay"], r["index"]): r["dfr"] for r in index_rows}
    cells = []
    for j, delay in enumerate(paper.DELAYS):
        for name in INDEX_NAMES:
            sums = [float(v) for v in ours["indices"][name][:, j]]
            integrals = [integral[(LABELS[m], float(delay), name.upper())] for m in METHODS]
            pairs = [(a, b) for a in range(len(METHODS)) for b in range(len(METHODS))]
            if any(before(sums[a], sums[b]) and before(integrals[b], integrals[a]) for a, b in pairs):
                cells.append(f"{name.upper()} at L = {delay:g}")
    return cells


def _ranking_note(differing):
    note = (
        " The DFR order here is by the integrals of true_delay_indices, not by Table 2's plain sums of the "
        f"{paper.DT:g} s samples, and the two can order close controllers differently"
    )
    if differing:
        note += f": they do in {', '.join(differing)}"
    return note + " (GA MSE and GA ISE, the same optimum, may swap places in either)."


def _table2(ours):
    """Every index of every method at every delay; the paper's value where it gives one."""
    zn, im, ga = paper.table2("ziegler_nichols"), paper.table2("iterative_method"), paper.table2_ga()
    rows = []
    for k, method in enumerate(METHODS):
        for j, delay in enumerate(paper.DELAYS):
            for name in INDEX_NAMES:
                mine = float(ours["indices"][name][k, j])
                if method == "ziegler_nichols":
                    theirs = zn[delay][name.upper()]
                elif method == "iterative_method":
                    theirs = im[delay][name.upper()]
                else:
                    theirs = ga[(delay, name.upper())] if method == f"ga_{name.upper()}" else None
                row = {"method": LABELS[method], "delay": delay, "index": name.upper(), "pidjax": mine, "paper": theirs}
                row["difference_percent"] = None if theirs is None else 100 * (mine / theirs - 1)
                rows.append(row)
    return rows


def _write_table(out, name, rows, caption, cells=None):
    """``rows`` as ``name.csv`` and, under ``caption``, as ``name.md`` (from
    ``cells``, the rows as Markdown shows them, where given); the two names."""
    shown = rows if cells is None else cells
    texts = {
        ".md": caption + "\n\n" + markdown_text(shown, list(shown[0])),
        ".csv": csv_text(rows, list(rows[0])),
    }
    for suffix, text in texts.items():
        with open(os.path.join(out, name + suffix), "w", encoding="utf-8") as handle:
            handle.write(text)
    return [name + suffix for suffix in texts]


# One line per file of the index; a table (its .md and .csv) by its stem.
FILES = {
    "table1": "Table 1: the step measures and SM of the seven controllers, averaged over the nine delays, beside "
    "the paper's",
    "table2": "Table 2: the five indices (plain sums) of every controller at every delay, beside the paper's",
    "gains": "the gains (Kp, Ki, Kd) of every controller at every delay, with its Table 1 measures there",
    "convergence": "per (delay, index) cell, the best and worst GA run against the paper's GA value, and how many "
    "runs reach it",
    "true_delay_measures": "the seven controllers on the DFR model and on the true dead time: stability, the "
    "DFR's jump y(0+), step measures, Ms and SM",
    "true_delay_indices": "every index as an integral, in the DFR model and on the true dead time, and their ratio",
    "true_delay_ranking": "per delay and index, the controllers from best to worst in each model, and Kendall's tau",
    "true_delay_ga": "the GA study re-run on the true dead time (--true-delay): its optima beside the DFR ones",
    "bounds_study": "per cell and arm, how many GA runs reach the best found and the paper's value (--bounds-study)",
    "bounds_study_totals": "the bounds study per arm, over all cells (--bounds-study)",
    "summary.json": "everything above as JSON (blank cells as null), the settings, every GA run's trace and the "
    "Iterative Method's fit residual",
    **{
        f"figure3{panel}.png": f"Figure 3{panel}: {label} per delay, and its average beside the paper's Table 1"
        for panel, (_, _, label) in zip("abcde", MEASURES, strict=True)
    },
    **{
        f"figure4{panel}.png": f"Figure 4{panel}: {name.upper()} per delay (log axes), beside the paper's Table 2"
        for panel, name in zip("abcde", INDEX_NAMES, strict=True)
    },
    "step_responses.png": "every controller's step response at every delay, paper mode",
    "ga_convergence.png": "every GA run's best value per generation, above where the run ends",
    "true_delay_steps.png": "ZN, GA ISE and GA ITAE on the DFR model (dashed) and on the true dead time (solid)",
    "true_delay_indices.png": "how much each index changes on the true dead time against the DFR model",
    "true_delay_gains.png": "the GA-optimal gains in the DFR model and on the true dead time (--true-delay)",
    "bounds_study.png": "every GA run's value above the best found in its cell, per arm (--bounds-study)",
}


def _write_index(out, files, seeds, generations):
    """``README.md`` in ``out``: every file the study wrote, a line each (a
    table's .md and .csv on one)."""
    lines = [
        "# pidjax paper: what this folder holds",
        "",
        f"Written by `pidjax paper` ({seeds} seed(s) per cell, {generations} GA generations): Mirzal, Yoshii and "
        f"Furukawa's study of PID tuning for 1 / (s + 1) with dead time, reproduced. {_SETTING} Each table's `.md` "
        "opens with a caption (what it is, its units and conventions); its `.csv` holds the same rows for machines. "
        "A blank cell (`-` in Markdown, empty in CSV, null in summary.json) is a value that does not exist: an "
        f"unstable loop, or a time whose event did not happen within the {paper.HORIZON:g} s horizon; means leave "
        "such values out and say over how many delays they are.",
        "",
        "- `README.md`: this index, every file of the folder with a line saying what it is",
    ]
    for name in dict.fromkeys(os.path.splitext(f)[0] if f.endswith((".md", ".csv")) else f for f in files):
        shown = f"`{name}`" if "." in name else f"`{name}.md`, `{name}.csv`"
        lines.append(f"- {shown}: {FILES[name]}")
    with open(os.path.join(out, "README.md"), "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines) + "\n")


def paper_figures(ours, trajectory, per_cell) -> dict:
    """Figures 3a-e and 4a-e, the step responses and the GA's convergence,
    ``{file name: Figure}``, unsaved (see :func:`~pidjax.studies.plots.save_figures`).

    ``ours``: :func:`_measured`'s ``{"indices", "measures"}`` of ``(7, 9)``
    arrays (NaN where a time did not happen within the horizon);
    ``trajectory``: the paper-mode step responses, ``time`` and ``output
    (7, 9, samples)``; ``per_cell``: the GA's runs by ``(delay, index)``,
    each with ``trace.best``.
    """
    figures = {}
    for panel, (key, _, label) in zip("abcde", MEASURES, strict=True):
        figures[f"figure3{panel}.png"] = _figure3(panel, label, ours["measures"][key], paper.table1()[key])
    for panel, name in zip("abcde", INDEX_NAMES, strict=True):
        figures[f"figure4{panel}.png"] = _figure4(panel, name.upper(), ours["indices"][name])
    figures["step_responses.png"] = _step_figure(np.asarray(trajectory.time), np.asarray(trajectory.output))
    figures["ga_convergence.png"] = _convergence_figure(per_cell)
    return figures


def _figure3(panel, label, values, published):
    """One measure per delay (left) and its average over the delays beside
    the paper's Table 1 (right); NaN values (no event within the horizon)
    are left out of the average and marked at the top of the left panel."""
    from matplotlib.lines import Line2D

    delays = np.asarray(paper.DELAYS)
    fig = plots.new_figure(figsize=(11, 4.8))
    per_delay, average = fig.subplots(1, 2, sharey=True, width_ratios=(2, 1))
    shown = dict(zip(METHODS, values, strict=True))
    handles = []
    missed = False
    for k, method in enumerate(METHODS):
        style = plots.method_style(method, k)
        (line,) = per_delay.plot(
            delays, values[k], ms=5, label=plots.method_label(method, LABELS[method], shown), **style
        )
        handles.append(line)
        counted = np.isfinite(values[k])
        plots.mark_missing(per_delay, delays[~counted], style["color"])
        missed |= not counted.all()
        mean = np.mean(values[k][counted]) if counted.any() else np.nan
        average.plot(k, mean, style["marker"], ms=8, color=style["color"])
        average.plot(k, published[METHODS[k]], "_", ms=22, mew=2.5, color=style["color"])
        if not counted.all():
            average.annotate(
                f"{counted.sum()} of {delays.size}\ndelays",
                (k, mean),
                xytext=(0, -9),
                textcoords="offset points",
                ha="center",
                va="top",
                fontsize=8,
            )
    per_delay.set_xscale("log")
    # The times and SM grow with the delay by decades: a log axis shows the
    # small delays too; overshoot can be 0.
    if np.all(values[np.isfinite(values)] > 0):
        per_delay.set_yscale("log")
    per_delay.set_xlabel("delay L (s)")
    per_delay.set_ylabel(label)
    per_delay.set_title("per delay")
    average.set_xticks(range(len(METHODS)), [LABELS[m] for m in METHODS], rotation=40, ha="right")
    average.set_xlim(-0.6, len(METHODS) - 0.4)
    average.set_xlabel("method")
    average.set_title(f"average over the {delays.size} delays")
    handles += [
        Line2D([], [], marker="o", ms=8, color="0.3", ls="none", label="pidjax's average (right)"),
        Line2D([], [], marker="_", ms=22, mew=2.5, color="0.3", ls="none", label="the paper's Table 1 average (right)"),
    ]
    if missed:
        handles.append(plots.missing_handle())
    plots.plain_log(per_delay)
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=plots.LEGEND_SIZE)
    fig.suptitle(f"Figure 3{panel}: {label}, paper mode (DFR delay)")
    return fig


def _figure4(panel, name, values):
    """One index of the seven controllers per delay (lines), the paper's
    Table 2 as hollow markers in each method's colour and shape."""
    delays = np.asarray(paper.DELAYS)
    published = {
        "ziegler_nichols": [paper.table2("ziegler_nichols")[d][name] for d in delays],
        "iterative_method": [paper.table2("iterative_method")[d][name] for d in delays],
        f"ga_{name}": [paper.table2_ga()[(d, name)] for d in delays],
    }
    fig = plots.new_figure(figsize=(9, 5))
    ax = fig.subplots()
    shown = dict(zip(METHODS, values, strict=True))
    handles = []
    for k, method in enumerate(METHODS):
        style = plots.method_style(method, k)
        marker = style.pop("marker")
        style.pop("mfc", None)
        (line,) = ax.plot(delays, values[k], lw=1.6, label=plots.method_label(method, LABELS[method], shown), **style)
        handles.append(line)
        if method in published:
            (dots,) = ax.plot(
                delays, published[method], marker, ms=8, mfc="none", mew=1.4, ls="none", color=style["color"]
            )
            dots.set_label(f"the paper's {LABELS[method].split(' (')[0]}")
            handles.append(dots)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("delay L (s)")
    ax.set_ylabel(f"{name}, plain sum over the 1501 samples")
    plots.plain_log(ax)
    fig.legend(
        handles=handles,
        loc="outside right upper",
        fontsize=plots.LEGEND_SIZE,
        title="lines: pidjax\nhollow markers: the paper's Table 2",
    )
    ax.set_title(f"Figure 4{panel}: {name} per delay, paper mode (DFR delay)")
    return fig


def _step_figure(time_axis, output):
    """Every method's step response at every delay; each panel's time range
    fits its delay's responses (half again the latest 5 % settling)."""
    from matplotlib.lines import Line2D

    delays = np.asarray(paper.DELAYS)
    fig = plots.new_figure(figsize=(13, 10.5))
    handles = []
    shown = dict(zip(METHODS, output, strict=True))
    for j, ax in enumerate(fig.subplots(3, 3).ravel()):
        for k, method in enumerate(METHODS):
            style = plots.method_style(method, k)
            style.pop("marker")
            style.pop("mfc", None)
            label = plots.method_label(method, LABELS[method], shown)
            (line,) = ax.plot(time_axis, output[k, j], lw=1.2, label=label, **style)
            if j == 0:
                handles.append(line)
        ax.axhline(1.0, color="k", lw=0.6)
        outside = np.abs(output[:, j] - 1.0) >= 0.05
        last = np.max(np.where(outside.any(axis=0))[0], initial=0)
        ax.set_xlim(0, min(time_axis[-1], 1.5 * time_axis[min(last + 1, time_axis.size - 1)]))
        ax.set_title(f"L = {delays[j]:g} s")
        ax.set_xlabel("time t (s)")
        ax.set_ylabel("output y")
    handles.append(Line2D([], [], color="k", lw=0.6, label="setpoint"))
    fig.legend(handles=handles, loc="outside lower center", ncols=4, fontsize=plots.LEGEND_SIZE)
    fig.suptitle(
        f"Step responses, paper mode (DFR delay), lines joining the {paper.DT:g} s samples; each panel's time range "
        "fits its delay\n(the jump at t = 0+ is the DFR approximant's, Kd / (1 + Kd); a true dead time has none)"
    )
    return fig


def _convergence_figure(per_cell):
    """Per index, every GA run's best value so far over the run's own final
    best, one line per run coloured by its delay."""
    from matplotlib import colormaps
    from matplotlib.lines import Line2D

    delays = np.asarray(paper.DELAYS)
    shade = colormaps["viridis"]
    colors = [shade(j / (delays.size - 1)) for j in range(delays.size)]
    fig = plots.new_figure(figsize=(13, 7.5))
    axes = fig.subplots(2, 3, sharex=True, sharey=True).ravel()
    for ax, name in zip(axes[:-1], INDEX_NAMES, strict=True):
        for j, delay in enumerate(delays):
            for result in per_cell[(delay, name.upper())]:
                best = np.asarray(result.trace.best)
                ax.plot(np.arange(1, best.size + 1), 100 * (best / best[-1] - 1), lw=1, color=colors[j])
        ax.set_title(f"GA {name.upper()}")
        ax.set_xlabel("generation")
        ax.set_ylabel("best so far above the\nrun's final best (%)")
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.yaxis.set_tick_params(labelleft=True)
    plots.percent_above(axes[0])
    handles = [Line2D([], [], color=c, lw=2, label=f"L = {d:g} s") for c, d in zip(colors, delays, strict=True)]
    plots.legend_axes(axes[-1], handles, title="delay (one line per GA run)")
    fig.suptitle(
        "The GA's convergence, paper mode: how far each run's best is above where it ends\n"
        "(0 at the end by definition: when a run stopped improving, not whether it found the optimum; see "
        "convergence.md)"
    )
    return fig
