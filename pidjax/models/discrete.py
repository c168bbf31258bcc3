"""The discrete-time PID: the difference equations that a controller running
at a sample time executes, in positional and velocity (incremental) form.

With ``e = r - y`` and ``e_c = c r - y``, each sample ``k``::

    D_k = decay D_(k-1) + gain (e_c,k - e_c,(k-1))          filtered derivative
    I   = I_k + now e_k                                  integral, this sample's share
    v_k = Kp (b r_k - y_k) + I + D_k                      unsaturated output
    u_k = clip(v_k, u_min, u_max)
    I_(k+1) = I + later e_k   (+ the anti-windup)

The integral's shares ``now`` and ``later`` of ``Ts Ki e_k`` are ``(0,
Ts Ki)`` for the forward (Euler) integral, ``(Ts Ki, 0)`` for the backward
one and ``(Ts Ki / 2, Ts Ki / 2)`` for Tustin's (trapezoidal); the
derivative ``Kd s / (Tf s + 1)`` maps ``s`` to ``z`` by the same rule,
``decay, gain`` = ``Tf / (Tf + Ts), Kd / (Tf + Ts)`` (backward), ``(2 Tf -
Ts) / (2 Tf + Ts), 2 Kd / (2 Tf + Ts)`` (Tustin), ``1 - Ts / Tf, Kd / Tf``
(forward). Clamping withholds the sample's integration while the output is
saturated and the error pushes it further; back-calculation adds ``Ts (u_k
- v_k) / Tt`` to the integral. This is the controller that
``pidjax.evaluate`` and ``pidjax.simulate`` run with
``PIDOptions(sample_time=...)``, to round-off.

The velocity form computes the change ``du_k = Kp (b dr_k - dy_k) + dI_k +
dD_k`` and outputs ``u_k = clip(u_(k-1) + du_k)``: unsaturated, the same
sequence; saturated, the output's own limit stops the integration (the
form's anti-windup), so ``antiwindup`` plays no part in it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import jax
import numpy as np

from pidjax.models.controller import (
    ANTIWINDUP_MODES,
    DISCRETE_METHODS,
    INTEGRAL_NOW,
    PIDOptions,
    default_tracking_time,
    derivative_form,
)

FORMS = ("positional", "velocity")


class DiscreteState(NamedTuple):
    """What a discrete PID keeps from one sample to the next."""

    integral: float = 0.0  # the integral before this sample's share
    derivative: float = 0.0  # D_(k-1)
    error_c: float = 0.0  # e_c at the last sample, c r - y
    error: float = 0.0  # e at the last sample (the velocity form's integral)
    setpoint: float = 0.0  # r at the last sample (the velocity form)
    measurement: float = 0.0  # y at the last sample (the velocity form)
    output: float = 0.0  # u at the last sample


def _number(name, value, positive=False, infinite=False):
    """``value`` as a float: finite (or infinite where ``infinite``), > 0
    where ``positive``; else a ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number; got {value!r}")
    value = float(value)
    if math.isnan(value) or not (infinite or math.isfinite(value)) or (positive and not value > 0):
        allowed = ("> 0 and " if positive else "") + ("not NaN" if infinite else "finite")
        raise ValueError(f"{name} must be {allowed}; got {value}")
    return value


