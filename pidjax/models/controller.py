"""The PID controller structure shared by every simulation path.

Gains are always an array ``(..., 3)`` in the order (Kp, Ki, Kd). Everything
else about the controller lives in :class:`PIDOptions`: its numeric fields may
be traced and batched, while whether a derivative filter or actuator limits
exist at all is structural (it changes the state dimension or the simulation
path) and is decided from Python values.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax.typing import ArrayLike

ANTIWINDUP_MODES = ("clamping", "back-calculation")
# How a sampled controller's integral and filtered derivative map s to z
# (MATLAB's IFormula and DFormula; Tustin is the trapezoidal rule).
DISCRETE_METHODS = ("forward", "backward", "tustin")
# The share of a sample's integral increment ``Ts Ki e_k`` that its own
# output already holds: none (forward), all (backward), half (Tustin).
INTEGRAL_NOW = {"forward": 0.0, "backward": 1.0, "tustin": 0.5}
"""How a sampled controller's integral and filtered derivative map ``s``
to ``z``: forward Euler ``s = (z - 1) / Ts``, backward Euler ``s = (z - 1)
/ (Ts z)``, Tustin ``s = 2 (z - 1) / (Ts (z + 1))``."""


class PIDOptions(NamedTuple):
    """Structure of the PID around the gains (Kp, Ki, Kd).

    ``u = Kp (b r - y) + Ki integral(r - y) + Kd d/dt (c r - y)``, the
    derivative optionally filtered as ``Kd s / (filter_time s + 1)``.

    Attributes:
        filter_time: time constant of the derivative filter; ``None`` (the
            paper's ideal derivative) for none.
        setpoint_weight: ``b``, weight of the setpoint in the proportional term.
        derivative_setpoint_weight: ``c``, weight of the setpoint in the
            derivative term; 1 (the paper's) makes the setpoint step kick the
            derivative.
        output_limits: ``None`` or ``(u_min, u_max)`` actuator limits. With
            limits the PID runs as a sampled-data controller at the internal
            step (zero-order hold), or at ``sample_time``; see the
            documentation's discretisation notes.
        antiwindup: ``"clamping"`` (conditional integration) or
            ``"back-calculation"``; only used with ``output_limits``.
        tracking_time: back-calculation time constant ``Tt``; ``None`` takes
            ``sqrt(Ti Td)`` (``Ti`` when there is no derivative).
        sample_time: ``None`` (a continuous controller) or the controller's
            sample time ``Ts`` (s, a Python number): the PID then runs as a
            discrete controller, sampling the output and holding its own
            output for ``Ts`` (zero-order hold, no computation delay), on
            the continuous plant with its dead time; see
            :func:`pidjax.discretize` for its difference equations.
        integral_method, derivative_method: how the sampled controller's
            integral and filtered derivative map ``s`` to ``z``:
            ``"forward"`` (``s = (z - 1) / Ts``), ``"backward"`` (``s = (z -
            1) / (Ts z)``) or ``"tustin"`` (``s = 2 (z - 1) / (Ts (z +
            1))``). The derivative's forward and Tustin forms need a filter
            (``filter_time > Ts / 2`` for the forward one, else the
            controller itself is unstable). With actuator limits and no
            sample time they apply at the internal step. The defaults
            (forward integral, backward derivative) are the sampled-data
            controller of the actuator limits.
    """

    filter_time: ArrayLike | None = None
    setpoint_weight: ArrayLike = 1.0
    derivative_setpoint_weight: ArrayLike = 1.0
    output_limits: tuple[ArrayLike, ArrayLike] | None = None
    antiwindup: str = "clamping"
    tracking_time: ArrayLike | None = None
    sample_time: float | None = None
    integral_method: str = "forward"
    derivative_method: str = "backward"

    @property
    def has_filter(self) -> bool:
        return self.filter_time is not None

    @property
    def has_limits(self) -> bool:
        return self.output_limits is not None

    @property
    def sampled(self) -> bool:
        """A discrete controller with a sample time of its own."""
        return self.sample_time is not None


def derivative_form(method, kd, tf, ts):
    """``(decay, gain)`` of the sampled filtered derivative ``D_k = decay
    D_(k-1) + gain (e_k - e_(k-1))`` of ``Kd s / (tf s + 1)`` under ``method``
    (``"backward"``, ``"tustin"`` or ``"forward"``) at the sample time ``ts``."""
    if method == "backward":
        return tf / (tf + ts), kd / (tf + ts)
    if method == "tustin":
        return (2.0 * tf - ts) / (2.0 * tf + ts), 2.0 * kd / (2.0 * tf + ts)
    return 1.0 - ts / tf, kd / tf


def default_tracking_time(kp, ki, kd, ts):
    """Back-calculation's ``Tt`` where the options give none: ``sqrt(Kd /
    Ki)`` with derivative action, ``Kp / Ki`` without, 1 without integral
    action; at least the controller's step ``ts``. Numbers or arrays."""
    safe_ki = jnp.where(ki > 0, ki, 1.0)
    tracking = jnp.where(
        (kd > 0) & (ki > 0), jnp.sqrt(jnp.abs(kd) / safe_ki), jnp.where(ki > 0, jnp.abs(kp) / safe_ki, 1.0)
    )
    return jnp.maximum(tracking, ts)
