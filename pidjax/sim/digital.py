"""The sampled-data kernel: actuator limits, a controller's sample time.
The PID runs as a sampled-data controller with zero-order hold, at the
internal step or, with a sample time, every ``controller_steps`` internal
steps, holding its output between (its integral and filtered derivative
discretised by the options' methods, by default a forward-Euler integral
and a backward-difference derivative, with anti-windup); the plant and the
delay, exact or rational, are integrated exactly between steps.

A plant with a direct term ``D`` (``cfg.direct``) passes the held input
straight to the output, ``y = C x + D v``: the controller reads the output
as the plant gives it from the step's start on (its right limit), which
holds the input that arrives there. Where that is the controller's own
output (no delay: a rational delay model, or ``L = 0``), the sampled loop
is algebraic, ``w = A - g sat(w)`` with ``g = D (Kp + Kd / (filter_time +
h))``, and has a unique solution while ``1 + g > 0``: ``u = clip(A / (1 +
g))``; else the loop is ill posed and flagged as diverged (its verdict is
otherwise the continuous loop's, see ``pidjax.analysis.evaluation``). The
output jumps where the input changes inside a step, so the integrals take
the step's two parts separately."""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax.numpy as jnp
from jax import lax

from pidjax.models.controller import INTEGRAL_NOW, default_tracking_time, derivative_form
from pidjax.sim.linalg import dense_expm, dot, matvec
from pidjax.sim.loop import (
    DIVERGENCE_BOUND,
    LoopConfig,
    LoopResult,
    Sums,
    _bounded,
    _column,
    _fractional_delay,
    _lifted,
    _map,
    _options,
    _output_integrals,
    _read,
    _result,
    _sample_loop,
    delayed_plant,
    setpoint_level,
)
from pidjax.sim.quadrature import (
    absolute_integrals,
    squared_integrals,
)
from pidjax.sim.rational import transition_verdict


class _DigitalCarry(NamedTuple):
    state: jnp.ndarray
    buffer: jnp.ndarray  # (buffer_length, batch) past control values
    step: jnp.ndarray
    integral: jnp.ndarray
    derivative: jnp.ndarray
    previous_error_c: jnp.ndarray
    diverged: jnp.ndarray
    sums: tuple = ()  # with integrals: running ISE, IAE, ITAE, ITSE (batch,) each


def _zoh(a, b, tau):
    """``(exp(A tau), integral_0^tau exp(A s) ds B)`` for a single input."""
    n = a.shape[0]
    z = jnp.zeros((n + 1, n + 1), a.dtype)
    z = z.at[:n, :n].set(a * tau).at[:n, n].set(b * tau)
    e = dense_expm(z)
    return e[:n, :n], e[:n, n]


def _digital_plant(p, cfg: LoopConfig, h):
    """One member's plant and delay over an internal step with the input held:
    the transition, the old and new inputs' maps (the input changes a
    fraction of a step into it, where the delay is not a whole number of
    steps), the output row, the whole steps of the delay and, with the
    integrals, the rows of ``int y`` and ``int s y``."""
    a_p, b_p, c_p, d_p = delayed_plant(p, cfg.delay_model, cfg.pade_order)
    if cfg.delay_model == "exact":
        ratio = _fractional_delay(p.delay, h, a_p.dtype)
    else:
        ratio = jnp.zeros((), a_p.dtype)
    whole = jnp.floor(ratio)
    fraction = ratio - whole
    phi, _ = _zoh(a_p, b_p, h)
    phi_first, gamma_first = _zoh(a_p, b_p, fraction * h)
    phi_second, gamma_second = _zoh(a_p, b_p, (1.0 - fraction) * h)
    rows = None
    if cfg.integrals and cfg.direct:
        # int y and int s y of each part of the step, in (x at its start, its
        # input): the output jumps between them.
        rows = (
            jnp.stack(_output_integrals(a_p, b_p, c_p, fraction * h)),
            jnp.stack(_output_integrals(a_p, b_p, c_p, (1.0 - fraction) * h)),
        )
    elif cfg.integrals:
        # int y and int s y over a step in (x0, v_old, v_new - v_old):
        # the input is v_old throughout, plus the change from fraction h on.
        whole_first, whole_moment = _output_integrals(a_p, b_p, c_p, h)
        tau = (1.0 - fraction) * h
        late_first, late_moment = _output_integrals(a_p, b_p, c_p, tau)
        late = jnp.stack([late_first[-1], fraction * h * late_first[-1] + late_moment[-1]])
        rows = (jnp.stack([whole_first, whole_moment]), late)
    direct = None
    if cfg.direct:
        direct = _DirectTerm(d_p, fraction, phi_first, gamma_first)
    return phi, phi_second @ gamma_first, gamma_second, c_p, whole.astype(jnp.int32), rows, direct


