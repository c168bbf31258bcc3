"""The trade-off between an index and robustness: the index minimised under
a sweep of maximum-sensitivity bounds, all in one compiled GA."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import optax

from ._constraints import PerRun
from ._tune import _indices_of, _run, _shared, _single, _written, csv_text, markdown_text, seed_list

PARETO_COLUMNS = ("ms_bound", "ms", "value", "index", "kp", "ki", "kd", "status", "on_front")


class ParetoFront:
    """The best controller found under each Ms bound (over the seeds).

    ``rows``: one per bound, ascending (:data:`PARETO_COLUMNS`); ``ms`` is the
    Ms its gains reach, ``value`` the index, ``on_front`` whether no other
    row is at least as good in both and better in one. ``results`` holds
    every run's :class:`~pidjax.Tuning`.
    """

    columns = PARETO_COLUMNS

    def __init__(self, index, bounds, results):
        self.index = index
        self.results = list(results)
        best = {}
        for bound, result in zip(bounds, self.results, strict=True):
            feasible = result.status == "ok"
            if feasible and (bound not in best or result.value < best[bound].value):
                best[bound] = result
        self.rows = []
        for bound in sorted(set(bounds)):
            result = best.get(bound)
            row = {"ms_bound": bound, "index": index, "status": "ok" if result else "no feasible candidate"}
            if result is not None:
                row.update(ms=result.margins["ms"], value=result.value)
                row.update(dict(zip(("kp", "ki", "kd"), result.gains, strict=True)))
            self.rows.append({name: row.get(name) for name in PARETO_COLUMNS})
        points = [(r["ms"], r["value"]) for r in self.rows if r["value"] is not None]
        for row in self.rows:
            if row["value"] is not None:
                mine = (row["ms"], row["value"])
                row["on_front"] = not any(
                    p[0] <= mine[0] and p[1] <= mine[1] and (p[0] < mine[0] or p[1] < mine[1]) for p in points
                )

    def __len__(self):
        return len(self.rows)

    def __repr__(self):
        return f"ParetoFront({self.index}, {len(self)} bounds)\n" + self.to_markdown(digits=4)

    def to_csv(self, path=None) -> str:
        return _written(path, csv_text(self.rows, PARETO_COLUMNS))

    def to_markdown(self, path=None, digits: int = 6) -> str:
        return _written(path, markdown_text(self.rows, PARETO_COLUMNS, digits))

    def plot(self, ax=None):
        """The index against the Ms reached, front points joined; returns the axes."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(5, 3.5))
        found = [r for r in self.rows if r["value"] is not None]
        front = [r for r in found if r["on_front"]]
        ax.plot([r["ms"] for r in front], [r["value"] for r in front], "-o", label="front")
        ax.plot([r["ms"] for r in found], [r["value"] for r in found], "x", color="gray", label="best under each bound")
        for r in found:
            ax.axvline(r["ms_bound"], color="gray", lw=0.3)
        ax.set_xlabel("maximum sensitivity Ms")
        ax.set_ylabel(self.index)
        ax.set_title(f"{self.index} against Ms (thin lines: the bounds)")
        ax.legend(fontsize=8)
        return ax


def pareto(
    plant,
    index: str = "IAE",
    ms=(1.2, 1.3, 1.4, 1.5, 1.6, 1.8, 2.0, 2.5),
    *,
    seeds=1,
    delay_model: str = "exact",
    convention: str = "integral",
    population: int = 100,
    generations: int = 300,
    bounds="auto",
    encoding: str = "log-time",
    warm_start: bool = True,
    refine: bool = True,
    refine_steps: int = 200,
    optimizer: optax.GradientTransformation | None = None,
    operators: dict | None = None,
    selection_pressure: float = 0.08,
    non_uniform_shape: float = 3.0,
    pade_order: int = 4,
    dt: float = 0.01,
    horizon: float = 15.0,
    constraints: dict | None = None,
    progress: Callable | None = None,
) -> ParetoFront:
    """``index`` minimised under ``Ms <= m`` for every ``m`` of ``ms``, every
    bound and seed a run of one compiled GA (and refinement).

    Args:
        plant: one ``FOPDT``, ``SOPDT`` or ``IPDT``.
        ms: the Ms bounds, each > 1.
        seeds: a count or a sequence of seeds; each bound keeps its best run.
        constraints: further constraints every run meets (see
            :data:`pidjax.CONSTRAINTS`); ``ms`` is set per run.
        The rest: as in :func:`pidjax.tune`.

    Returns:
        :class:`ParetoFront`.
    """
    fields = _single(plant)
    (name,) = _indices_of([index])
    try:
        levels = [float(m) for m in np.asarray(ms, float).reshape(-1)]
    except (TypeError, ValueError):
        raise ValueError(f"ms must be a list of Ms bounds > 1; got {ms!r}") from None
    if not levels or not all(np.isfinite(m) and m > 1 for m in levels):
        raise ValueError(f"ms must be a non-empty list of finite Ms bounds > 1; got {levels}")
    seeds = seed_list(seeds)
    if constraints is not None and not isinstance(constraints, dict):
        raise ValueError(f"constraints must be a dict such as {{'overshoot': 5}}; got {constraints!r}")
    if constraints and "ms" in constraints:
        raise ValueError("constraints must not hold 'ms': pareto sets it from ms")
    grid = [(m, s) for m in levels for s in seeds]
    per_run = np.array([m for m, _ in grid])
    batch = type(plant)(*(np.full(len(grid), v) for v in fields))
    constraints = {**(constraints or {}), "ms": PerRun(per_run)}
    settings = _shared(locals())
    results = _run(batch, [name] * len(grid), [s for _, s in grid], **settings)
    return ParetoFront(name.upper(), [m for m, _ in grid], results)
