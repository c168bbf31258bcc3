"""The trade-off between an index and robustness or control effort: the
index minimised under a sweep of bounds on Ms or on the peak control signal,
all in one compiled GA."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import numpy as np

from pidjax._checks import check_choice
from pidjax.analysis.constraints import PerRun
from pidjax.analysis.settings import DEFAULT_LOOP, Loop
from pidjax.tuning.progress import Reporter
from pidjax.tuning.results import csv_text, markdown_text, written
from pidjax.tuning.settings import DEFAULT_GOAL, DEFAULT_SEARCH, Goal
from pidjax.tuning.tune import _indices_of, _run, _single, _study, seed_list

# against: (the constraint it bounds, the measure reached, where the
# measure is in a Tuning, the axis label, its short name)
AGAINST = {
    "ms": ("ms", "ms", "margins", "maximum sensitivity Ms", "Ms"),
    "mt": ("mt", "mt", "margins", "peak complementary sensitivity Mt", "Mt"),
    "mks": ("mks", "mks", "margins", "peak noise-to-control gain max |C S|", "Mks"),
    "control": ("control", "peak_control", "step", "control effort max |u|", "max |u|"),
}
"""What :func:`pidjax.pareto` trades the index against: ``"ms"`` (the
maximum sensitivity), ``"mt"`` (the peak of ``|T|``), ``"mks"`` (the peak of
``|C S|``, which needs a derivative filter) or ``"control"`` (the control
effort, the largest ``|u|`` of the setpoint step response, see
:data:`pidjax.CONSTRAINTS`)."""
PARETO_COLUMNS = ("ms_bound", "ms", "value", "index", "kp", "ki", "kd", "setpoint_weight", "status", "on_front")


def _columns(against):
    constraint, measure = AGAINST[against][:2]
    return (f"{constraint}_bound", measure) + PARETO_COLUMNS[2:]


class ParetoFront:
    """The best controller found under each bound (over the seeds).

    ``rows``: one per bound, ascending; columns :data:`PARETO_COLUMNS` for
    ``against = "ms"`` (``ms_bound``, the Ms reached ``ms``, ...), likewise
    ``mt_bound``, ``mt``, ... and ``mks_bound``, ``mks``, ..., and
    ``control_bound``, ``peak_control``, ... for ``"control"``; ``value`` is
    the index, ``on_front`` whether no other row is at least as good in both
    and better in one. ``results`` holds every run's :class:`~pidjax.Tuning`.
    """

    def __init__(self, index, bounds, results, against="ms"):
        self.index = index
        self.against = against
        self.columns = _columns(against)
        bound_column, measure = self.columns[:2]
        source = AGAINST[against][2]
        self.results = list(results)
        best = {}
        for bound, result in zip(bounds, self.results, strict=True):
            feasible = result.status == "ok"
            if feasible and (bound not in best or result.value < best[bound].value):
                best[bound] = result
        self.rows = []
        for bound in sorted(set(bounds)):
            result = best.get(bound)
            row = {bound_column: bound, "index": index, "status": "ok" if result else "no feasible candidate"}
            if result is not None:
                reached = (result.margins if source == "margins" else result.step_metrics)[measure]
                row.update({measure: reached, "value": result.value})
                row.update(dict(zip(("kp", "ki", "kd"), map(float, result.gains), strict=True)))
                row["setpoint_weight"] = result.setpoint_weight
            self.rows.append({name: row.get(name) for name in self.columns})
        points = [(r[measure], r["value"]) for r in self.rows if r["value"] is not None]
        for row in self.rows:
            if row["value"] is not None:
                mine = (row[measure], row["value"])
                row["on_front"] = not any(
                    p[0] <= mine[0] and p[1] <= mine[1] and (p[0] < mine[0] or p[1] < mine[1]) for p in points
                )

    def __len__(self):
        return len(self.rows)

    def __repr__(self):
        return f"ParetoFront({self.index} against {self.against}, {len(self)} bounds)\n" + self.to_markdown(digits=4)

    def to_csv(self, path=None) -> str:
        return written(path, csv_text(self.rows, self.columns))

    def to_markdown(self, path=None, digits: int = 6) -> str:
        return written(path, markdown_text(self.rows, self.columns, digits))

    def plot(self, ax=None):
        """The index against the measure reached, front points joined; returns the axes."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(5, 3.5), layout="constrained")
        bound_column, measure = self.columns[:2]
        found = [r for r in self.rows if r["value"] is not None]
        front = [r for r in found if r["on_front"]]
        ax.plot([r[measure] for r in front], [r["value"] for r in front], "-o", label="front")
        best = ([r[measure] for r in found], [r["value"] for r in found])
        ax.plot(*best, "x", color="gray", label="best under each bound")
        for r in found:
            ax.axvline(r[bound_column], color="gray", lw=0.3)
        label, short = AGAINST[self.against][3:]
        ax.set_xlabel(label)
        ax.set_ylabel(self.index)
        ax.set_title(f"{self.index} against {short} (thin lines: the bounds)")
        ax.legend(fontsize=8)
        return ax


