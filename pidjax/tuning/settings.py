"""The settings of a tuning as small objects, each checking itself once
when it is made: how the loop is simulated (:class:`Loop`, shared with the
analysis functions), what is
minimised besides the index (:class:`Goal`) and how it is searched, a
pipeline of stages (:class:`GA`, then optionally :class:`Refine`).

``tune``, ``sweep``, ``pareto`` and the ``Retuner`` take them; their
``repr`` is what a sweep's checkpoint records of them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import optax

from pidjax._checks import check_choice
from pidjax.optim.ga import GAConfig, _check_config, check_shapes
from pidjax.optim.refine import check_settings

ENCODINGS = ("log-time", "gains")
"""How a chromosome codes the controller.

``"log-time"``: ``(log Kp, log Ti, log Td)`` with ``Ti = Kp / Ki`` and
``Td = Kd / Kp``; a box in (Kp, Ti, Td), all positive. The optima of the
time-weighted indices cancel the plant's lag with the integral zero
(``Ti`` close to the time constant), a narrow valley in (Kp, Ki) that is an
axis-aligned one here. ``"gains"``: ``(Kp, Ki, Kd)`` themselves in a linear
box, the paper's chromosome.
"""

OBJECTIVES = ("setpoint", "load", "combined")
"""What a tuning minimises the ``index`` of (:attr:`Goal.objective`):
``"setpoint"`` the unit setpoint step response (the paper's); ``"load"`` the
response to a unit step load disturbance at the plant input (see
:func:`pidjax.evaluate`'s ``response``); ``"combined"`` the setpoint response's
index plus ``load_weight`` times the load response's."""

# The load index's weight in "combined", at most: a weighted index of a
# stable loop must stay far below CONSTRAINT_PENALTY, or it would rank
# below the infeasible controllers.
MAX_LOAD_WEIGHT = 1e3

OPERATORS = tuple(name for name in GAConfig._fields if name not in ("population", "generations"))

PRECISIONS = ("float64", "float32")
"""The arithmetic of a compiled search (:attr:`GA.precision`): the GA's and
the refinement's. ``"float64"`` whatever ``jax_enable_x64`` says (the
time-weighted indices of a float32 loop at short delays or long horizons are
off by percents to orders of magnitude, see the documentation's precision
notes); a tuning's report (indices, step measures, margins) is float64
either way."""


def _box(value):
    """``"auto"``, or a box of finite numbers ``(2, 3)`` or ``(n, 2, 3)`` as
    nested tuples (a value: comparable, hashable, its repr complete)."""
    if isinstance(value, str):
        check_choice("GA.bounds", value, ("auto",))
        return value
    try:
        box = np.asarray(value, float)
    except (TypeError, ValueError):
        box = None
    if box is None or box.shape[-2:] != (2, 3) or box.ndim not in (2, 3) or not np.all(np.isfinite(box)):
        raise ValueError(
            f"GA.bounds must be 'auto' or finite numbers [lower, upper] of shape (2, 3), or (delays, 2, 3) for "
            f"sweep; got {value!r}"
        )
    return tuple(tuple(tuple(row) for row in part) for part in box) if box.ndim == 3 else tuple(map(tuple, box))


def _flag(name, value):
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False; got {value!r}")
    return bool(value)


@dataclass(frozen=True)
class Goal:
    """What a tuning minimises, besides the index it is given.

    Attributes:
        objective: which step response's index (see :data:`OBJECTIVES`).
        load_weight: the load index's weight in ``"combined"``, in
            ``(0, 1000]``.
        constraints: bounds the controller must meet, by name (see
            :data:`pidjax.CONSTRAINTS`), e.g. ``{"ms": 1.4, "overshoot": 5}``.
            The search minimises the index among controllers that meet them
            all, ranking the others below by their summed relative violation
            (:data:`pidjax.CONSTRAINT_PENALTY`); the result reports each
            constraint's value.
        tune_setpoint_weight: search the setpoint weight ``b`` as a fourth
            gene, in :data:`pidjax.SETPOINT_WEIGHT_RANGE`, jointly with the
            gains (it changes only the setpoint response).
    """

    objective: str = "setpoint"
    load_weight: float = 1.0
    constraints: dict | None = None
    tune_setpoint_weight: bool = False

    def __post_init__(self):
        check_choice("Goal.objective", self.objective, OBJECTIVES)
        weight = self.load_weight
        if isinstance(weight, (bool, np.bool_)) or not isinstance(weight, (int, float, np.integer, np.floating)):
            raise ValueError(f"Goal.load_weight must be a number in (0, {MAX_LOAD_WEIGHT:g}]; got {weight!r}")
        if not 0 < float(weight) <= MAX_LOAD_WEIGHT:
            raise ValueError(f"Goal.load_weight must be a number in (0, {MAX_LOAD_WEIGHT:g}]; got {weight!r}")
        object.__setattr__(self, "load_weight", float(weight))
        if self.constraints is not None and not isinstance(self.constraints, dict):
            raise ValueError(f"Goal.constraints must be a dict such as {{'overshoot': 5}}; got {self.constraints!r}")
        tuned = _flag("Goal.tune_setpoint_weight", self.tune_setpoint_weight)
        if tuned and self.objective == "load":
            raise ValueError(
                "Goal.tune_setpoint_weight=True needs objective 'setpoint' or 'combined': the setpoint weight does "
                "not change the response to a load"
            )
        object.__setattr__(self, "tune_setpoint_weight", tuned)


@dataclass(frozen=True)
class GA:
    """The real-coded genetic algorithm (GAOT's operators), the first stage
    of a search.

    Attributes:
        population, generations: its size; ``generations`` counts evaluated
            populations, so a run costs ``population * generations``
            evaluations.
        encoding: ``"log-time"`` (default) or ``"gains"``, see :data:`ENCODINGS`.
        bounds: the search box. ``"auto"`` (default), a box from the plant's
            ultimate gain Ku and period Tu (with the loop's delay model; see
            :data:`pidjax.tuning.tune.AUTO_LOG_TIME` and ``AUTO_GAINS``), or
            ``[lower, upper]`` of shape ``(2, 3)`` in the encoding's units;
            :func:`pidjax.sweep` takes ``(len(delays), 2, 3)`` too, one box
            per delay (as the paper chose its boxes). The refinement stays
            inside it.
        warm_start: place classical controllers (:func:`pidjax.warm_start`)
            in the initial population in place of uniform draws; False is
            GAOT's purely uniform initialisation.
        operators: GAOT operator counts by :class:`pidjax.GAConfig` field name.
        selection_pressure, non_uniform_shape: q of the selection and b of
            the non-uniform mutations.
        precision: the compiled search's arithmetic, this GA's and the
            refinement's after it, see :data:`PRECISIONS`; a tuning's
            ``value`` and ``ga_value`` are in it.
    """

    population: int = 100
    generations: int = 300
    encoding: str = "log-time"
    bounds: object = "auto"
    warm_start: bool = True
    operators: dict | None = None
    selection_pressure: float = 0.08
    non_uniform_shape: float = 3.0
    precision: str = "float64"

    def __post_init__(self):
        check_choice("GA.encoding", self.encoding, ENCODINGS)
        object.__setattr__(self, "bounds", _box(self.bounds))
        check_choice("GA.precision", self.precision, PRECISIONS)
        object.__setattr__(self, "warm_start", _flag("GA.warm_start", self.warm_start))
        operators = self.operators or {}
        if not isinstance(operators, dict):
            raise ValueError(f"GA.operators must be a dict of operator counts; got {operators!r}")
        unknown = sorted(set(operators) - set(OPERATORS))
        if unknown:
            raise ValueError(f"GA.operators: unknown operator {unknown[0]!r}; known: {', '.join(OPERATORS)}")
        try:
            _check_config(self.config())
        except ValueError as error:
            raise ValueError(f"GA.{error}") from None
        for name in ("selection_pressure", "non_uniform_shape"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise ValueError(f"GA.{name} must be a number; got {value!r}")
        try:
            check_shapes(self.selection_pressure, self.non_uniform_shape)
        except ValueError as error:
            raise ValueError(f"GA.{error}") from None

    def config(self) -> GAConfig:
        """The static configuration of :func:`pidjax.evolve`."""
        return GAConfig(population=self.population, generations=self.generations, **(self.operators or {}))


@dataclass(frozen=True)
class Refine:
    """Gradient refinement from the GA's best, a stage after :class:`GA`:
    ``steps`` updates of ``optimizer`` (Adam, rate 1e-3, by default) in box
    coordinates, keeping the best point visited, inside the GA's box (see
    :func:`pidjax.refine`)."""

    optimizer: optax.GradientTransformation | None = None
    steps: int = 200

    def __post_init__(self):
        try:
            _, steps = check_settings(self.optimizer, self.steps, "steps")
        except ValueError as error:
            raise ValueError(f"Refine.{error}") from None
        object.__setattr__(self, "steps", steps)

    def __repr__(self):
        # An optimiser's repr names its functions' addresses: not recorded.
        return f"Refine(steps={self.steps})"


DEFAULT_GOAL = Goal()
DEFAULT_SEARCH = (GA(), Refine())


def check_search(search) -> tuple[GA, Refine | None]:
    """A search pipeline ``GA(...)`` or ``(GA(...), Refine(...))`` as its
    two stages, or ValueError."""
    stages = search if isinstance(search, (tuple, list)) else (search,)
    ok = 1 <= len(stages) <= 2 and isinstance(stages[0], GA) and all(isinstance(s, Refine) for s in stages[1:])
    if not ok:
        raise ValueError(f"search must be GA(...) or (GA(...), Refine(...)); got {search!r}")
    return stages[0], (stages[1] if len(stages) == 2 else None)