def _check(values: dict, name) -> None:
    """The fields of a :class:`DiscretePID` (``values``) checked, each
    misuse a ValueError naming the argument ``name(field)``."""
    for field in ("kp", "ki", "kd", "setpoint_weight", "derivative_setpoint_weight"):
        _number(name(field), values[field])
    ts = _number(name("sample_time"), values["sample_time"], positive=True)
    tf = values["filter_time"]
    if tf != 0.0:
        tf = _number(name("filter_time"), tf, positive=True)
    _number(name("tracking_time"), values["tracking_time"], positive=True)
    for field, allowed in (
        ("integral_method", DISCRETE_METHODS),
        ("derivative_method", DISCRETE_METHODS),
        ("antiwindup", ANTIWINDUP_MODES),
        ("form", FORMS),
    ):
        if values[field] not in allowed:
            raise ValueError(f"{name(field)} must be one of {allowed}; got {values[field]!r}")
    limits = values["output_limits"]
    if not isinstance(limits, tuple) or len(limits) != 2:
        raise ValueError(f"{name('output_limits')} must be (u_min, u_max); got {limits!r}")
    low, high = (_number(f"{name('output_limits')}[{i}]", v, infinite=True) for i, v in enumerate(limits))
    if not low < high:
        raise ValueError(f"{name('output_limits')} must have u_min < u_max; got ({low}, {high})")
    method = values["derivative_method"]
    # Without derivative action the derivative's form plays no part.
    if values["kd"] != 0.0 and method != "backward" and tf == 0.0:
        raise ValueError(
            f"the derivative's {method!r} form needs a derivative filter ({name('filter_time')} > 0): "
            "without one the sampled derivative rings or is not causal; use 'backward'"
        )
    if values["kd"] != 0.0 and method == "forward" and not tf > ts / 2:
        raise ValueError(f"the derivative's 'forward' form needs filter_time > sample_time / 2 = {ts / 2:g}; got {tf}")


