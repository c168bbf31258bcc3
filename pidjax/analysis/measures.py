"""Performance indices and step-response measures from sampled responses."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

INDEX_NAMES = ("mse", "iae", "ise", "itae", "itse")
"""The five indices as fields and keys: lower case (``Indices.itae``,
``Tuning.indices["itae"]``). An index named as a choice or a label is upper
case, as the paper writes it (``Tuning.index == "ITAE"``, the tables'
columns); the drivers accept either case."""
CONVENTIONS = ("integral", "sampled", "paper")
# The conventions computed from the samples alone.
SAMPLE_CONVENTIONS = ("sampled", "paper")

# Every index of an unstable or diverging loop, and the cap on every other.
UNSTABLE_PENALTY = 1e10


class Indices(NamedTuple):
    """The paper's five performance indices of the unit setpoint step (or,
    with ``response="load"``, of the unit load step, whose error is ``-y``).

    Convention ``"paper"`` (Table 2): plain sums over the samples
    ``e_k = 1 - y(k dt)``, k = 0 ... N - 1: ``ISE = sum e^2``, ``IAE = sum |e|``,
    ``ITAE = sum t |e|``, ``ITSE = sum t e^2``, ``MSE = ISE / N``.
    Convention ``"integral"`` (the default): the integrals of the continuous
    error over [0, T], ``T`` the last sample time, whatever the sample time:
    exact for the rational delay models and integrated over the dead-time
    kernel's internal steps (see the documentation's discretisation notes),
    ``MSE = ISE / T``.
    Convention ``"sampled"``: the trapezoidal rule on the samples, as a user
    of sampled data would compute the integrals, ``MSE = ISE / T``.

    An unstable or diverging loop gets :data:`UNSTABLE_PENALTY` in every index
    and ``stable = False``; no value exceeds the penalty.
    """

    mse: jnp.ndarray
    iae: jnp.ndarray
    ise: jnp.ndarray
    itae: jnp.ndarray
    itse: jnp.ndarray
    stable: jnp.ndarray


def indices_from_sums(sums, first_error, last_error, n_samples, dt, convention, ok, horizon=None) -> Indices:
    """The indices of one response from its running sums: sums of the
    samples for ``"paper"`` and ``"sampled"``, integrals for ``"integral"``
    (over ``horizon``, by default that of the samples)."""
    if convention == "paper":
        ise, iae, itae, itse = sums.ise, sums.iae, sums.itae, sums.itse
        mse = ise / n_samples
    elif convention == "integral":
        ise, iae, itae, itse = sums.ise, sums.iae, sums.itae, sums.itse
        mse = ise / ((n_samples - 1) * dt if horizon is None else horizon)
    else:
        t_last = (n_samples - 1) * dt
        ise = dt * (sums.ise - 0.5 * (first_error**2 + last_error**2))
        iae = dt * (sums.iae - 0.5 * (jnp.abs(first_error) + jnp.abs(last_error)))
        itae = dt * (sums.itae - 0.5 * t_last * jnp.abs(last_error))
        itse = dt * (sums.itse - 0.5 * t_last * last_error**2)
        mse = ise / t_last

    def guard(value):
        # The trapezoid's end corrections can leave a few 1e-16 below zero
        # where the error vanishes after the first samples: every index is
        # non-negative by definition.
        return jnp.where(ok, jnp.clip(value, 0.0, UNSTABLE_PENALTY), UNSTABLE_PENALTY)

    return Indices(guard(mse), guard(iae), guard(ise), guard(itae), guard(itse), ok)


def indices_from_response(time, error, ok, convention) -> Indices:
    """The five indices of sampled errors ``error[..., k]`` at ``time[k]``
    (a :class:`pidjax.Trajectory`'s) in a convention of samples,
    ``"paper"`` or ``"sampled"``, as :func:`pidjax.evaluate` gives them;
    ``ok`` False takes the penalty. The ``"integral"`` convention needs the
    continuous response: :func:`pidjax.evaluate`."""
    if convention not in SAMPLE_CONVENTIONS:
        raise ValueError(
            f"convention must be one of {', '.join(map(repr, SAMPLE_CONVENTIONS))} for sampled errors; got "
            f"{convention!r} (the integrals of the continuous response come from pidjax.evaluate)"
        )
    error = jnp.asarray(error)
    time = jnp.asarray(time, error.dtype)
    square, absolute = error * error, jnp.abs(error)
    sums = _Sums(square.sum(-1), absolute.sum(-1), (time * absolute).sum(-1), (time * square).sum(-1))
    dt = time[1] - time[0]
    return indices_from_sums(sums, error[..., 0], error[..., -1], time.shape[0], dt, convention, ok)


class _Sums(NamedTuple):
    ise: jnp.ndarray
    iae: jnp.ndarray
    itae: jnp.ndarray
    itse: jnp.ndarray


class StepMetrics(NamedTuple):
    """Standard measures of the unit setpoint step response.

    Definitions follow python-control's ``step_info`` on the samples:
    rise time from the first sample at or above ``rise_limits[0]`` of the final
    value to the first at or above ``rise_limits[1]`` (0-95 % by default, as in
    the paper; ``rise_time_10_90`` always uses 10-90 %); settling time is the
    first sample after the last one outside the band ``|y / y_final - 1| >=
    settling_band`` (5 % by default, as in the paper); overshoot is
    ``100 (max y - y_final) / y_final`` when positive; peak time is where
    ``|y|`` is largest. ``final_value`` is the closed loop's DC gain (1 with
    integral action), ``steady_state_error = 1 - final_value``.

    A response that never rises or never settles within the horizon reports
    the horizon as its time and ``has_risen`` / ``has_settled = False``.
    """

    overshoot_percent: jnp.ndarray
    settling_time: jnp.ndarray
    rise_time: jnp.ndarray
    rise_time_10_90: jnp.ndarray
    peak_time: jnp.ndarray
    peak_value: jnp.ndarray
    steady_state_error: jnp.ndarray
    final_value: jnp.ndarray
    has_risen: jnp.ndarray
    has_settled: jnp.ndarray
    stable: jnp.ndarray


def _first_index(condition):
    """Index of the first True along the last axis, and whether there is one."""
    return jnp.argmax(condition, axis=-1), jnp.any(condition, axis=-1)


def step_metrics_from_response(
    time, output, final_value, *, settling_band=0.05, rise_limits=(0.0, 0.95), stable=True
) -> StepMetrics:
    """Step measures of sampled responses ``output[..., k]`` at ``time[k]``."""
    output = jnp.asarray(output)
    time = jnp.asarray(time, output.dtype)
    final_value = jnp.asarray(final_value, output.dtype)
    horizon = time[-1]
    sign = jnp.where(final_value < 0, -1.0, 1.0)[..., None]
    final = final_value[..., None]
    safe_final = jnp.where(final == 0, 1.0, final)

    def rise(limits):
        lower, has_lower = _first_index(sign * (output - limits[0] * final) >= 0)
        upper, has_upper = _first_index(sign * (output - limits[1] * final) >= 0)
        risen = has_lower & has_upper
        return jnp.where(risen, time[upper] - time[lower], horizon), risen

    rise_time, has_risen = rise(rise_limits)
    rise_time_10_90, _ = rise((0.1, 0.9))

    outside = jnp.abs(output / safe_final - 1.0) >= settling_band
    n = output.shape[-1]
    reversed_first, any_outside = _first_index(outside[..., ::-1])
    settled_index = jnp.where(any_outside, n - reversed_first, 0)
    has_settled = settled_index < n
    settling_time = jnp.where(has_settled, time[jnp.minimum(settled_index, n - 1)], horizon)

    excess = jnp.max(sign * output, axis=-1) - jnp.abs(final_value)
    overshoot = jnp.where(excess > 0, 100.0 * excess / jnp.abs(safe_final[..., 0]), 0.0)
    peak_index = jnp.argmax(jnp.abs(output), axis=-1)
    peak_value = jnp.take_along_axis(jnp.abs(output), peak_index[..., None], axis=-1)[..., 0]
    stable = jnp.broadcast_to(jnp.asarray(stable), final_value.shape)
    return StepMetrics(
        overshoot_percent=overshoot,
        settling_time=settling_time,
        rise_time=rise_time,
        rise_time_10_90=rise_time_10_90,
        peak_time=time[peak_index],
        peak_value=peak_value,
        steady_state_error=1.0 - final_value,
        final_value=final_value,
        has_risen=has_risen,
        has_settled=has_settled & stable,
        stable=stable,
    )
