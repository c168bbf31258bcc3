"""Constraints on a tuned controller: robustness (Ms, gain and phase margin)
and overshoot, as a feasibility ranking of the GA's objective."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._api import margins, step_metrics
from ._measures import UNSTABLE_PENALTY

# name: (the measure it bounds, "max" for measure <= bound or "min" for
# measure >= bound, where the measure comes from, its smallest sensible bound)
CONSTRAINTS = {
    "ms": ("ms", "max", "margins", 1.0),
    "gain_margin": ("gain_margin", "min", "margins", 1.0),
    "phase_margin": ("phase_margin", "min", "margins", 0.0),
    "overshoot": ("overshoot_percent", "max", "step", 0.0),
}
"""Constraints ``tune`` and ``sweep`` accept, by name: ``ms`` (maximum
sensitivity, at most), ``gain_margin`` (multiplicative, at least),
``phase_margin`` (degrees, at least) and ``overshoot`` (percent, at most);
each is measured as :func:`pidjax.margins` and :func:`pidjax.step_metrics`
measure it, with the tuning's delay model."""

# An infeasible controller's objective: CONSTRAINT_PENALTY * (1 + v), v its
# summed relative violation capped at MAX_VIOLATION, so that it ranks below
# every feasible one (whose index is below CONSTRAINT_PENALTY) and above every
# unstable one (UNSTABLE_PENALTY), and among the infeasible the less violating
# ranks first: the GA's rank selection then is a feasibility ranking.
CONSTRAINT_PENALTY = 1e9
MAX_VIOLATION = 8.0
assert CONSTRAINT_PENALTY * (1 + MAX_VIOLATION) < UNSTABLE_PENALTY


def check_constraints(constraints, runs: int = 1):
    """``constraints`` (a dict name -> bound, or None) as the sorted names and
    their bounds ``(runs, k)``; a bound may also be one per run ``(runs,)``
    (as :func:`pidjax.pareto` passes them). ValueError for an unknown name
    or a bound outside its range."""
    if constraints is None:
        return (), np.zeros((runs, 0))
    if not isinstance(constraints, dict):
        raise ValueError(f"constraints must be a dict such as {{'ms': 1.4}}; got {constraints!r}")
    names, columns = [], []
    for name, bound in sorted(constraints.items()):
        if name not in CONSTRAINTS:
            raise ValueError(f"constraints: unknown constraint {name!r}; known: {', '.join(CONSTRAINTS)}")
        smallest = CONSTRAINTS[name][3]
        numeric = not isinstance(bound, (bool, str, np.bool_)) and np.asarray(bound).dtype.kind in "iuf"
        values = np.broadcast_to(np.asarray(bound, float), (runs,)) if numeric and np.size(bound) in (1, runs) else None
        if values is None or not np.all(np.isfinite(values)):
            raise ValueError(f"constraints[{name!r}] must be a finite number; got {bound!r}")
        if np.any(values <= smallest):
            raise ValueError(f"constraints[{name!r}] must be > {smallest:g}; got {bound!r}")
        names.append(name)
        columns.append(values)
    return tuple(names), np.stack(columns, axis=-1) if columns else np.zeros((runs, 0))


def _violations(measured, names, bounds):
    """Relative violation of each constraint, 0 where it holds."""
    out = []
    for name, bound in zip(names, bounds, strict=True):
        field, sense, _, _ = CONSTRAINTS[name]
        value = measured[field]
        excess = value / bound - 1.0 if sense == "max" else 1.0 - value / bound
        # A margin of inf (no crossover) holds; a NaN counts as the worst.
        out.append(jnp.where(jnp.isnan(excess), MAX_VIOLATION, jnp.clip(excess, 0.0, MAX_VIOLATION)))
    return out


def penalised(objective, gains, plant, names, bounds, *, delay_model, pade_order, dt, horizon):
    """``objective`` where every constraint of ``names`` holds at its
    ``bounds`` (broadcast against ``objective``, one per name), the
    feasibility-ranked penalty (see :data:`CONSTRAINT_PENALTY`) where one
    does not; unstable loops keep theirs."""
    sources = {CONSTRAINTS[name][2] for name in names}
    measured = {}
    if "margins" in sources:
        measured.update(margins(gains, plant, delay_model=delay_model, pade_order=pade_order)._asdict())
    if "step" in sources:
        sampling = {"dt": dt, "horizon": horizon}
        measured.update(
            step_metrics(gains, plant, delay_model=delay_model, pade_order=pade_order, **sampling)._asdict()
        )
    violation = jnp.minimum(sum(_violations(measured, names, bounds)), MAX_VIOLATION)
    infeasible = CONSTRAINT_PENALTY * (1.0 + violation)
    return jnp.where(objective >= UNSTABLE_PENALTY, objective, jnp.where(violation > 0, infeasible, objective))


def report(names, bounds, step: dict | None, margin: dict | None) -> dict | None:
    """Each constraint's bound, measured value and whether it holds."""
    if not names or step is None:
        return None
    measured = {**step, **margin}
    out = {}
    for name, bound in zip(names, map(float, bounds), strict=True):
        field, sense, _, _ = CONSTRAINTS[name]
        value = measured[field]
        out[name] = {"bound": bound, "value": value, "met": value <= bound if sense == "max" else value >= bound}
    return out