@dataclass(frozen=True)
class DiscretePID:
    """A PID discretised at ``sample_time`` (see the module's equations);
    made by :func:`pidjax.discretize` or ``Tuning.discretize``.

    Attributes:
        kp, ki, kd: the continuous gains. sample_time: ``Ts`` (s).
        filter_time: the derivative filter's ``Tf`` (0: none).
        setpoint_weight, derivative_setpoint_weight: ``b`` and ``c``.
        output_limits: ``(u_min, u_max)``; ``(-inf, inf)`` without limits.
        antiwindup: ``"clamping"`` or ``"back-calculation"`` (the positional form's).
        tracking_time: back-calculation's ``Tt``.
        integral_method, derivative_method: ``"forward"``, ``"backward"`` or ``"tustin"``.
        form: ``"positional"`` or ``"velocity"``: which :meth:`update` runs.
    """

    kp: float
    ki: float
    kd: float
    sample_time: float
    filter_time: float = 0.0
    setpoint_weight: float = 1.0
    derivative_setpoint_weight: float = 1.0
    output_limits: tuple = (-math.inf, math.inf)
    antiwindup: str = "clamping"
    tracking_time: float = 1.0
    integral_method: str = "forward"
    derivative_method: str = "backward"
    form: str = "positional"

    def __post_init__(self):
        _check(vars(self), lambda field: f"DiscretePID.{field}")

    @property
    def integral_now(self) -> float:
        """The integral's gain on the error of the sample itself."""
        return INTEGRAL_NOW[self.integral_method] * self.sample_time * self.ki

    @property
    def integral_later(self) -> float:
        """... and on it at the next sample (forward: all of ``Ts Ki``)."""
        return (1.0 - INTEGRAL_NOW[self.integral_method]) * self.sample_time * self.ki

    def _derivative(self):
        if self.kd == 0.0:
            return 0.0, 0.0
        return derivative_form(self.derivative_method, self.kd, self.filter_time, self.sample_time)

    @property
    def derivative_decay(self) -> float:
        """The filtered derivative's pole: ``D_k = decay D_(k-1) + ...``
        (negative, a derivative that alternates in sign, for Tustin's form
        with ``filter_time < sample_time / 2``)."""
        return self._derivative()[0]

    @property
    def derivative_gain(self) -> float:
        """... ``+ gain (e_c,k - e_c,(k-1))``."""
        return self._derivative()[1]

    def coefficients(self) -> dict:
        """The difference equations' numbers by name (see the module's notes)."""
        low, high = self.output_limits
        return {
            "sample_time": self.sample_time,
            "kp": self.kp,
            "setpoint_weight": self.setpoint_weight,
            "derivative_setpoint_weight": self.derivative_setpoint_weight,
            "integral_now": self.integral_now,
            "integral_later": self.integral_later,
            "derivative_decay": self.derivative_decay,
            "derivative_gain": self.derivative_gain,
            "u_min": low,
            "u_max": high,
            "antiwindup": self.antiwindup,
            "tracking_time": self.tracking_time,
            "form": self.form,
        }

    def transfer_function(self):
        """The linear controller (no limits) in ``z^-1``: ``(num_r, num_y,
        den)``, with ``u = (num_r(z^-1) r - num_y(z^-1) y) / den(z^-1)``,
        coefficients of ``z^0, z^-1, ...``."""
        # Ki F_I(z) = (i0 + i1 z^-1) / (1 - z^-1); gain (1 - z^-1) / (1 - decay z^-1).
        integral = np.array([self.integral_now, self.integral_later])
        decay, gain = self.derivative_decay, self.derivative_gain
        difference = np.array([1.0, -1.0])
        filter_den = np.array([1.0, -decay])
        den = np.convolve(difference, filter_den)

        def channel(p_weight, d_weight):
            proportional = p_weight * self.kp * den
            integrated = np.convolve(integral, filter_den)
            derivative = d_weight * gain * np.convolve(difference, difference)
            return proportional + integrated + derivative

        return channel(self.setpoint_weight, self.derivative_setpoint_weight), channel(1.0, 1.0), den

    def initial_state(self, setpoint: float = 0.0, measurement: float = 0.0, output: float = 0.0) -> DiscreteState:
        """The state of a controller at rest, so that it starts without a
        bump: its next update with ``setpoint`` and ``measurement`` outputs
        ``output`` (in either form)."""
        r, y, u = float(setpoint), float(measurement), float(output)
        integral = u - self.kp * (self.setpoint_weight * r - y) - self.integral_now * (r - y)
        # The velocity form adds the integral's whole increment to the output it holds.
        held = u - (self.integral_now + self.integral_later) * (r - y) if self.form == "velocity" else u
        return DiscreteState(integral, 0.0, self.derivative_setpoint_weight * r - y, r - y, r, y, held)

    def update(self, state: DiscreteState, setpoint: float, measurement: float):
        """One sample: ``(u, next_state)`` for the setpoint ``r_k`` and the
        measured output ``y_k``, in the controller's form."""
        r, y = float(setpoint), float(measurement)
        low, high = self.output_limits
        e, e_c = r - y, self.derivative_setpoint_weight * r - y
        derivative = self.derivative_decay * state.derivative + self.derivative_gain * (e_c - state.error_c)
        if self.form == "velocity":
            proportional = self.kp * (self.setpoint_weight * (r - state.setpoint) - (y - state.measurement))
            integral = self.integral_now * e + self.integral_later * state.error
            u = min(max(state.output + proportional + integral + derivative - state.derivative, low), high)
            return u, DiscreteState(state.integral, derivative, e_c, e, r, y, u)
        integral = state.integral + self.integral_now * e
        unsaturated = self.kp * (self.setpoint_weight * r - y) + integral + derivative
        u = min(max(unsaturated, low), high)
        later = integral + self.integral_later * e
        if self.antiwindup == "clamping":
            pushing = u != unsaturated and np.sign(self.ki * e) == np.sign(unsaturated - u)
            following = state.integral if pushing else later
        else:
            following = later + self.sample_time * (u - unsaturated) / self.tracking_time
        return u, DiscreteState(following, derivative, e_c, e, r, y, u)

    def run(self, setpoints, measurements, state: DiscreteState | None = None):
        """The outputs ``u_k`` (numpy) for the sequences of setpoints and
        measurements, from ``state`` (default: at rest at 0)."""
        state = DiscreteState() if state is None else state
        r = np.broadcast_to(np.asarray(setpoints, float), np.shape(measurements))
        outputs = np.empty(len(r))
        for k, (rk, yk) in enumerate(zip(r, np.asarray(measurements, float), strict=True)):
            outputs[k], state = self.update(state, rk, yk)
        return outputs

    def bumpless(self, new: DiscretePID, state: DiscreteState, setpoint: float, measurement: float):
        """The state for the controller ``new`` (new gains, weights or sample
        time) taking over at a sample where this one, in ``state``, would see
        ``setpoint`` and ``measurement``: ``new.update`` then gives the output
        this controller would have given, and the change makes no bump."""
        u, _ = replace(self, output_limits=(-math.inf, math.inf)).update(state, setpoint, measurement)
        r, y = float(setpoint), float(measurement)
        e, e_c = r - y, new.derivative_setpoint_weight * r - y
        derivative = new.derivative_decay * state.derivative + new.derivative_gain * (e_c - state.error_c)
        if new.form == "velocity":
            # The velocity form carries its last output: the new one follows on from it.
            return state._replace(
                output=u
                - (
                    new.kp * (new.setpoint_weight * (r - state.setpoint) - (y - state.measurement))
                    + new.integral_now * e
                    + new.integral_later * state.error
                    + derivative
                    - state.derivative
                )
            )
        integral = u - new.kp * (new.setpoint_weight * r - y) - derivative - new.integral_now * e
        return state._replace(integral=integral)