class _DirectTerm(NamedTuple):
    """What a plant's direct term adds to one member's step: ``D`` (times
    the delay approximant's), where in the step the input changes, and the
    step's first part (to the change), whose end state the integrals need."""

    d: jnp.ndarray
    fraction: jnp.ndarray
    phi_first: jnp.ndarray
    gamma_first: jnp.ndarray


def simulate_digital(gains, plant, opts, cfg: LoopConfig) -> LoopResult:
    """Sampled-data PID (actuator limits, a sample time), plant and delay exact between steps."""
    batch = gains.shape[0]
    h = cfg.dt / cfg.substeps
    every = cfg.controller_steps
    ts = cfg.controller_period
    level = setpoint_level(cfg)

    phi, gamma_old, gamma_new, c_p, whole, rows, direct = _map(partial(_digital_plant, cfg=cfg, h=h), plant)
    dtype = gains.dtype
    kp, ki, kd = gains[:, 0], gains[:, 1], gains[:, 2]
    b, c = _options(opts, dtype)
    tf = jnp.asarray(opts["filter_time"], dtype) if cfg.has_filter else jnp.zeros((), dtype)
    decay, slope_gain = derivative_form(cfg.derivative_method, kd, tf, ts)
    now = INTEGRAL_NOW[cfg.integral_method]
    # The integral's gain on the error just sampled.
    integral_now = now * ts * ki
    # A sampled controller without actuator limits is linear.
    limited = "u_min" in opts
    u_min = jnp.asarray(opts["u_min"], dtype) if limited else None
    u_max = jnp.asarray(opts["u_max"], dtype) if limited else None

    def saturated(u):
        return jnp.clip(u, u_min, u_max) if limited else u

    if "tracking_time" in opts:
        tracking = jnp.asarray(opts["tracking_time"], dtype)
    else:
        tracking = default_tracking_time(kp, ki, kd, ts)
    nb = cfg.buffer_length
    ill_posed = jnp.zeros(batch, bool)
    if cfg.direct:
        # The input the plant holds from a step's start arrived ceil(ratio)
        # steps earlier; none (the controller's own output): algebraic.
        ahead = whole + (direct.fraction > 0)
        algebraic = ahead == 0
        instant = kp + integral_now + slope_gain if now else kp + slope_gain
        loop_gain = jnp.where(algebraic, instant * direct.d, 0.0)
        ill_posed = ~(1.0 + loop_gain > 0)
        solve_scale = 1.0 / jnp.where(ill_posed, 1.0, 1.0 + loop_gain)

        def direct_control(carry: _DigitalCarry, held_u):
            """The output read at the step's start and the controller's output,
            the algebraic loop solved where the plant passes that output on
            (at a sample; between samples it passes the held one, ``held_u``)."""
            held = jnp.where(algebraic, 1.0 - level, _read(carry.buffer, (carry.step - ahead) % nb))
            y_known = dot(c_p, carry.state) + direct.d * held
            drive = kp * b * level + carry.integral + decay * carry.derivative
            if now:
                drive = drive + integral_now * level
            drive = drive + slope_gain * (c * level - carry.previous_error_c) - instant * y_known
            linear = drive * solve_scale
            u = saturated(linear)
            if held_u is not None:
                u = jnp.where(carry.step % every == 0, u, held_u)
            y = y_known + jnp.where(algebraic, direct.d * u, 0.0)
            # Unsaturated, the controller's output is the solution itself (so
            # that clamping sees no limit); saturated, the drive the limit leaves.
            return y, u, jnp.where(linear == u, linear, drive - loop_gain * u)

    def integrated(carry, error, u, unsaturated, integral_used):
        """The integral's state for the next sample, with the anti-windup."""
        later = integral_used + (1.0 - now) * ts * ki * error
        if cfg.antiwindup == "clamping":
            pushing = (u != unsaturated) & (jnp.sign(ki * error) == jnp.sign(unsaturated - u))
            return jnp.where(pushing, carry.integral, later)
        return later + ts * (u - unsaturated) / tracking

    def fine_step(carry: _DigitalCarry):
        k = carry.step
        # Between samples the controller holds its output (the load aside).
        held_u = _read(carry.buffer, (k - 1) % nb) - (1.0 - level) if every > 1 else None
        if cfg.direct:
            y, u, unsaturated = direct_control(carry, held_u)
            y, out_of_bounds = _bounded(y)
        else:
            y, out_of_bounds = _bounded(dot(c_p, carry.state))
        diverged = carry.diverged | out_of_bounds
        error = level - y
        error_c = c * level - y
        derivative = decay * carry.derivative + slope_gain * (error_c - carry.previous_error_c)
        integral_used = carry.integral + integral_now * error if now else carry.integral
        if not cfg.direct:
            unsaturated = kp * (b * level - y) + integral_used + derivative
            u = saturated(unsaturated)
            if held_u is not None:
                u = jnp.where(k % every == 0, u, held_u)
        integral = integrated(carry, error, u, unsaturated, integral_used)
        if held_u is not None:
            sample = k % every == 0
            integral = jnp.where(sample, integral, carry.integral)
            derivative = jnp.where(sample, derivative, carry.derivative)
            error_c = jnp.where(sample, error_c, carry.previous_error_c)
        # The load adds to the actuator's output, after its limits.
        buffer = lax.dynamic_update_index_in_dim(carry.buffer, u + (1.0 - level), k % nb, 0)
        v_old = _read(buffer, (k - whole - 1) % nb)
        v_new = _read(buffer, (k - whole) % nb)
        advanced = matvec(phi, carry.state) + _column(gamma_old) * v_old + _column(gamma_new) * v_new
        state = jnp.where(diverged, carry.state, advanced)
        sums = carry.sums
        if cfg.integrals:
            # The last sample's steps run past the horizon: not integrated.
            inside = k < (cfg.n_samples - 1) * cfg.substeps
            inputs = (v_old, v_new)
            if cfg.direct:
                step_sums = _direct_step_sums(rows, direct, carry.state, state, inputs, c_p, level, k, h)
            else:
                step_sums = _digital_step_sums(rows, carry.state, state, inputs, c_p, level, k, h)
            sums = tuple(s + jnp.where(inside, v, 0.0) for s, v in zip(sums, step_sums, strict=True))
        return _DigitalCarry(state, buffer, k + 1, integral, derivative, error_c, diverged, sums), (y, u)

    zero = jnp.zeros(batch, dtype)
    init = _DigitalCarry(
        jnp.zeros((phi.shape[0], batch), dtype),
        jnp.zeros((nb, batch), dtype),
        jnp.zeros((), jnp.int32),
        zero,
        zero,
        zero,
        ill_posed,
        (zero, zero, zero, zero) if cfg.integrals else (),
    )
    final, sums, output, control, errors = _sample_loop(fine_step, init, batch, dtype, cfg)
    if cfg.integrals:
        sums = Sums(*final.sums)
    return _result(sums, errors[0], errors[-1], final.diverged, output, control, cfg)


