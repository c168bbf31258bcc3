"""The seed paper's setting and published numbers (Mirzal, Yoshii, Furukawa).

"PID Parameters Optimization by Using Genetic Algorithm": FOPDT plant
``exp(-L s) / (s + 1)``, ideal PID, unit step, error sampled every 0.01 s up to
15 s, delay approximated by the second-order DFR series (``DFR2()``) and
indices as plain sums (``convention="paper"``): :data:`LOOP`. The study
``pidjax paper`` runs a GA of 100 members and no gradient stage
(:data:`SEARCH`).
"""

from __future__ import annotations

import csv
from importlib import resources

from pidjax.analysis.settings import Loop
from pidjax.models.delay import DFR2
from pidjax.tuning.settings import GA

DELAYS = (0.01, 0.025, 0.05, 0.075, 0.1, 0.25, 0.5, 0.75, 1.0)
DT = 0.01
HORIZON = 15.0
LOOP = Loop(delay_model=DFR2(), convention="paper", dt=DT, horizon=HORIZON)
"""The paper's loop: the DFR approximant, the indices as plain sums of the
0.01 s samples up to 15 s."""
SEARCH = GA(population=100, generations=300)
"""The study's search: 100 members as the paper's GA, no gradient stage;
pidjax's own encoding and warm start (the study's other arms take the
paper's gains and uniform start)."""
INDEX_COLUMNS = ("MSE", "IAE", "ISE", "ITAE", "ITSE")


def _rows(name):
    with resources.files("pidjax").joinpath("data", name).open() as handle:
        return list(csv.DictReader(handle))


def table2(method: str) -> dict[float, dict[str, float]]:
    """Table 2 indices of ``"ziegler_nichols"`` or ``"iterative_method"``, by delay."""
    rows = [r for r in _rows("table2.csv") if r["method"] == method]
    if not rows:
        raise ValueError(f"method must be 'ziegler_nichols' or 'iterative_method'; got {method!r}")
    return {float(r["delay"]): {k: float(r[k]) for k in INDEX_COLUMNS} for r in rows}


def table2_ga() -> dict[tuple[float, str], float]:
    """The index value the paper's GA reached, by (delay, optimised index)."""
    return {(float(r["delay"]), r["optimized_index"]): float(r["value"]) for r in _rows("table2_ga.csv")}


def table1() -> dict[str, dict[str, float]]:
    """Table 1: average standard measures, by measure then method."""
    return {r["measure"]: {k: float(v) for k, v in r.items() if k != "measure"} for r in _rows("table1.csv")}