def discretize(
    gains,
    sample_time: float,
    options: PIDOptions | None = None,
    *,
    method: str | None = None,
    form: str = "positional",
) -> DiscretePID:
    """The discrete-time PID of ``gains (Kp, Ki, Kd)`` with the controller
    ``options`` (filter, weights, limits, anti-windup) at ``sample_time``.

    Args:
        gains: ``(Kp, Ki, Kd)``.
        sample_time: ``Ts`` (s), > 0.
        options: a :class:`pidjax.PIDOptions` (default: an ideal PID without
            limits); its ``integral_method`` and ``derivative_method``
            apply unless ``method`` is given.
        method: ``"forward"``, ``"backward"`` or ``"tustin"`` for both the
            integral and the derivative.
        form: ``"positional"`` or ``"velocity"``.

    Returns:
        a :class:`DiscretePID`; ``PIDOptions(sample_time=Ts, ...)`` in
        ``evaluate``, ``simulate`` and ``tune`` runs the same controller.
    """
    values = np.asarray(gains, float) if not isinstance(gains, str) else None
    if values is None or values.shape != (3,) or not np.all(np.isfinite(values)):
        raise ValueError(f"gains must be three finite numbers (Kp, Ki, Kd); got {gains!r}")
    options = PIDOptions() if options is None else options
    if not isinstance(options, PIDOptions):
        raise ValueError(f"options must be a pidjax.PIDOptions; got {type(options).__name__}")
    kp, ki, kd = (float(v) for v in values)
    ts = _number("sample_time", sample_time, positive=True)
    limits = (-math.inf, math.inf) if options.output_limits is None else tuple(options.output_limits)
    if options.tracking_time is not None:
        tracking = options.tracking_time
    else:
        # The simulated loop's default, in float64 whatever JAX's default.
        with jax.enable_x64(True):
            tracking = float(default_tracking_time(kp, ki, kd, ts))
    fields = {
        "kp": kp,
        "ki": ki,
        "kd": kd,
        "sample_time": ts,
        "filter_time": 0.0 if options.filter_time is None else options.filter_time,
        "setpoint_weight": options.setpoint_weight,
        "derivative_setpoint_weight": options.derivative_setpoint_weight,
        "output_limits": limits,
        "antiwindup": options.antiwindup,
        "tracking_time": tracking,
        "integral_method": options.integral_method if method is None else method,
        "derivative_method": options.derivative_method if method is None else method,
        "form": form,
    }
    direct = {"sample_time": "sample_time", "form": "form"}

    def name(field):
        if method is not None and field.endswith("_method"):
            return "method"
        return direct.get(field, f"options.{field}")

    _check(fields, name)
    converted = {k: float(v) if isinstance(v, (int, float, np.integer, np.floating)) else v for k, v in fields.items()}
    converted["output_limits"] = tuple(float(v) for v in limits)
    return DiscretePID(**converted)
