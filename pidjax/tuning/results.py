"""Results and their writers: a tuned controller (:class:`Tuning`), the
table of a sweep (:class:`SweepTable`) and plain CSV, Markdown and JSON.
A leaf: it imports nothing of the layers that produce results."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pidjax.analysis.measures import INDEX_NAMES
from pidjax.models.controller import PIDOptions
from pidjax.models.discrete import discretize
from pidjax.optim.ga import GATrace


@dataclass(frozen=True)
class Tuning:
    """One tuned controller.

    Attributes:
        gains: ``(Kp, Ki, Kd)``, a read-only float64 numpy array of shape
            ``(3,)`` (``kp, ki, kd = result.gains`` unpacks it), or None
            when no candidate the GA met was stable (``status = "no stable
            candidate"``).
        index: the index minimised. value: its value at ``gains`` (after the
            refinement when on). ga_value: the GA's best value.
        improvement: relative decrease by the refinement, ``1 - value /
            ga_value``: 0 without it, and 0 when it found nothing better
            than the GA's best, whose gains and value are then reported.
        indices, step_metrics, margins: every index, the step measures and the margins
            of ``gains`` (see :class:`Indices`, :class:`StepMetrics`,
            :class:`Margins`), as floats; None without gains.
        trace: the GA's :class:`GATrace`, arrays of ``(generations,)``.
        lower, upper: the search box in the encoding's units (Kp, Ki, Kd for
            ``"gains"``; Kp, Ti, Td for ``"log-time"``).
        delay, seed, encoding, status: the run's settings and outcome
            (``"ok"``, ``"constraints not met"`` or ``"no stable candidate"``).
        plant: the plant's label in a sweep over plants (see
            :func:`pidjax.sweep`), else None.
        options: the controller's :class:`pidjax.PIDOptions` as tuned (its
            filter, limits, anti-windup, sample time and methods, the
            setpoint weight ``setpoint_weight``), or None where not recorded.
        constraints: per constraint of the tuning, its ``bound``, the
            ``value`` the gains reach and whether it is ``met`` (value None,
            not met, without gains); None without constraints. When one is
            not met, ``value`` and ``ga_value`` (and so ``improvement``) are
            those of the penalised objective (see
            :data:`pidjax.CONSTRAINT_PENALTY`).
        objective: what ``value`` is the index of (see :data:`OBJECTIVES`).
        setpoint_weight: the controller's ``b``: tuned (within
            :data:`SETPOINT_WEIGHT_RANGE`, then also the last entry of
            ``lower`` and ``upper``) or the options'.
        load: the indices of the response to a unit load step and its
            ``peak`` (the largest ``|y|``) for the objectives ``"load"`` and
            ``"combined"``; None otherwise or without gains.
    """

    gains: np.ndarray | None
    index: str
    value: float
    ga_value: float
    improvement: float
    indices: dict | None
    step_metrics: dict | None
    margins: dict | None
    trace: GATrace = field(repr=False)
    lower: tuple = ()
    upper: tuple = ()
    delay: float = 0.0
    seed: int = 0
    encoding: str = "log-time"
    status: str = "ok"
    constraints: dict | None = None
    objective: str = "setpoint"
    setpoint_weight: float = 1.0
    load: dict | None = None
    plant: str | None = None
    options: PIDOptions | None = None

    def __post_init__(self):
        # An array for arithmetic (gains * 2, gains @ x), read-only as the
        # frozen result that holds it.
        if self.gains is not None:
            gains = np.array(self.gains, dtype=np.float64)
            gains.flags.writeable = False
            object.__setattr__(self, "gains", gains)

    def discretize(self, sample_time=None, options=None, *, method=None, form="positional", filter_time=None):
        """The tuned controller as a discrete-time PID (see
        :func:`pidjax.discretize`).

        Args:
            sample_time: ``Ts`` (s); default the sample time it was tuned
                at (``PIDOptions(sample_time=...)``), required otherwise.
            options: the controller's options; default those it was tuned
                with (:attr:`options`): its filter, limits, anti-windup and
                methods. The setpoint weight is always the tuning's.
            method: ``"forward"``, ``"backward"`` or ``"tustin"`` for both
                terms, in place of the options' methods.
            form: ``"positional"`` or ``"velocity"``.
            filter_time: the derivative filter's time constant (s) in place
                of the options'.

        Tune with ``PIDOptions(sample_time=...)`` for gains that are optimal
        for the sampled controller itself."""
        if self.gains is None:
            raise ValueError(f"this tuning has no gains to discretise (status {self.status!r})")
        if options is None:
            options = self.options if self.options is not None else PIDOptions()
        if not isinstance(options, PIDOptions):
            raise ValueError(f"options must be a pidjax.PIDOptions; got {type(options).__name__}")
        if sample_time is None:
            if options.sample_time is None:
                raise ValueError("sample_time is required: this controller was tuned continuous (no sample_time)")
            sample_time = options.sample_time
        options = options._replace(setpoint_weight=self.setpoint_weight)
        if filter_time is not None:
            options = options._replace(filter_time=filter_time)
        return discretize(self.gains, sample_time, options, method=method, form=form)

    def row(self) -> dict:
        """The flat record a :class:`SweepTable` holds. Without gains (no
        stable candidate) ``ga_value``, ``value`` and ``improvement_percent``
        are None, not the unstable loop's penalty."""
        row = {} if self.plant is None else {"plant": self.plant}
        row.update({"delay": self.delay, "index": self.index, "seed": self.seed, "status": self.status})
        row.update(objective=self.objective, setpoint_weight=self.setpoint_weight)
        row.update({f"load_{k}": v for k, v in (self.load or {}).items()})
        found = self.gains is not None
        row.update(dict(zip(("kp", "ki", "kd"), map(float, self.gains) if found else (None,) * 3, strict=True)))
        if found:
            row.update(ga_value=self.ga_value, value=self.value, improvement_percent=100 * self.improvement)
        else:
            row.update(ga_value=None, value=None, improvement_percent=None)
        for group in (self.indices, self.step_metrics, self.margins):
            row.update(group or {})
        if self.constraints is not None:
            row["constraints_met"] = all(c["met"] for c in self.constraints.values())
        return row