def _digital_step_sums(rows, state, next_state, inputs, c_p, level, k, h):
    """ISE, IAE, ITAE and ITSE over one step of the sampled-data kernel: the
    plant is exact under the held inputs, so ``int e`` and ``int s e`` are
    exact, the rest from those (see ``pidjax.sim.quadrature``)."""
    (whole, late), (v_old, v_new) = rows, inputs
    n = state.shape[0]
    change = v_new - v_old

    def output_integral(i, scale):
        return (
            sum(_lifted(whole[i], 1)[j] * state[j] for j in range(n))
            + _lifted(whole[i], 1)[n] * v_old
            + late[i] * change
            - level * scale
        )

    # e = level - y: int e = level h - int y, int s e = level h^2 / 2 - int s y.
    integral = -output_integral(0, h)
    moment = -output_integral(1, 0.5 * h * h)
    e0 = level - jnp.clip(dot(c_p, state), -DIVERGENCE_BOUND, DIVERGENCE_BOUND)
    e1 = level - jnp.clip(dot(c_p, next_state), -DIVERGENCE_BOUND, DIVERGENCE_BOUND)
    start = k.astype(e0.dtype) * h
    iae, itae = absolute_integrals(e0, e1, integral, moment, start, h)
    ise, itse = squared_integrals(e0, e1, integral, moment, start, h)
    return ise, iae, itae, itse


