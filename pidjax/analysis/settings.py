"""How the closed loop is simulated and its indices measured, as one small
object that checks itself when it is made: :class:`Loop`. Every function
that simulates or analyses the loop (:func:`pidjax.evaluate`,
:func:`pidjax.simulate`, :func:`pidjax.step_metrics`, :func:`pidjax.margins`,
:func:`pidjax.is_stable`) and every tuning driver takes one."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pidjax._checks import check_choice, check_integer, check_sampling
from pidjax.analysis.measures import CONVENTIONS
from pidjax.models.controller import PIDOptions
from pidjax.models.delay import DelayModel, Exact, check_delay_model

RESPONSES = ("setpoint", "load")
"""Which unit step drives the loop (the ``response`` of :func:`pidjax.evaluate`
and :func:`pidjax.simulate`): ``"setpoint"``, a unit setpoint step with no
disturbance, or ``"load"``, a unit step disturbance added to the controller's
output at the plant input, ahead of its dead time, with the setpoint at 0 (the
error is ``-y``; the setpoint weights then play no part)."""


@dataclass(frozen=True)
class Loop:
    """How the closed loop is simulated and its indices measured.

    Attributes:
        delay_model: :class:`pidjax.Exact` (the true dead time, default),
            :class:`pidjax.DFR2` (the paper's eq. 7) or :class:`pidjax.Pade`
            (``Pade(order)``, order 1 to 6).
        convention: ``"integral"`` (the integrals of the continuous error,
            default), ``"sampled"`` (the trapezoid of the ``dt`` samples) or
            ``"paper"`` (the plain sums of the paper's Table 2), see
            :class:`pidjax.Indices`.
        dt: sample time of the error signal (s). horizon: last sample time (s).
        options: the controller's structure, :class:`pidjax.PIDOptions`
            (a derivative filter, setpoint weights, actuator limits); None
            for the paper's ideal PID.
        substeps: internal steps per sample for the exact model, for limited
            actuators and for the rational models' integrals; None (default)
            chooses them from the smallest delay (10 internal steps per dead
            time; for the ``"integral"`` convention 5 where the delays are
            whole numbers of steps, else 20) and the fastest time constant
            (see the documentation's discretisation notes). More buys
            accuracy of the true dead time's integrals. Where no grid of the
            batch holds every delay as whole steps (a traced delay, an
            explicit ``substeps`` that does not, several delays that no
            substeps align), the true dead time's integrals take each member
            on a grid of its own, ``h = L / floor(L / h_min)`` with
            ``h_min = dt / substeps`` (by default a fifth of the smallest
            delay and time constant).
        max_delay: upper bound on the delay (s), needed only when the delay
            is traced (it sizes the delay buffer); then also give
            ``substeps``: a traced delay shorter than ``dt / substeps``, zero
            included (zero delays are only recognised when concrete), gets
            the penalty (and ``stable`` False) in the integral convention,
            since its grid would need more steps than compiled.
    """

    delay_model: DelayModel = field(default_factory=Exact)
    convention: str = "integral"
    dt: float = 0.01
    horizon: float = 15.0
    options: PIDOptions | None = None
    substeps: int | None = None
    max_delay: float | None = None

    def __post_init__(self):
        check_delay_model(self.delay_model, "Loop.delay_model")
        check_choice("Loop.convention", self.convention, CONVENTIONS)
        try:
            dt, horizon, _ = check_sampling(self.dt, self.horizon)
        except ValueError as error:
            raise ValueError(f"Loop.{error}") from None
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "horizon", horizon)
        if self.options is not None and not isinstance(self.options, PIDOptions):
            raise ValueError(f"Loop.options must be None or a pidjax.PIDOptions; got {type(self.options).__name__}")
        if self.substeps is not None:
            object.__setattr__(self, "substeps", check_integer("Loop.substeps", self.substeps, 1))
        if self.max_delay is not None:
            try:
                max_delay = float(self.max_delay)
            except (TypeError, ValueError):
                max_delay = math.nan
            if not (math.isfinite(max_delay) and max_delay >= 0):
                raise ValueError(f"Loop.max_delay must be None or a finite number >= 0; got {self.max_delay!r}")
            object.__setattr__(self, "max_delay", max_delay)

    @property
    def samples(self) -> int:
        """How many samples a response has: ``k dt`` for ``k = 0 ...
        floor(horizon / dt)``."""
        return check_sampling(self.dt, self.horizon)[2]


DEFAULT_LOOP = Loop()


def check_loop(loop) -> Loop:
    """``loop`` if it is a :class:`Loop`, or ValueError."""
    if not isinstance(loop, Loop):
        raise ValueError(f"loop must be a pidjax.Loop(...); got {loop!r}")
    return loop