DEFAULT_MS_LEVELS = (1.2, 1.3, 1.4, 1.5, 1.6, 1.8, 2.0, 2.5)


def pareto(
    plant,
    index: str = "IAE",
    levels=None,
    *,
    against: str = "ms",
    seeds=1,
    loop: Loop = DEFAULT_LOOP,
    goal: Goal = DEFAULT_GOAL,
    search=DEFAULT_SEARCH,
    progress: Callable | None = None,
) -> ParetoFront:
    """``index`` minimised under ``measure <= m`` for every ``m`` of
    ``levels``, every bound and seed a run of one compiled GA (and refinement).

    Args:
        plant: one plant (``FOPDT``, ``TransferFunction``, ...).
        levels: the bounds: Ms bounds, each > 1 (by default
            :data:`DEFAULT_MS_LEVELS`, also Mt's), or Mt, Mks or
            control-effort bounds, each > 0 (no default for Mks and the
            effort: they scale with 1 / the plant's gain).
        against: see :data:`AGAINST`: ``"ms"`` (the maximum sensitivity),
            ``"mt"``, ``"mks"`` or ``"control"`` (the control effort, the
            largest ``|u|`` of the setpoint step response).
        seeds: a count or a sequence of seeds; each bound keeps its best run.
        goal: as in :func:`pidjax.tune`; its constraints are further ones
            every run meets (see :data:`pidjax.CONSTRAINTS`), and the one
            ``against`` names is set per run.
        The rest: as in :func:`pidjax.tune`; ``loop.options`` with a
            derivative filter bounds the whole control signal (see
            :func:`pidjax.analysis.constraints.peak_control`).

    Returns:
        :class:`ParetoFront`.
    """
    study = _study(loop, goal, search)
    single = _single(plant)
    (name,) = _indices_of([index])
    check_choice("against", against, tuple(AGAINST))
    constraint = AGAINST[against][0]
    smallest = 1.0 if against == "ms" else 0.0
    if levels is None:
        if against not in ("ms", "mt"):
            raise ValueError(f"levels must be given for against={against!r}: bounds on it, each > 0")
        levels = DEFAULT_MS_LEVELS
    try:
        levels = [float(m) for m in np.asarray(levels, float).reshape(-1)]
    except (TypeError, ValueError):
        raise ValueError(f"levels must be a list of {against} bounds > {smallest:g}; got {levels!r}") from None
    if not levels or not all(np.isfinite(m) and m > smallest for m in levels):
        raise ValueError(f"levels must be a non-empty list of finite {against} bounds > {smallest:g}; got {levels}")
    seeds = seed_list(seeds)
    constraints = goal.constraints or {}
    if constraint in constraints:
        raise ValueError(f"goal.constraints must not hold {constraint!r}: pareto sets it from levels")
    grid = [(m, s) for m in levels for s in seeds]
    batch = jax.tree_util.tree_map(lambda v: np.repeat(v, len(grid)), single)
    per_run = PerRun(np.array([m for m, _ in grid]))
    study = study._replace(goal=dataclasses.replace(goal, constraints={**constraints, constraint: per_run}))
    results = _run(batch, [name] * len(grid), [s for _, s in grid], study, Reporter(progress))
    return ParetoFront(name.upper(), [m for m, _ in grid], results, against)