def _direct_step_sums(rows, direct, state, next_state, inputs, c_p, level, k, h):
    """:func:`_digital_step_sums` for a plant with a direct term: the output
    ``C x + D v`` jumps where the input changes, a fraction of the step into
    it, so each part of the step (the first empty where the change is at its
    start) is integrated on its own, from its one-sided limits."""
    (first_rows, second_rows), (v_old, v_new) = rows, inputs
    middle = matvec(direct.phi_first, state) + _column(direct.gamma_first) * v_old
    first = direct.fraction * h
    start = k.astype(state.dtype) * h
    sums_first = _part_sums(first_rows, direct.d, state, middle, v_old, c_p, level, start, first)
    sums_second = _part_sums(second_rows, direct.d, middle, next_state, v_new, c_p, level, start + first, h - first)
    return tuple(a + b for a, b in zip(sums_first, sums_second, strict=True))


def _part_sums(rows, d, begin, end, v, c_p, level, start, length):
    """ISE, IAE, ITAE and ITSE over a part of a step of ``length`` under the
    held input ``v``, from ``begin`` to ``end``: ``rows`` those of ``int y``
    and ``int s y`` of ``C x`` in ``(begin, v)``, the direct term adding ``D
    v`` times the length and half its square. An empty part is read over a
    unit length, its sums dropped."""
    n = begin.shape[0]

    def output_integral(i, power):
        lifted = _lifted(rows[i], 1)
        return sum(lifted[j] * begin[j] for j in range(n)) + lifted[n] * v + d * v * length**power / power

    integral = level * length - output_integral(0, 1)
    moment = 0.5 * level * length * length - output_integral(1, 2)
    e0 = level - jnp.clip(dot(c_p, begin) + d * v, -DIVERGENCE_BOUND, DIVERGENCE_BOUND)
    e1 = level - jnp.clip(dot(c_p, end) + d * v, -DIVERGENCE_BOUND, DIVERGENCE_BOUND)
    empty = length <= 0
    span = jnp.where(empty, 1.0, length)
    iae, itae = absolute_integrals(e0, e1, integral, moment, start, span)
    ise, itse = squared_integrals(e0, e1, integral, moment, start, span)
    return tuple(jnp.where(empty, 0.0, value) for value in (ise, iae, itae, itse))


class SampledPlant(NamedTuple):
    """One member's plant and delay seen from a sampled controller: over a
    sample time ``ts`` the plant holds ``u_(k-whole-1)`` (through
    ``gamma_old``) and then ``u_(k-whole)`` (``gamma_new``), the change a
    ``fraction`` of the sample into it."""

    phi: jnp.ndarray
    gamma_old: jnp.ndarray
    gamma_new: jnp.ndarray
    c: jnp.ndarray
    d: jnp.ndarray
    whole: jnp.ndarray
    fraction: jnp.ndarray
    ts: float