MARGIN_COLUMNS = ("gain_margin", "phase_margin", "delay_margin", "ms", "critical_kp", "mt", "mks")
STEP_COLUMNS = ("overshoot_percent", "settling_time", "rise_time", "peak_time", "steady_state_error", "peak_control")
LOAD_FIELDS = INDEX_NAMES + ("peak",)
COLUMNS = (
    ("delay", "index", "seed", "status", "objective", "kp", "ki", "kd", "setpoint_weight")
    + ("ga_value", "value", "improvement_percent")
    + INDEX_NAMES
    + STEP_COLUMNS
    + MARGIN_COLUMNS
    + ("stable", "constraints_met")
    + tuple(f"load_{name}" for name in LOAD_FIELDS)
)


class SweepTable:
    """One row per delay (or plant) x index x seed (see :data:`COLUMNS`,
    led by a ``plant`` column in a sweep over plants); ``results`` holds the
    :class:`Tuning` objects, traces included. Infinite margins and missing
    values are written as empty CSV cells, ``null`` in JSON; a run with no
    stable candidate has no gains and no values (see :meth:`Tuning.row`)."""

    columns = COLUMNS

    def __init__(self, results: Sequence[Tuning]):
        self.results = list(results)
        if any(r.plant is not None for r in self.results):
            self.columns = ("plant",) + COLUMNS
        self.rows = [{name: r.row().get(name) for name in self.columns} for r in self.results]

    def __len__(self):
        return len(self.rows)

    def __iter__(self):
        return iter(self.rows)

    def __repr__(self):
        return f"SweepTable({len(self)} rows)\n" + self.to_markdown(digits=4)

    def to_json(self, path=None, **json_kwargs) -> str:
        text = json.dumps([{k: plain(v) for k, v in row.items()} for row in self.rows], **json_kwargs)
        return written(path, text)

    def to_csv(self, path=None) -> str:
        return written(path, csv_text(self.rows, self.columns))

    def to_markdown(self, path=None, digits: int = 6) -> str:
        return written(path, markdown_text(self.rows, self.columns, digits))

    def by_cell(self) -> dict:
        """The results by ``(delay, index)`` (``(plant, index)`` in a sweep
        over plants), each cell's runs in seed order."""
        cells = {}
        for result in self.results:
            key = result.delay if result.plant is None else result.plant
            cells.setdefault((key, result.index), []).append(result)
        return cells


def plain(value):
    """``value`` with a non-finite float as None (JSON null, an empty cell)."""
    if isinstance(value, (float, np.floating)) and not math.isfinite(value):
        return None
    return value


def csv_text(rows, columns) -> str:
    """Rows of dicts as CSV; missing and non-finite values as empty cells."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if plain(row[k]) is None else row[k]) for k in columns})
    return buffer.getvalue()


def markdown_text(rows, columns, digits: int = 6) -> str:
    """Rows of dicts as a Markdown table; floats to ``digits`` significant digits."""

    def cell(value):
        value = plain(value)
        if value is None:
            return "-"
        if isinstance(value, float):
            return f"{value:.{digits}g}"
        return str(value)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(row[k]) for k in columns) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def written(path, text):
    if path is not None:
        with open(path, "w", encoding="utf-8") as handle:
            handle.write(text)
    return text