def sampled_plant(plant, cfg: LoopConfig) -> SampledPlant:
    """:class:`SampledPlant` of one member at the controller's sample time."""
    ts = cfg.controller_period
    a_p, b_p, c_p, d_p = delayed_plant(plant, cfg.delay_model, cfg.pade_order)
    dtype = a_p.dtype
    if cfg.delay_model == "exact":
        ratio = _fractional_delay(plant.delay, ts, dtype)
    else:
        ratio = jnp.zeros((), dtype)
    whole = jnp.floor(ratio)
    fraction = ratio - whole
    phi, _ = _zoh(a_p, b_p, ts)
    _, gamma_first = _zoh(a_p, b_p, fraction * ts)
    phi_second, gamma_second = _zoh(a_p, b_p, (1.0 - fraction) * ts)
    return SampledPlant(phi, phi_second @ gamma_first, gamma_second, c_p, d_p, whole, fraction, ts)


def sampled_stable(gains, plant, opts, cfg: LoopConfig):
    """The verdict of one member's linear loop with a sampled controller
    (actuator limits ignored): whether the modes of its transition over one
    sample time decay, the state the plant's, the past outputs still on
    their way through the dead time, and the controller's integral,
    derivative and last error (see ``pidjax.sim.rational.transition_verdict``).

    With the delay ``(m + f) Ts``, the plant holds ``u_(k-m-1)`` for the
    first ``f Ts`` of a sample and ``u_(k-m)`` after it; the output it reads
    at the sample's start holds the first (the second for ``f = 0``, which
    for ``m = 0`` is the controller's own output: the algebraic loop)."""
    sp = sampled_plant(plant, cfg)
    phi, gamma_old, gamma_new, c_p, d_p, whole, fraction, ts = sp
    dtype = phi.dtype
    n = phi.shape[0]
    # Past outputs u_(k-1) ... u_(k-slots): enough for the largest delay.
    slots = cfg.buffer_length // cfg.controller_steps + 2
    size = n + slots + 3
    kp, ki, kd = gains[0], gains[1], gains[2]
    tf = jnp.asarray(opts["filter_time"], dtype) if cfg.has_filter else jnp.zeros((), dtype)
    decay, slope = derivative_form(cfg.derivative_method, kd, tf, ts)
    instant = kp + INTEGRAL_NOW[cfg.integral_method] * ts * ki + slope
    eye = jnp.eye(size, dtype=dtype)
    state_row = jnp.zeros(size, dtype).at[:n].set(c_p)
    integral_at, derivative_at, error_at = n + slots, n + slots + 1, n + slots + 2

    def past(j):
        """The row of ``u_(k-1-j)``."""
        return jnp.where(jnp.arange(size) == n + j, 1.0, 0.0).astype(dtype)

    m = whole.astype(jnp.int32)
    algebraic = (m == 0) & (fraction == 0)
    known = eye[integral_at] + decay * eye[derivative_at] - slope * eye[error_at]
    old = past(m)
    # Read at the sample's start: the older input behind a fraction of a step.
    read = jnp.where(fraction > 0, old, past(jnp.maximum(m - 1, 0)))
    direct_u = (known - instant * state_row) / (1.0 + instant * d_p)
    delayed_u = known - instant * (state_row + d_p * read)
    u_row = jnp.where(algebraic, direct_u, delayed_u)
    y_row = jnp.where(algebraic, state_row + d_p * u_row, state_row + d_p * read)
    new = jnp.where(m == 0, u_row, past(jnp.maximum(m - 1, 0)))
    plant_rows = jnp.zeros((n, size), dtype).at[:, :n].set(phi)
    plant_rows = plant_rows + gamma_old[:, None] * old[None] + gamma_new[:, None] * new[None]
    shifted = jnp.concatenate([u_row[None], eye[n : n + slots - 1]])
    controller_rows = jnp.stack(
        [
            eye[integral_at] - ts * ki * y_row,
            decay * eye[derivative_at] - slope * eye[error_at] - slope * y_row,
            -y_row,
        ]
    )
    transition = jnp.concatenate([plant_rows, shifted, controller_rows])
    well_posed = ~algebraic | (1.0 + instant * d_p > 0)
    finite = jnp.all(jnp.isfinite(transition))
    transition = jnp.where(finite, transition, 0.0)
    return transition_verdict(transition, 0, jnp.stack([y_row, u_row])) & well_posed & finite
