"""Closed-loop step responses of one controller on one plant.

Three discretisations. The per-controller set-up (closed-loop matrices) is
written for one controller and vmapped; the time loops run batch-last over the
whole flat batch (see ``pidjax.sim.linalg`` for why):

* ``rational``: no actuator limits and a rational delay model (or no delay).
  The closed loop is a linear system driven by a constant setpoint, so its
  exact discretisation ``xi[k+1] = E xi[k] + g`` at the sample time reproduces
  the continuous response at every sample.
* ``dead_time``: no actuator limits and a true dead time. The plant and the
  controller's integrator (and derivative filter) are integrated exactly over
  an internal step ``h = dt / substeps``; only the delayed controller signal is
  interpolated, linearly, from a buffer of the past signals it is formed from
  (output, integrator, filter state). An ideal derivative is moved through
  the plant, so its impulses at the setpoint step and at every multiple of the
  delay are represented exactly as jumps of the output; the buffer keeps both
  one-sided limits of the output at every internal node so that those jumps
  are not smeared when the delay is a whole number of steps. The
  scan advances a block of internal steps at a time, no longer than the
  shortest delay, so a block's delayed inputs all come from earlier blocks.
  The integrals, where the delays are whole numbers of steps, take the
  cubic Hermite of the delayed signal; where no grid of the batch divides
  every delay, each member runs on a grid of its own, ``h = L / n``
  (``LoopConfig.grid``).
* ``digital``: actuator limits. The PID runs as a sampled-data controller at
  the internal step with zero-order hold (backward-difference derivative,
  forward-Euler integral with anti-windup); the plant and the delay, exact or
  rational, are integrated exactly between steps.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from pidjax.models.delay import approximant
from pidjax.sim.linalg import batch_last, dense_expm, dot, expm, matmul, matvec, solve
from pidjax.sim.quadrature import (
    absolute_integrals,
    binary_power,
    product,
    quadratic_form,
    repeated,
    squared_integrals,
    step_integrals,
)

# |y| beyond this (the setpoint is 1) counts as divergence, and the indices
# take the penalty; the state then freezes (rational and digital kernels), or
# the output stays within the bound and the other states within STATE_BOUND
# (dead-time kernel), so that nothing overflows.
DIVERGENCE_BOUND = 1e6
STATE_BOUND = 1e12


class LoopConfig(NamedTuple):
    """Static configuration of one simulation: everything that fixes a shape."""

    path: str  # "rational", "dead_time" or "digital"
    delay_model: str
    pade_order: int
    dt: float
    n_samples: int
    substeps: int
    buffer_length: int
    block: int  # internal steps per scan step of the dead-time kernel
    aligned: bool  # every delay a whole number of internal steps
    common_steps: int | None  # that number, when the whole batch shares one (scalar) delay
    slots: int  # blocks in that shared delay when it is a whole number of them, else 0
    has_filter: bool
    antiwindup: str
    with_trajectory: bool
    load: bool = False  # the response to a unit load step at the plant input, r = 0
    # The indices as exact integrals of the continuous error (see pidjax.sim.quadrature),
    # or as sums of the samples (the "sampled" and "paper" conventions).
    integrals: bool = False
    # Rational kernel with integrals: (samples, steps per sample) of each
    # stretch of the horizon in turn, finer where the response is fast.
    phases: tuple = ()
    # Dead-time kernel with integrals: a last step of this fraction of one
    # after the ``n_samples - 1`` whole ones, for a grid that does not divide
    # the horizon (see ``pidjax.analysis.evaluation._delay_grid``).
    tail: float = 0.0
    # The configuration that gives the indices where it is not this one: the
    # delay's own grid, for a sample grid that the delay does not divide.
    index_grid: LoopConfig | None = None
    # Dead-time kernel with integrals, for delays that no grid shared by the
    # batch divides (traced, several unaligned, or an explicit substeps):
    # ``(least, dt, n_samples)``, each member on its own grid of
    # ``h = L / floor(L / least)`` (see :func:`member_grid`) over the
    # horizon ``(n_samples - 1) dt`` of the samples; the kernel then runs
    # ``self.n_samples`` steps, those of ``least`` over the horizon, and
    # integrates each member over its own whole steps and last part of one.
    grid: tuple = ()

    @property
    def horizon(self) -> float:
        """The time the indices integrate over."""
        if self.grid:
            return (self.grid[2] - 1) * self.grid[1]
        return (self.n_samples - 1 + self.tail) * self.dt


def setpoint_level(cfg: LoopConfig) -> float:
    """The setpoint after the step: 1 for the setpoint step, 0 for the
    load step, whose error is then ``-y``."""
    return 0.0 if cfg.load else 1.0


class Sums(NamedTuple):
    """Running sums over the samples, from which both conventions follow."""

    ise: jnp.ndarray
    iae: jnp.ndarray
    itae: jnp.ndarray
    itse: jnp.ndarray


class LoopResult(NamedTuple):
    sums: Sums
    first_error: jnp.ndarray
    last_error: jnp.ndarray
    diverged: jnp.ndarray
    output: jnp.ndarray | None  # (n_samples,) when with_trajectory
    control: jnp.ndarray | None
    stable: jnp.ndarray | None = None  # the kernel's own verdict, where it has one


def _options(opts, dtype):
    b = jnp.asarray(opts["setpoint_weight"], dtype)
    c = jnp.asarray(opts["derivative_setpoint_weight"], dtype)
    return b, c


def delayed_plant(plant, delay_model: str, pade_order: int):
    """(A, B, C) of plant times delay approximant, input at the approximant.

    A zero delay replaces the approximant by an unexcited dummy state and a
    unit feedthrough, so ``delay = 0`` is exact in every model.
    """
    a_g, b_g, c_g = plant.state_space()
    dtype = a_g.dtype
    if delay_model == "exact":
        apx_a, apx_b, apx_c, apx_d = -jnp.ones((1, 1)), jnp.zeros(1), jnp.zeros(1), 1.0
        zero_delay = jnp.asarray(True)
        delay = jnp.ones((), dtype)
    else:
        apx = approximant(delay_model, pade_order)
        apx_a, apx_b, apx_c, apx_d = apx.a, apx.b, apx.c, apx.d
        zero_delay = jnp.asarray(plant.delay) == 0
        delay = jnp.where(zero_delay, 1.0, jnp.asarray(plant.delay, dtype))
    n_d = jnp.shape(apx_a)[0]
    # The approximant's numpy arrays are cached, and JAX caches the constant
    # it makes of one: converted in the loop's dtype, not the first caller's.
    a_d = jnp.where(zero_delay, -jnp.eye(n_d, dtype=dtype), jnp.asarray(apx_a, dtype) / delay)
    b_d = jnp.where(zero_delay, 0.0, jnp.asarray(apx_b, dtype) / delay)
    c_d = jnp.where(zero_delay, 0.0, jnp.asarray(apx_c, dtype))
    d_d = jnp.where(zero_delay, 1.0, apx_d).astype(dtype)
    n_g = a_g.shape[0]
    a_p = jnp.block([[a_g, jnp.outer(b_g, c_d)], [jnp.zeros((n_d, n_g), dtype), a_d]])
    b_p = jnp.concatenate([b_g * d_d, b_d])
    c_p = jnp.concatenate([c_g, jnp.zeros(n_d, dtype)])
    return a_p, b_p, c_p


class ClosedLoop(NamedTuple):
    """Continuous closed loop ``xi' = F xi + f r``, ``y = cy xi``, ``u = ku xi + kr r``."""

    f_matrix: jnp.ndarray
    f_vector: jnp.ndarray
    cy: jnp.ndarray
    ku: jnp.ndarray
    kr: jnp.ndarray
    initial: jnp.ndarray  # xi(0+), after the derivative impulse of the step
    well_posed: jnp.ndarray  # 1 + Kd C B > 0 for an ideal derivative


def closed_loop(gains, a_p, b_p, c_p, opts, has_filter: bool, load: bool = False) -> ClosedLoop:
    """Closed loop of a PID and a strictly proper plant (A, B, C), for t > 0.

    With an ideal derivative the control law ``u = ... + Kd (c r' - C x')``
    contains ``C B u`` itself; solving for ``u`` divides by ``1 + Kd C B``, and
    the setpoint impulse ``Kd c delta(t)`` moves the state to
    ``B Kd c / (1 + Kd C B)`` at ``t = 0+``.

    With ``load`` the constant input is a unit step ``d`` added to the
    controller output at the plant input, with ``r = 0``: it drives the
    plant as ``B d`` (``B d / (1 + Kd C B)`` through an ideal derivative,
    which then also feeds ``-Kd C B d / (1 + Kd C B)`` into ``u``), the
    state starts at zero, and ``u`` is the controller's output without ``d``.
    """
    dtype = a_p.dtype
    kp, ki, kd = gains[0], gains[1], gains[2]
    b, c = _options(opts, dtype)
    n = a_p.shape[0]
    zero = jnp.zeros((), dtype)
    if has_filter:
        tf = jnp.asarray(opts["filter_time"], dtype)
        ku_x = -(kp + kd / tf) * c_p
        ku = jnp.concatenate([ku_x, jnp.stack([ki, -kd / tf])])
        kr = kp * b + kd * c / tf
        f_matrix = jnp.block(
            [
                [a_p + jnp.outer(b_p, ku_x), (b_p * ki)[:, None], (-b_p * kd / tf)[:, None]],
                [-c_p[None, :], jnp.zeros((1, 2), dtype)],
                [-c_p[None, :] / tf, jnp.zeros((1, 1), dtype), -jnp.ones((1, 1), dtype) / tf],
            ]
        )
        f_vector = jnp.concatenate([b_p * kr, jnp.stack([1.0 + zero, c / tf])])
        if load:
            f_vector, kr = jnp.concatenate([b_p, jnp.zeros(2, dtype)]), zero
        cy = jnp.concatenate([c_p, jnp.zeros(2, dtype)])
        initial = jnp.zeros(n + 2, dtype)
        well_posed = jnp.asarray(True)
    else:
        cb = c_p @ b_p
        den = 1.0 + kd * cb
        well_posed = den > 0
        den = jnp.where(jnp.abs(den) > 1e-12, den, 1e-12)
        ku_x = -(kp * c_p + kd * (c_p @ a_p)) / den
        ku = jnp.concatenate([ku_x, jnp.stack([ki / den])])
        kr = kp * b / den
        f_matrix = jnp.block(
            [
                [a_p + jnp.outer(b_p, ku_x), (b_p * ki / den)[:, None]],
                [-c_p[None, :], jnp.zeros((1, 1), dtype)],
            ]
        )
        f_vector = jnp.concatenate([b_p * kr, jnp.ones(1, dtype)])
        cy = jnp.concatenate([c_p, jnp.zeros(1, dtype)])
        initial = jnp.concatenate([b_p * kd * c / den, jnp.zeros(1, dtype)])
        if load:
            f_vector = jnp.concatenate([b_p / den, jnp.zeros(1, dtype)])
            kr, initial = -kd * cb / den, jnp.zeros(n + 1, dtype)
    return ClosedLoop(f_matrix, f_vector, cy, ku, kr, initial, well_posed)


def batch_axes(tree):
    """vmap axes of a flat batch: 0 for batched leaves, None for shared scalars."""
    return jax.tree_util.tree_map(lambda v: None if jnp.ndim(v) == 0 else 0, tree)


def _map(fn, *args):
    """``fn`` over the batch of ``args`` (vmapped where a leaf is batched).

    Returns leaves batch-last, or unbatched when no argument is batched, so a
    plant shared by the whole batch is set up once.
    """
    axes = batch_axes(args)
    if all(a is None for a in jax.tree_util.tree_leaves(axes, is_leaf=lambda a: a is None)):
        return fn(*args)
    out = jax.vmap(fn, in_axes=axes)(*args)
    return jax.tree_util.tree_map(batch_last, out)


def rational_closed_loop(gains, plant, opts, cfg: LoopConfig) -> ClosedLoop:
    """The closed loop of one controller with the configured rational delay model."""
    a_p, b_p, c_p = delayed_plant(plant, cfg.delay_model, cfg.pade_order)
    return closed_loop(gains, a_p, b_p, c_p, opts, cfg.has_filter, cfg.load)


def paired(first, second):
    """``first + i second``: two running sums that share their work as one
    array. XLA computes each array it writes, and each row of a stacked
    one, in a loop of its own that recomputes whatever it reads; IAE and
    ITAE share the split of ``|e|`` (measured: computed twice per step in a
    stack of the four sums), ISE and ITSE the square of the error."""
    return lax.complex(first, second)


def unpaired(squares, absolutes) -> Sums:
    """The four sums from ``paired(ise, itse)`` and ``paired(iae, itae)``."""
    return Sums(jnp.real(squares), jnp.real(absolutes), jnp.imag(absolutes), jnp.imag(squares))


def _accumulate(sums: Sums, error, time):
    abs_error = jnp.abs(error)
    square = error * error
    return Sums(
        sums.ise + square,
        sums.iae + abs_error,
        sums.itae + time * abs_error,
        sums.itse + time * square,
    )


def _zero_sums(batch, dtype):
    z = jnp.zeros((batch,), dtype)
    return Sums(z, z, z, z)


def _bounded(y):
    """Output clipped to the divergence bound, and whether it had to be.

    A NaN (only from absurd gains, whose loops are unstable) stays NaN in the
    running sums, which the penalty then replaces, and is zeroed where a
    trajectory is returned.
    """
    out_of_bounds = ~(jnp.abs(y) <= DIVERGENCE_BOUND)
    return jnp.clip(y, -DIVERGENCE_BOUND, DIVERGENCE_BOUND), out_of_bounds


def _result(sums, first_error, last_error, diverged, output, control, cfg, stable=None):
    """Assemble the result, batch first."""
    if cfg.with_trajectory:
        bound = DIVERGENCE_BOUND
        output = jnp.clip(jnp.nan_to_num(output.T), -bound, bound)
        control = jnp.clip(jnp.nan_to_num(control.T), -STATE_BOUND, STATE_BOUND)
    else:
        output = control = None
    return LoopResult(sums, first_error, last_error, diverged, output, control, stable)


def _sample_loop(fine_step, init, batch, dtype, cfg):
    """Run ``cfg.substeps`` fine steps per sample and accumulate the indices.

    ``fine_step(carry) -> (carry, (y, u))``; the sample is the output at the
    start of each sample interval.
    """

    def sample_step(carry, time):
        fine, sums = carry
        fine, (y, u) = fine_step(fine)
        if cfg.substeps > 1:
            fine = lax.fori_loop(0, cfg.substeps - 1, lambda _, c: fine_step(c)[0], fine)
        error = setpoint_level(cfg) - y
        outputs = (y, u, error) if cfg.with_trajectory else (None, None, error)
        return (fine, _accumulate(sums, error, time)), outputs

    times = jnp.arange(cfg.n_samples, dtype=dtype) * cfg.dt
    (final, sums), (output, control, errors) = lax.scan(sample_step, (init, _zero_sums(batch, dtype)), times)
    return final, sums, output, control, errors


# The rational loop advances 2**_BLOCK_DOUBLINGS samples per scan step (the
# step's transition is the one-sample one squared that often): the step's few
# fused array operations then do enough work to hide their fixed cost.
_BLOCK_DOUBLINGS = 3
RATIONAL_BLOCK = 2**_BLOCK_DOUBLINGS
# The verdict follows the sampled loop over 2**VERDICT_DOUBLINGS samples.
VERDICT_DOUBLINGS = 48


def transition_verdict(power, doublings_done, observe):
    """Whether the observed modes of ``x[k+1] = T x[k]`` decay.

    ``power`` is ``T**(2**doublings_done)`` (n, n, batch); squaring it up to
    ``T**(2**VERDICT_DOUBLINGS)`` drives every mode with ``|lambda| < 1`` to
    zero and every other one to a large, infinite or NaN value. The modes
    that count are those seen by the rows of ``observe`` (r, n, batch), the
    output and the control: an integrator that ``Ki = 0`` cuts off is neither.
    With ``T = exp(F dt)`` a pole counts as stable when its real part is below
    about ``-7 / (2**48 dt)`` (-2.5e-12 / s at dt = 0.01).
    """
    power = lax.fori_loop(doublings_done, VERDICT_DOUBLINGS, lambda _, p: matmul(p, p), power)
    seen = jnp.stack([sum(observe[r, k] * power[k] for k in range(power.shape[0])) for r in range(observe.shape[0])])
    scale = jnp.max(jnp.abs(observe), axis=1, keepdims=True)
    return jnp.all(jnp.abs(seen) <= 1e-3 * scale, axis=(0, 1))


def loop_verdict(loop: ClosedLoop, power, doublings_done):
    """:func:`transition_verdict` of a closed loop, whose output and control
    are what is observed, given ``exp(F dt)**(2**doublings_done)``."""
    observe = jnp.stack([loop.cy, loop.ku])
    return transition_verdict(power, doublings_done, observe) & loop.well_posed


def _block_rows(first_row, transition, count):
    """``first_row @ transition**j`` for j < count: (count, n, batch)."""
    rows = [first_row]
    for _ in range(count - 1):
        rows.append(jnp.sum(rows[-1][:, None] * transition, axis=0))
    return jnp.stack(rows)


def _quadratic(rows, weights):
    """``sum_j weights[j] rows[j] rows[j]^T`` (n, n, batch)."""
    return sum(w * rows[j][:, None] * rows[j][None, :] for j, w in enumerate(weights))


class _Block(NamedTuple):
    """What one block of ``count`` samples needs, starting from the state ``z``.

    ``error_rows[j] . z`` is the error ``e = r - y`` at sample j of the block
    (the augmented state ``z = (xi, 1)`` carries the step input); the squared
    errors of the block sum to ``z^T squares z`` and their times since the
    block start weight to ``z^T timed_squares z``.
    """

    error_rows: jnp.ndarray
    squares: jnp.ndarray
    timed_squares: jnp.ndarray


def _block(error_rows, dt):
    count = error_rows.shape[0]
    return _Block(
        error_rows,
        _quadratic(error_rows, [1.0] * count),
        _quadratic(error_rows, [j * dt for j in range(count)]),
    )


def _block_sums(block: _Block, z, start_time, dt):
    """Index sums over one block; the absolute errors need every sample, the
    squared ones only two quadratic forms of the block's starting state."""
    errors = [jnp.clip(dot(row, z), -DIVERGENCE_BOUND, DIVERGENCE_BOUND) for row in block.error_rows]
    iae = sum(jnp.abs(e) for e in errors)
    itae = sum((start_time + j * dt) * jnp.abs(e) for j, e in enumerate(errors))
    ise = quadratic_form(block.squares, z)
    itse = start_time * ise + quadratic_form(block.timed_squares, z)
    return Sums(ise, iae, itae, itse), errors


def _rational_setup(g, p, o, cfg: LoopConfig):
    """The closed loop of one controller, its augmented matrix ``[[F, f], [0, 0]]``
    acting on ``z = (xi, 1)``, and the rows of the error and the control in ``z``."""
    loop = rational_closed_loop(g, p, o, cfg)
    n = loop.f_matrix.shape[0]
    augmented = jnp.zeros((n + 1, n + 1), loop.f_matrix.dtype)
    augmented = augmented.at[:n, :n].set(loop.f_matrix)
    augmented = augmented.at[:n, n].set(loop.f_vector)
    error_row = jnp.concatenate([-loop.cy, jnp.full(1, setpoint_level(cfg), loop.cy.dtype)])
    control_row = jnp.concatenate([loop.ku, loop.kr[None]])
    return loop, augmented, error_row, control_row


def _deviation_setup(g, p, o, cfg: LoopConfig):
    """As :func:`_rational_setup`, with ``z = (xi - xi_eq, 1)``: the state's
    deviation from the loop's equilibrium ``F xi_eq + f = 0``.

    The same loop in another basis, but the state then decays with the
    error instead of settling at the equilibrium: there the round-off of
    every step's map, about 1e-16 of the state, accumulates over the
    slowest mode's time constant and floors the settled error near 1e-13,
    which the weight ``t`` makes ITAE's largest term when the error itself
    is small (a load step at L = 0.001: ITAE about 1e-8). Without an
    equilibrium (no integral action: ``F`` singular) the basis stays as it is.
    """
    loop, augmented, error_row, control_row = _rational_setup(g, p, o, cfg)
    n = loop.f_matrix.shape[0]
    equilibrium = solve(loop.f_matrix, -loop.f_vector)
    residual = loop.f_matrix @ equilibrium + loop.f_vector
    scale = jnp.max(jnp.abs(loop.f_matrix)) * jnp.max(jnp.abs(equilibrium)) + jnp.max(jnp.abs(loop.f_vector))
    usable = jnp.all(jnp.isfinite(equilibrium)) & (jnp.max(jnp.abs(residual)) <= 1e-10 * scale)
    equilibrium = jnp.where(usable, equilibrium, 0.0)
    augmented = augmented.at[:n, n].set(jnp.where(usable, 0.0, loop.f_vector))
    error_row = error_row.at[n].add(dot(error_row[:n], equilibrium))
    control_row = control_row.at[n].add(dot(control_row[:n], equilibrium))
    return loop._replace(initial=loop.initial - equilibrium), augmented, error_row, control_row


def simulate_rational(gains, plant, opts, cfg: LoopConfig) -> LoopResult:
    """Exact sampled step response of the linear loop with a rational delay.

    The augmented state ``z = (xi, 1)`` obeys ``z[k+1] = A z[k]`` with ``A``
    the exponential of the closed loop over one sample. The scan advances
    :data:`RATIONAL_BLOCK` samples per step with ``A**RATIONAL_BLOCK`` and reads the
    samples in between off precomputed rows ``c A**j``.

    A response whose output leaves ``|y| <= DIVERGENCE_BOUND`` at the start
    of a block freezes there, so nothing overflows; its samples are clipped to
    the bound and its absolute errors then sum past the bound, which marks
    it diverged.
    """
    if cfg.integrals:
        return _rational_integrals(gains, plant, opts, cfg)
    batch = gains.shape[0]
    m = RATIONAL_BLOCK
    level = setpoint_level(cfg)
    loop, augmented, error_row, control_row = _map(partial(_rational_setup, cfg=cfg), gains, plant, opts)
    dtype = augmented.dtype
    n = loop.f_matrix.shape[0]
    a = expm(augmented * cfg.dt)
    power = a
    for _ in range(_BLOCK_DOUBLINGS):
        power = product(power, power)

    full_blocks = (cfg.n_samples - 1) // m
    tail = cfg.n_samples - full_blocks * m
    error_rows = _block_rows(error_row, a, m)
    block, last_block = _block(error_rows, cfg.dt), _block(error_rows[:tail], cfg.dt)
    control_rows = _block_rows(control_row, a, m) if cfg.with_trajectory else None

    def advance(z):
        frozen = ~(jnp.abs(level - dot(error_row, z)) <= DIVERGENCE_BOUND)
        return jnp.where(frozen, z, matvec(power, z))

    def step(carry, start_time):
        z, sums = carry
        block_sums, errors = _block_sums(block, z, start_time, cfg.dt)
        sums = Sums(*(s + b for s, b in zip(sums, block_sums, strict=True)))
        if cfg.with_trajectory:
            outputs = (level - jnp.stack(errors), jnp.stack([dot(row, z) for row in control_rows]))
        else:
            outputs = None
        return (advance(z), sums), outputs

    z0 = jnp.concatenate([loop.initial, jnp.ones((1, batch), dtype)])
    starts = jnp.arange(full_blocks, dtype=dtype) * (m * cfg.dt)
    (z, sums), outputs = lax.scan(step, (z0, _zero_sums(batch, dtype)), starts)
    last_sums, last_errors = _block_sums(last_block, z, full_blocks * m * cfg.dt, cfg.dt)
    sums = Sums(*(s + b for s, b in zip(sums, last_sums, strict=True)))
    diverged = ~(sums.iae < DIVERGENCE_BOUND - 1.0)

    stable = loop_verdict(lax.stop_gradient(loop), lax.stop_gradient(power[:n, :n]), _BLOCK_DOUBLINGS)

    if cfg.with_trajectory:
        last_controls = jnp.stack([dot(row, z) for row in control_rows[:tail]])
        output = jnp.concatenate([jnp.reshape(outputs[0], (-1, batch)), level - jnp.stack(last_errors)])
        control = jnp.concatenate([jnp.reshape(outputs[1], (-1, batch)), last_controls])
    else:
        output = control = None
    first_error = jnp.clip(dot(error_row, z0), -DIVERGENCE_BOUND, DIVERGENCE_BOUND)
    return _result(sums, first_error, last_errors[-1], diverged, output, control, cfg, stable)


class _Integrated(NamedTuple):
    """Running exact integrals of the rational kernel, stacked as the
    fields of ``Sums`` (4, batch), and whether the error has left the
    divergence bound."""

    z: jnp.ndarray
    # ISE + i ITSE and IAE + i ITAE (see :func:`paired`).
    squares: jnp.ndarray
    absolutes: jnp.ndarray
    diverged: jnp.ndarray


def _step_sums(seen, z, start, squares, timed_squares, count, step):
    """Exact integrals over ``count`` consecutive steps of length ``step``
    from the state ``z`` at ``start``; the errors at the steps' ends
    (clipped to the divergence bound), and the first one as it is.

    ``seen`` (3 count + 1, batch) holds what the rows of :func:`_seen` read
    off ``z``: the errors at the count + 1 step ends, then each step's
    ``int e``, then each step's ``int s e``."""
    first = seen[0]
    errors = [jnp.clip(seen[j], -DIVERGENCE_BOUND, DIVERGENCE_BOUND) for j in range(count + 1)]
    iae = itae = 0.0
    for j in range(count):
        a, ta = absolute_integrals(
            errors[j], errors[j + 1], seen[count + 1 + j], seen[2 * count + 1 + j], start + j * step, step
        )
        iae, itae = iae + a, itae + ta
    ise = quadratic_form(squares, z)
    itse = start * ise + quadratic_form(timed_squares, z)
    return Sums(ise, iae, itae, itse), errors, first


def _seen(rows, z):
    """``rows[j] . z`` for stacked rows (k, n, batch): (k, batch)."""
    return sum(rows[:, i] * z[i] for i in range(rows.shape[1]))


def _integrated_stretch(carry: _Integrated, start, finest, ratio, cache, count, error_row, control_row, cfg):
    """``count`` steps of ``ratio`` finest steps each (the maps ``finest``,
    their compositions in ``cache``, shared by the stretches) from ``start``:
    the carry after them and, with a trajectory, the error and control at
    each step's start."""
    m = RATIONAL_BLOCK
    full, rest = divmod(count, m)
    one, block = repeated(finest, (ratio, ratio * m), cache)
    step = one.length
    a = one.transition
    values, integrals, moments = (
        _block_rows(error_row, a, m + 1),
        _block_rows(one.integral, a, m),
        _block_rows(one.moment, a, m),
    )

    def rows(k):
        return jnp.concatenate([values[: k + 1], integrals[:k], moments[:k]])

    # The scan carries the next block's values, read off this block's state
    # through the rows times the block's map: a loop-carried array is
    # computed once, where XLA would recompute these dot products inside
    # every fused sum that reads them (measured: three times per step).
    after = product(rows(m), block.transition)
    control_rows = _block_rows(control_row, a, m) if cfg.with_trajectory else None

    def advance(c: _Integrated, seen, t, maps_k, k):
        block_sums, errors, first = _step_sums(seen, c.z, t, maps_k.squares, maps_k.timed_squares, k, step)
        # Beyond the bound (or NaN, from absurd gains) the state freezes and
        # the penalty replaces the sums.
        frozen = ~(jnp.abs(first) <= DIVERGENCE_BOUND)
        squares = c.squares + paired(block_sums.ise, block_sums.itse)
        absolutes = c.absolutes + paired(block_sums.iae, block_sums.itae)
        z = jnp.where(frozen, c.z, matvec(maps_k.transition, c.z))
        outputs = None
        if cfg.with_trajectory:
            outputs = (jnp.stack(errors[:k]), jnp.stack([dot(control_rows[j], c.z) for j in range(k)]))
        return _Integrated(z, squares, absolutes, c.diverged | frozen), outputs, frozen

    def block_step(state, t):
        c, seen = state
        following, outputs, frozen = advance(c, seen, t, block, m)
        return (following, jnp.where(frozen, seen, _seen(after, c.z))), outputs

    def single_step(c, t):
        following, outputs, _ = advance(c, _seen(rows(1), c.z), t, one, 1)
        return following, outputs

    pieces = []
    if full:
        starts = start + jnp.arange(full, dtype=error_row.dtype) * (m * step)
        (carry, _), outputs = lax.scan(block_step, (carry, _seen(rows(m), carry.z)), starts)
        pieces.append(outputs)
    if rest:
        # The last steps one at a time: one more copy of the step's sums in
        # the compiled program where an unrolled tail of up to seven had
        # been as large as the block itself.
        starts = start + full * m * step + jnp.arange(rest, dtype=error_row.dtype) * step
        carry, outputs = lax.scan(single_step, carry, starts)
        pieces.append(outputs)
    if cfg.with_trajectory:
        pieces = [tuple(jnp.reshape(o, (-1,) + o.shape[2:]) for o in outputs) for outputs in pieces]
    return carry, pieces, block.transition


def _rational_integrals(gains, plant, opts, cfg: LoopConfig) -> LoopResult:
    """The rational loop with its indices as exact integrals of the
    continuous error (see ``pidjax.sim.quadrature``), over the stretches of
    ``cfg.phases``, each advanced 8 steps per scan step (its last steps,
    fewer than 8, one at a time)."""
    batch = gains.shape[0]
    level = setpoint_level(cfg)
    loop, augmented, error_row, control_row = _map(partial(_deviation_setup, cfg=cfg), gains, plant, opts)
    dtype = augmented.dtype
    n = loop.f_matrix.shape[0]
    z0 = jnp.concatenate([loop.initial, jnp.ones((1, batch), dtype)])
    zero = jnp.zeros((batch,), dtype)
    carry = _Integrated(z0, paired(zero, zero), paired(zero, zero), jnp.zeros((batch,), bool))
    start, samples = 0.0, []
    # Every stretch's step is a power of two times the finest (see
    # _rational_phases; a step may span several samples, 1 / substeps):
    # their maps by composition from the finest step's, one exponential per
    # controller.
    finest = max(substeps for _, substeps in cfg.phases)
    one = step_integrals(augmented, error_row, cfg.dt / finest)[0]
    cache = {1: one}
    # Every power of two that a stretch needs, in one chain of doublings.
    repeated(one, [round(finest / substeps) * RATIONAL_BLOCK for _, substeps in cfg.phases], cache)
    for count, substeps in cfg.phases:
        steps = round(count * substeps)
        carry, pieces, block_power = _integrated_stretch(
            carry, start, one, round(finest / substeps), cache, steps, error_row, control_row, cfg
        )
        if cfg.with_trajectory:
            # The samples are every ``substeps``-th step start of the stretch.
            errors, controls = (jnp.concatenate([piece[k] for piece in pieces])[::substeps] for k in range(2))
            samples.append((errors, controls))
        start += count * cfg.dt
    # The last stretch's block map is exp(F dt)**(8 / substeps): the verdict
    # squares it on (see _rational_phases: powers of two unless substeps is given).
    last_substeps = cfg.phases[-1][1]
    power = block_power
    done = _BLOCK_DOUBLINGS - math.log2(last_substeps)
    if not done.is_integer():
        # exp(F dt)**8 = block_power**substeps.
        power = binary_power(block_power, last_substeps, product)
        done = _BLOCK_DOUBLINGS
    stable = loop_verdict(lax.stop_gradient(loop), lax.stop_gradient(power[:n, :n]), int(done))
    last_error = jnp.clip(dot(error_row, carry.z), -DIVERGENCE_BOUND, DIVERGENCE_BOUND)
    diverged = carry.diverged | ~(jnp.abs(last_error) < DIVERGENCE_BOUND)
    if cfg.with_trajectory:
        errors = [e for e, _ in samples] + [last_error[None]]
        controls = [c for _, c in samples] + [dot(control_row, carry.z)[None]]
        output, control = level - jnp.concatenate(errors), jnp.concatenate(controls)
    else:
        output = control = None
    first_error = jnp.clip(dot(error_row, z0), -DIVERGENCE_BOUND, DIVERGENCE_BOUND)
    sums = unpaired(carry.squares, carry.absolutes)
    return _result(sums, first_error, last_error, diverged, output, control, cfg, stable)


def whole_steps_tolerance(dtype) -> float:
    """Relative distance from a whole number of steps that counts as whole: a
    few units of the delay's own precision (a float32 0.1 s is 1.5e-8 off)."""
    return max(1e-9, 4.0 * float(jnp.finfo(dtype).eps))


class MemberGrid(NamedTuple):
    """A member's own grid of the dead-time kernel (``LoopConfig.grid``)."""

    step: jnp.ndarray  # h = L / n
    # The whole steps of h before the horizon's last part (int32), and that
    # part as a fraction of a step, in (0, 1]: a whole last step when h
    # divides the horizon, so that every member has one last part.
    whole_steps: jnp.ndarray
    tail: jnp.ndarray
    outside: jnp.ndarray  # the delay is not on such a grid: the penalty


def member_grid(delay, cfg: LoopConfig, dtype) -> MemberGrid:
    """``h = L / n`` with ``n = floor(L / least)`` whole steps per delay, so
    that the echoes of an ideal derivative, at whole multiples of the delay,
    fall on nodes, and ``least <= h < 2 least`` (at most ``least (1 + 1 /
    n)``): the horizon is at most the kernel's steps of ``least``. Outside
    are a delay below ``least`` (zero, or one step of ``h = L``, which would
    need more steps than the kernel runs), a delay longer than the delay
    line holds and a NaN; they take ``least``, which keeps every step's data
    finite, and the penalty."""
    least, _, _ = cfg.grid
    tolerance = whole_steps_tolerance(dtype)
    delay = jnp.asarray(delay, dtype)
    steps = jnp.floor(delay / least * (1.0 + tolerance))
    outside = ~((steps >= 1.0) & (steps <= cfg.buffer_length - 2))
    step = jnp.where(outside, least, delay / jnp.where(outside, 1.0, steps))
    ratio = cfg.horizon / step
    whole = jnp.maximum(jnp.ceil(ratio * (1.0 - tolerance)) - 1.0, 0.0)
    return MemberGrid(step, whole.astype(jnp.int32), ratio - whole, outside)


def _fractional_delay(delay, h, dtype):
    """``delay / h``, snapped to a whole number of steps when within rounding."""
    ratio = jnp.asarray(delay, dtype) / h
    nearest = jnp.round(ratio)
    close = jnp.abs(ratio - nearest) <= whole_steps_tolerance(dtype) * jnp.maximum(1.0, ratio)
    return jnp.where(close, nearest, ratio)


def _hold_data(h, hermite: bool):
    """``H`` with ``b = H d``: the coefficients of the in-step model of a
    delayed signal, ``w(s) = sum_k b_k s^k / k!`` over a step of length ``h``,
    from its data ``d``: linear (first-order hold) from the values at both
    ends, ``d = (w0, w1)``; a cubic Hermite from the values and slopes at
    both ends, ``d = (w0, w1, w0', w1')``, fourth order in the step."""
    if not hermite:
        return ((1.0, 0.0), (-1.0 / h, 1.0 / h))
    return (
        (1.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 1.0, 0.0),
        (-6.0 / h**2, 6.0 / h**2, -4.0 / h, -2.0 / h),
        (12.0 / h**3, -12.0 / h**3, 6.0 / h**2, 6.0 / h**2),
    )


def _held_dynamics(loop, h, hermite: bool, level=None):
    """The dynamics ``D`` over ``v = (xi, b_0, ..., b_k, 1)`` of one internal
    step: ``xi' = F xi + G w + g r`` with the delayed signal ``w`` a
    polynomial (``b_j' = b_(j+1)``, see :func:`_hold_data`); with ``level``
    also the error's row ``level - cy xi - dy w`` in ``v``."""
    dtype = loop.f_matrix.dtype
    n, m = loop.g_matrix.shape
    terms = len(_hold_data(h, hermite))
    size = n + terms * m + 1
    dynamics = jnp.zeros((size, size), dtype)
    dynamics = dynamics.at[:n, :n].set(loop.f_matrix).at[:n, n : n + m].set(loop.g_matrix)
    dynamics = dynamics.at[:n, -1].set(loop.g_setpoint)
    for j in range(terms - 1):
        block = slice(n + j * m, n + (j + 1) * m)
        dynamics = dynamics.at[block, n + (j + 1) * m : n + (j + 2) * m].set(jnp.eye(m, dtype=dtype))
    if level is None:
        return dynamics
    error_row = jnp.concatenate([-loop.cy, -loop.dy, jnp.zeros((terms - 1) * m, dtype), jnp.full(1, level, dtype)])
    return dynamics, error_row


def _on_data(coefficients, h, hermite: bool, m: int):
    """Coefficients on the polynomial's ``b_j`` (``(..., terms * m)``, ``j``
    major) turned into coefficients on each datum of :func:`_hold_data`: a
    list of ``(..., m)``."""
    data = _hold_data(h, hermite)
    # Which entries vanish does not depend on the step, which may be traced.
    zero = [[entry == 0.0 for entry in row] for row in _hold_data(1.0, hermite)]
    parts = [coefficients[..., j * m : (j + 1) * m] for j in range(len(data))]
    return [sum(data[j][d] * parts[j] for j in range(len(data)) if not zero[j][d]) for d in range(len(data[0]))]


def _hold_discretisation(loop, h, hermite: bool):
    """The exact step of ``xi' = F xi + G w(s) + g r`` with ``w`` as in
    :func:`_hold_data`: ``(Phi, on_data, gamma_r)`` with
    ``xi1 = Phi xi0 + sum_d on_data[d] d + gamma_r r``."""
    n, m = loop.g_matrix.shape
    e = dense_expm(_held_dynamics(loop, h, hermite) * h)
    return e[:n, :n], _on_data(e[:n, n:-1], h, hermite, m), e[:n, -1]


class DeadTimeLoop(NamedTuple):
    """``xi' = F xi + G w(t-L) + g r``, ``y = cy xi + dy w(t-L)``,
    ``w`` from :class:`DeadTimeController`; ``w[0]`` drives the plant input and, for an
    ideal derivative, ``w[1] = Kd (c r - y)`` enters through ``A B`` and ``C B``.
    """

    f_matrix: jnp.ndarray
    g_matrix: jnp.ndarray
    g_setpoint: jnp.ndarray
    cy: jnp.ndarray
    dy: jnp.ndarray


def dead_time_plant(plant, opts, has_filter: bool, load: bool = False) -> DeadTimeLoop:
    """The gain-free part of the dead-time loop: plant, integrator, filter.

    For the load step ``r = 0``: nothing but the delayed drive enters.
    """
    a, b_in, c_out = plant.state_space()
    dtype = a.dtype
    n = a.shape[0]
    if has_filter:
        tf = jnp.asarray(opts["filter_time"], dtype)
        c = jnp.asarray(opts["derivative_setpoint_weight"], dtype)
        f_matrix = jnp.block(
            [
                [a, jnp.zeros((n, 2), dtype)],
                [-c_out[None, :], jnp.zeros((1, 2), dtype)],
                [-c_out[None, :] / tf, jnp.zeros((1, 1), dtype), -jnp.ones((1, 1), dtype) / tf],
            ]
        )
        g_matrix = jnp.concatenate([jnp.stack([b_in, jnp.zeros(n, dtype)], axis=1), jnp.zeros((2, 2), dtype)])
        g_setpoint = jnp.concatenate([jnp.zeros(n, dtype), jnp.stack([jnp.ones((), dtype), c / tf])])
        cy = jnp.concatenate([c_out, jnp.zeros(2, dtype)])
        dy = jnp.zeros(2, dtype)
    else:
        cb = c_out @ b_in
        f_matrix = jnp.block([[a, jnp.zeros((n, 1), dtype)], [-c_out[None, :], jnp.zeros((1, 1), dtype)]])
        g_matrix = jnp.block(
            [
                [b_in[:, None], (a @ b_in)[:, None]],
                [jnp.zeros((1, 1), dtype), -jnp.reshape(cb, (1, 1))],
            ]
        )
        g_setpoint = jnp.concatenate([jnp.zeros(n, dtype), jnp.ones(1, dtype)])
        cy = jnp.concatenate([c_out, jnp.zeros(1, dtype)])
        dy = jnp.stack([jnp.zeros((), dtype), cb])
    if load:
        g_setpoint = jnp.zeros_like(g_setpoint)
    return DeadTimeLoop(f_matrix, g_matrix, g_setpoint, cy, dy)


class DeadTimeController(NamedTuple):
    """The gain-dependent maps of the dead-time loop, in its stored signals.

    The loop keeps a few gain-free signals ``sigma`` of every internal node:
    the output ``y`` and the integrator, and with a filter its state. The
    controller signal is ``w = mix sigma + constant r``; with an ideal
    derivative ``y`` carries the echo of its own past,
    ``y = (cy xi) + echo y(t-L) + echo_constant r(t-L)``.
    """

    mix: jnp.ndarray  # (m, p)
    constant: jnp.ndarray  # (m,)
    echo: jnp.ndarray
    echo_constant: jnp.ndarray


def dead_time_controller(gains, plant, opts, has_filter: bool, load: bool = False) -> DeadTimeController:
    """The gain-dependent part of the dead-time loop, for one controller.

    For the load step the constant part of the plant's drive is the unit
    load ``d`` itself, delayed with the controller's output (both enter at
    the plant input, ahead of its dead time), and ``r = 0``.
    """
    _, b_in, c_out = plant.state_space()
    dtype = c_out.dtype
    kp, ki, kd = gains[0], gains[1], gains[2]
    b, c = _options(opts, dtype)
    zero = jnp.zeros((), dtype)
    if has_filter:
        tf = jnp.asarray(opts["filter_time"], dtype)
        mix = jnp.stack([jnp.stack([-(kp + kd / tf), ki, -kd / tf]), jnp.zeros(3, dtype)])
        constant = jnp.stack([kp * b + kd * c / tf, zero])
        if load:
            constant = jnp.stack([1.0 + zero, zero])
        return DeadTimeController(mix, constant, zero, zero)
    cb = c_out @ b_in
    mix = jnp.stack([jnp.stack([-kp, ki]), jnp.stack([-kd, zero])])
    if load:
        return DeadTimeController(mix, jnp.stack([1.0 + zero, zero]), -cb * kd, zero)
    constant = jnp.stack([kp * b, kd * c])
    return DeadTimeController(mix, constant, -cb * kd, cb * kd * c)


def dead_time_signals(loop: DeadTimeLoop, has_filter: bool):
    """``P`` (p, n): ``P xi`` are the stored signals before the output's echo,
    the output, the integrator and with a filter its state."""
    n = loop.cy.shape[0]
    states = [n - 2, n - 1] if has_filter else [n - 1]
    return jnp.stack([loop.cy] + [jnp.zeros(n, loop.cy.dtype).at[i].set(1.0) for i in states])


def _column(v):
    """A vector shared by the batch, ``(n,)``, as ``(n, 1)``; a batched one as is."""
    return jnp.reshape(v, (v.shape[0], -1))


def _read(buffer, node):
    """``buffer[node]`` along the first axis; ``node`` shared or per member."""
    if jnp.ndim(node) == 0:
        return lax.dynamic_index_in_dim(buffer, node, 0, keepdims=False)
    index = jnp.reshape(node, (1,) * (buffer.ndim - 1) + node.shape)
    return jnp.take_along_axis(buffer, index, axis=0)[0]


def _gather_rows(ring, rows):
    """``ring[rows]`` along the first axis; ``rows`` (block, 1) shared or (block, batch), in range."""
    if rows.shape[1] == 1:
        return jnp.take(ring, rows[:, 0], axis=0, mode="clip")
    return jnp.take_along_axis(ring, rows, axis=0, mode="clip")


def _compatible(block: int, substeps: int) -> bool:
    return block % substeps == 0 or substeps % block == 0


def dead_time_block(shortest_steps: int, substeps: int, cap: int) -> int:
    """Internal steps per scan step of the dead-time kernel.

    At most the whole number of internal steps in the shortest delay (then a
    block only reads what earlier blocks wrote) and at most ``cap``; a multiple
    or a divisor of ``substeps``, so that the sampled rows of a block are the
    same in every block that holds a sample.
    """
    limit = max(1, min(shortest_steps, cap))
    return max(b for b in range(1, limit + 1) if _compatible(b, substeps))


def delay_line_block(steps: int, substeps: int, cap: int) -> int:
    """The longest block, at most ``cap``, that divides a shared delay of
    ``steps`` internal steps (and suits ``substeps``): the delay line is then
    a whole number of blocks, read and written a block at a time."""
    return max(b for b in range(1, min(steps, cap) + 1) if steps % b == 0 and _compatible(b, substeps))


def _lifted(a, dims):
    """``a`` with its batch axis last, of length 1 where the batch shares it."""
    return jnp.reshape(a, a.shape[:dims] + (-1,))


def _block_transfer(phi, size):
    """The map from a block's first state and its inputs to all its states.

    With ``x[k+1] = Phi x[k] + u[k]`` over the block,
    ``x[k] = Phi**k x[0] + sum_(j < k) Phi**(k-1-j) u[j]`` for k = 0..size:
    returned as ``T`` of shape ((size + 1) n, (size + 1) n, b) acting on
    ``(x[0], u[0], ..., u[size-1])`` stacked, ``b`` the batch or 1.
    """
    n = phi.shape[0]
    phi = _lifted(phi, 2)
    powers = [jnp.broadcast_to(jnp.eye(n, dtype=phi.dtype)[:, :, None], phi.shape)]
    for _ in range(size):
        powers.append(matmul(phi, powers[-1]))
    zero = jnp.zeros_like(phi)
    rows = []
    for k in range(size + 1):
        blocks = [powers[k]] + [powers[k - 1 - j] if j < k else zero for j in range(size)]
        rows.append(jnp.concatenate(blocks, axis=1))
    return jnp.concatenate(rows, axis=0)


def _observed_transfer(transfer, observe, size):
    """The block transfer rearranged for the kernel: its rows are ``observe``
    (r, n, b) applied to every state of the block, signal by signal, then the
    block's last state; its columns the first state, then the inputs
    component by component. ((size + 1) r + n, (size + 1) n, b), so that
    every signal and every input component is a contiguous run of rows."""
    n = observe.shape[1]
    states = jnp.reshape(transfer, (size + 1, n) + transfer.shape[1:])
    seen = jnp.einsum("rib,kicb->rkcb", observe, states, precision=lax.Precision.HIGHEST)
    rows = jnp.concatenate([jnp.reshape(seen, (-1,) + transfer.shape[1:]), transfer[size * n :]])
    columns = list(range(n)) + [n + j * n + i for i in range(n) for j in range(size)]
    return rows[:, jnp.array(columns)]


class _BlockCarry(NamedTuple):
    # (n, batch) at the block's first internal node; for a delay of one block
    # the previous block's whole map output, from which it is read.
    state: jnp.ndarray
    # The stored signals of past internal steps (``stored`` in the block): rings of
    # (slots, rows, batch) or (ring rows, batch), written in place; empty when
    # the delay is one block, which ``fetched`` then holds whole.
    line: tuple
    # What the block reads (one set for delays that are whole numbers of
    # steps, two to interpolate between otherwise), read by the previous
    # block after its write: reading only the updated rings lets XLA update
    # them in place instead of copying them every step.
    fetched: tuple
    # Running ISE + i ITSE and IAE + i ITAE (see :func:`paired`), and the
    # count of outputs at or beyond the divergence bound: a sum, not a
    # running maximum, so that a block adds to the carry in place.
    squares: jnp.ndarray
    absolutes: jnp.ndarray
    beyond: jnp.ndarray
    # On members' own grids (``cfg.grid``): the data and the error at the
    # start of the step each member's horizon ends in (see
    # :func:`_dead_time_tail_sums`), integrated once after the scan.
    last: tuple = ()


def _integral_rows(dynamics, row, tau):
    """Rows of ``int_0^tau row . exp(D s) ds`` and ``int_0^tau s row . exp(D s) ds``
    for one system ``v' = D v`` (in ``v(0)``), from one dense exponential that
    integrates ``row . v`` twice."""
    n = dynamics.shape[0]
    z = jnp.zeros((n + 2, n + 2), dynamics.dtype)
    z = z.at[:n, :n].set(dynamics * tau).at[n, :n].set(row * tau).at[n + 1, n].set(tau)
    e = dense_expm(z)
    first, second = e[n, :n], e[n + 1, :n]
    return first, tau * first - second


def _output_integrals(a, b, c, tau):
    """:func:`_integral_rows` of ``y = c x`` for ``x' = A x + B u`` with ``u``
    constant: rows in ``(x0, u)``."""
    n = a.shape[0]
    dynamics = jnp.zeros((n + 1, n + 1), a.dtype).at[:n, :n].set(a).at[:n, n].set(b)
    return _integral_rows(dynamics, jnp.concatenate([c, jnp.zeros(1, a.dtype)]), tau)


class _DeadTimeStepRows(NamedTuple):
    """``int e`` (``[0]``) and ``int s e`` (``[1]``) over one internal step of
    the dead-time loop as linear maps of the observed signals at the step's
    start, the data of the delayed controller signal ``w`` over the step
    (:func:`_hold_data`) and a constant; exact for the kernel's in-step model
    (the plant integrated exactly, ``w`` that polynomial)."""

    # (2, observed + m per datum): on the observed signals, then on each
    # datum of the delayed signal, component by component.
    coefficients: jnp.ndarray
    constant: jnp.ndarray  # (2,)


def _dead_time_step_rows(loop: DeadTimeLoop, signals, observe, level, h, hermite: bool, tail=None):
    """The observed rows completed to the whole state, the step's rows, and
    for a ``tail`` (a fraction, traced on a member's own grid) the rows of
    the first ``tail`` of a step (``int e``, ``int s e`` and the error at its
    end, the in-step model still that of the whole step), else None.

    The stored signals and the output already determine a first-order plant's
    state; for a higher order the plant's other states are observed too
    (all but the last, which the output must then involve).
    """
    dtype = loop.f_matrix.dtype
    n, m = loop.g_matrix.shape
    n_plant = n - (signals.shape[0] - 1)
    completion = jnp.eye(n, dtype=dtype)[: n_plant - 1]
    state_rows = jnp.concatenate([signals, completion])
    observe = jnp.concatenate([observe, completion])
    dynamics, error_row = _held_dynamics(loop, h, hermite, level)

    def in_data(rows):
        # The state part in the observed signals: xi = state_rows^-1 (observed).
        in_signals = solve(state_rows.T, rows[:, :n].T).T
        zeros = jnp.zeros((rows.shape[0], observe.shape[0] - state_rows.shape[0]), dtype)
        head = [in_signals[:, : signals.shape[0]], zeros, in_signals[:, signals.shape[0] :]]
        coefficients = jnp.concatenate([*head, *_on_data(rows[:, n:-1], h, hermite, m)], axis=1)
        return _DeadTimeStepRows(coefficients, rows[:, -1])

    step = in_data(jnp.stack(_integral_rows(dynamics, error_row, h)))
    if tail is None:
        return observe, step, None
    end = error_row @ dense_expm(dynamics * (tail * h))
    return observe, step, in_data(jnp.stack([*_integral_rows(dynamics, error_row, tail * h), end]))


def _step_data(seen, delayed, size):
    """The stack that a block's step rows act on, in the rows' order: the
    observed signals at the first ``size`` step starts, then each datum of
    the delayed signal, component by component; (data, size, batch)."""
    return jnp.concatenate([seen[:, :size]] + [jnp.stack(datum) for datum in delayed])


def _dead_time_step_sums(rows: _DeadTimeStepRows, seen, nodes, delayed, start_time, h, steps):
    """ISE, IAE, ITAE and ITSE over the first ``steps`` steps of a block of the
    dead-time kernel starting at ``start_time``: ``int e`` and ``int s e``
    exact for the in-step model, from the observed signals ``seen`` at the
    block's nodes and the data of the delayed controller signal ``w`` over
    each step (``delayed``, see :func:`_hold_data`); the error's one-sided
    limits ``nodes`` there; the rest from those (see ``pidjax.sim.quadrature``)."""
    size = nodes[0].shape[0]
    data = _step_data(seen, delayed, size)
    coefficients = rows.coefficients
    if coefficients.ndim == 2:
        # Shared rows: one product, whose result XLA keeps, where every fused
        # consumer of a sum of terms would recompute it.
        both = jnp.einsum("if,fsb->isb", coefficients, data, precision=lax.Precision.HIGHEST)
    else:
        # Rows per member: a batched product of such small matrices is slow on
        # XLA's CPU backend (see ``product``), so sums of broadcast terms.
        both = [sum(coefficients[i, f] * data[f] for f in range(data.shape[0])) for i in range(2)]
    integral, moment = both[0] + rows.constant[0], both[1] + rows.constant[1]
    starts = start_time + h * jnp.arange(size, dtype=integral.dtype)[:, None]
    e0, e1 = nodes
    # As pairs (see :func:`paired`): one sum reads each split of |e|. No
    # search for lobes between ends of one sign: this kernel's in-step model
    # is of second order, its tolerance 1e-3, and the worst lobe measured
    # moved an index by 1.4e-5, where the search took a third of the
    # kernel's throughput (L = 0.1, 10 000 controllers: 27 000/s to 18 500/s).
    squares = paired(*squared_integrals(e0, e1, integral, moment, starts, h))
    absolutes = paired(*absolute_integrals(e0, e1, integral, moment, starts, h, lobes=False))
    # Row by row: XLA's reductions over a leading axis are slow inside a loop.
    squares, absolutes = (sum((v[j] for j in range(steps)), jnp.zeros_like(v[0])) for v in (squares, absolutes))
    return list(unpaired(squares, absolutes))


def _dead_time_tail_sums(rows: _DeadTimeStepRows, data, e0, start_time, span):
    """ISE, IAE, ITAE and ITSE over the first ``span`` of a step starting at
    ``start_time``, from the tail's rows of :func:`_dead_time_step_rows`,
    the step's data (a column of :func:`_step_data`) and its error ``e0``
    at the start."""
    integral, moment, end = (
        sum(_column(rows.coefficients[i])[f] * data[f] for f in range(data.shape[0])) + rows.constant[i]
        for i in range(3)
    )
    iae, itae = absolute_integrals(e0, end, integral, moment, start_time, span, lobes=False)  # as above
    ise, itse = squared_integrals(e0, end, integral, moment, start_time, span)
    return [ise, iae, itae, itse]


def simulate_dead_time(gains, plant, opts, cfg: LoopConfig) -> LoopResult:
    """Sampled step response of the linear loop with a true dead time.

    The scan advances ``cfg.block`` internal steps at a time, never more than
    the shortest delay spans: every delayed value a block needs was written by
    earlier blocks, so they are all read at once, and the block's signals
    follow from its first state and those inputs by one linear map
    (:func:`_block_transfer`), a matrix product when the batch shares the plant.

    What is delayed is stored as the gain-free signals of
    :class:`DeadTimeController`: the output at both ends of every internal
    step (it jumps at the echoes of an ideal derivative), the continuous
    signals at every node. A delay shared by the batch and a whole number of
    blocks (``cfg.slots`` of them) is a ring of blocks, or for one block the
    previous block itself; otherwise every member reads its own rows of a
    ring of internal steps, where the continuous signals too are kept at both
    ends of each step, so that one row holds all a step needs.

    With ``cfg.grid`` each member steps at ``h = L / n`` of its own (see
    :func:`member_grid`), one step per scan step, and its indices stop at
    its horizon: its whole steps, then the part of one it ends in.
    """
    batch = gains.shape[0]
    h = cfg.dt / cfg.substeps
    size = cfg.block
    level = setpoint_level(cfg)

    trajectory_slope = cfg.with_trajectory and not cfg.has_filter
    # The integrals' in-step model of the delayed signal: a cubic Hermite
    # from the stored signals' values and slopes at both ends (fourth order),
    # where the echoes' jumps fall on nodes; linear otherwise.
    hermite = cfg.integrals and cfg.aligned

    def plant_setup(p, o):
        step, tail, grid = h, cfg.tail or None, ()
        if cfg.grid:
            # The member's own step, and the last part of one its horizon ends in.
            grid = member_grid(p.delay, cfg, gains.dtype)
            step, tail = grid.step, grid.tail
            p = p._replace(delay=jnp.zeros((), p.delay.dtype))
        loop = dead_time_plant(p, o, cfg.has_filter, cfg.load)
        observe = dead_time_signals(loop, cfg.has_filter)
        signals = observe
        if hermite:
            # The stored signals' slopes at each node, less the delayed drive's part.
            observe = jnp.concatenate([observe, signals @ loop.f_matrix])
        elif trajectory_slope:
            # The output's slope at each node, for the control signal's regular part.
            observe = jnp.concatenate([observe, (loop.cy @ loop.f_matrix)[None]])
        step_rows = tail_rows = None
        if cfg.integrals:
            observe, step_rows, tail_rows = _dead_time_step_rows(loop, signals, observe, level, step, hermite, tail)
        # What the delayed drive and the setpoint add to the stored signals' slopes.
        slope_terms = (signals @ loop.g_matrix, signals @ loop.g_setpoint)
        hold = _hold_discretisation(loop, step, hermite)
        return loop, observe, slope_terms, hold, (step_rows, tail_rows), grid

    # The discretisation does not involve the delay, so a delay sweep of one
    # plant shares it; on members' own grids it does, through their steps.
    setup = _map(plant_setup, plant if cfg.grid else plant._replace(delay=jnp.zeros((), plant.delay.dtype)), opts)
    loop, observe, (slope_g, slope_r), (phi, on_data, gamma_r), (step_rows, tail_rows), grid = setup
    if cfg.grid:
        h, whole_steps, tail = grid.step, grid.whole_steps, grid.tail
    shared_plant = phi.ndim == 2
    n_observed = observe.shape[0]
    transfer = _observed_transfer(_block_transfer(phi, size), _lifted(observe, 2), size)
    on_data, gamma_r = [_lifted(a, 2) for a in on_data], _lifted(gamma_r, 1)
    slope_g, slope_r = _lifted(slope_g, 2), _lifted(slope_r, 1)
    ctrl = _map(partial(dead_time_controller, has_filter=cfg.has_filter, load=cfg.load), gains, plant, opts)
    dtype = ctrl.mix.dtype
    n, m = on_data[0].shape[:2]
    p = 3 if cfg.has_filter else 2
    mix, constant = _lifted(ctrl.mix, 2), _lifted(ctrl.constant, 1)

    def times_mix(gamma, vector=False):
        """``gamma @ mix`` (n, p, batch), or ``gamma @ constant`` (n, batch)."""
        if vector:
            return sum(gamma[:, k] * constant[k] for k in range(m))
        return sum(gamma[:, k, None] * mix[k][None] for k in range(m))

    # The plant's drive over a step, from the data of the delayed signal
    # (_hold_data): sum_d on_data[d] d + gamma_r, with w = mix sigma + constant r
    # (whose slope is mix sigma').
    from_data = [times_mix(a) for a in on_data]
    constant_start, constant_end = times_mix(on_data[0], True), times_mix(on_data[1], True)

    ratio = _fractional_delay(plant.delay, h, dtype)
    if cfg.aligned:
        # Every delay is a whole number of steps (the configuration checked).
        whole_up = whole_down = jnp.round(ratio).astype(jnp.int32)
    else:
        whole_up = jnp.ceil(ratio).astype(jnp.int32)
        whole_down = jnp.floor(ratio).astype(jnp.int32)
    theta_start = whole_up - ratio
    theta_end = 1.0 + whole_down - ratio
    if not _compatible(size, cfg.substeps):
        raise ValueError(f"block {size} must be a multiple or a divisor of substeps {cfg.substeps}")
    ring_blocks = -(-cfg.buffer_length // size)
    ring_rows = ring_blocks * size
    offsets = jnp.arange(size, dtype=jnp.int32)

    def rows_of(start, whole):
        """The ring rows of the steps ``whole`` steps before the block's, and
        whether they are after the setpoint step (1) or before it (0)."""
        earlier = (start + offsets)[:, None] - whole
        return earlier % ring_rows, (earlier >= 0).astype(dtype)

    def fetch(line, index):
        """The stored signals the block ``index`` reads, from the updated line."""
        if cfg.slots:
            return (tuple(lax.dynamic_index_in_dim(r, index % cfg.slots, 0, keepdims=False) for r in line),)
        rows, _ = rows_of(index * size, whole_up)
        sets = [tuple(_gather_rows(r, rows) for r in line)]
        if not cfg.aligned:
            rows, _ = rows_of(index * size, whole_down)
            sets.append(tuple(_gather_rows(r, rows) for r in line))
        return tuple(sets)

    def delayed(fetched, index, after):
        """The signals ``L`` before both ends of each step of the block,
        (block, batch) each, for the Hermite model their slopes there (else
        empty), and whether those times follow the setpoint step (given, for
        a delay of whole blocks, as ``after``)."""
        if cfg.slots:
            values, slopes = fetched[0][:p], fetched[0][p:]
            starts, ends = [v[:size] for v in values], [v[1:] for v in values]
            return starts, ends, [v[:size] for v in slopes], [v[1:] for v in slopes], after, after
        _, after_start = rows_of(index * size, whole_up)
        _, after_end = rows_of(index * size, whole_down)
        if cfg.aligned:
            f = fetched[0]
            return f[:p], f[p : 2 * p], f[2 * p : 3 * p], f[3 * p :], after_start, after_end
        first, second = fetched
        starts = [a + theta_start * (b - a) for a, b in zip(first[:p], first[p:], strict=True)]
        ends = [a + theta_end * (b - a) for a, b in zip(second[:p], second[p:], strict=True)]
        return starts, ends, [], [], after_start, after_end

    if size % cfg.substeps == 0:
        sample_rows, blocks_per_sample = list(range(0, size, cfg.substeps)), 1
    else:
        sample_rows, blocks_per_sample = [0], cfg.substeps // size
    last_node = (cfg.n_samples - 1) * cfg.substeps
    full_blocks = last_node // size
    final_rows = sample_rows[: (last_node % size) // cfg.substeps + 1]

    observed_rows = (size + 1) * n_observed

    def mixed(k, values):
        """Component ``k`` of ``mix values``: of ``w'`` for the signals' slopes."""
        return sum(mix[k, q] * values[q] for q in range(p))

    def delayed_w(k, signals, after):
        """Component ``k`` of ``w = mix sigma + constant r`` from delayed signals."""
        return mixed(k, signals) + constant[k] * after

    def node_slopes(observed, w, echoed):
        """The stored signals' slopes at some of the block's nodes from their
        ``observed`` part ``P F xi``, the delayed signal ``w`` and the delayed
        output slope ``echoed`` there."""
        return [
            jnp.clip(
                observed[q]
                + sum(slope_g[q, k] * w[k] for k in range(m))
                + slope_r[q]
                + (ctrl.echo * echoed if q == 0 else 0.0),
                -slope_bound,
                slope_bound,
            )
            for q in range(p)
        ]

    slope_bound = STATE_BOUND / h

    def block_step(carry: _BlockCarry, index, rows_used, rows_inside=size, after=None, steps_inside=size):
        if cfg.slots == 1:
            # A delay of one block: the previous block's map output holds this
            # block's first state and the delayed continuous signals.
            previous, y_nodes = carry.state, carry.fetched[0][0]
            state = jnp.clip(previous[observed_rows:], -STATE_BOUND, STATE_BOUND)
            nodes = [
                jnp.clip(previous[q * (size + 1) : (q + 1) * (size + 1)], -STATE_BOUND, STATE_BOUND)
                for q in range(1, p)
            ]
            fetched = ((y_nodes, *nodes, *carry.fetched[0][1:]),)
        else:
            state, fetched = carry.state, carry.fetched
        sig_start, sig_end, dsig_start, dsig_end, after_start, after_end = delayed(fetched, index, after)
        if cfg.integrals or trajectory_slope:
            # The delayed controller signal at both ends of each step.
            w_start = [delayed_w(k, sig_start, after_start) for k in range(m)]
            w_end = [delayed_w(k, sig_end, after_end) for k in range(m)]
        drive_data = [sig_start, sig_end, dsig_start, dsig_end][: len(from_data)]
        drive = [
            sum(f[i, q] * d[q] for f, d in zip(from_data, drive_data, strict=True) for q in range(p))
            + constant_start[i] * after_start
            + constant_end[i] * after_end
            + gamma_r[i]
            for i in range(n)
        ]  # the plant's drive over each step, (block, batch) per state component
        inputs = jnp.concatenate([state, *drive])
        if shared_plant:
            out = jnp.dot(transfer[:, :, 0], inputs, precision=lax.Precision.HIGHEST)
        else:
            out = sum(transfer[:, c] * inputs[c] for c in range(inputs.shape[0]))
        seen = jnp.reshape(out[:observed_rows], (n_observed, size + 1, batch))
        if hermite:
            slope_start = node_slopes(seen[p : 2 * p, :size], w_start, dsig_start[0])
            slope_end = node_slopes(seen[p : 2 * p, 1:], w_end, dsig_end[0])
        # The output is held within the divergence bound (which it reaches only
        # when the response diverges), the other signals within STATE_BOUND.
        others = [jnp.clip(seen[q], -STATE_BOUND, STATE_BOUND) for q in range(1, p)]
        if cfg.slots:
            # With a delay of whole blocks the output jumps only at a block's
            # first node, so it too is kept once per node: its right limits,
            # and at the block's last node the left one (the next block's
            # first node keeps the right one).
            y_nodes = seen[0]
            if not cfg.has_filter:
                y_nodes = y_nodes + ctrl.echo * fetched[0][0] + ctrl.echo_constant * after_start
            y_nodes = jnp.clip(y_nodes, -DIVERGENCE_BOUND, DIVERGENCE_BOUND)
            stored = [y_nodes] + others
            if hermite:
                # Once per node as the output: right limits, the last node's left one.
                stored += [jnp.concatenate([a, b[-1:]]) for a, b in zip(slope_start, slope_end, strict=True)]
            y_start, y_end = y_nodes[:size], y_nodes[1:]
        else:
            y_start, y_end = seen[0, :size], seen[0, 1:]
            if not cfg.has_filter:
                y_start = y_start + ctrl.echo * sig_start[0] + ctrl.echo_constant * after_start
                y_end = y_end + ctrl.echo * sig_end[0] + ctrl.echo_constant * after_end
            y_start, y_end = (jnp.clip(v, -DIVERGENCE_BOUND, DIVERGENCE_BOUND) for v in (y_start, y_end))
            stored = [y_start] + [v[:size] for v in others] + [y_end] + [v[1:] for v in others]
            if hermite:
                stored += slope_start + slope_end
        signals_now = [y_start] + [v[:size] for v in others]
        if cfg.slots == 1:
            line, fetched = carry.line, ((stored[0], *stored[p:]),)
        elif cfg.slots:
            slot = index % cfg.slots
            line = tuple(
                lax.dynamic_update_index_in_dim(r, s, slot, 0) for r, s in zip(carry.line, stored, strict=True)
            )
            fetched = fetch(line, index + 1)
        else:
            row = (index % ring_blocks) * size
            line = tuple(lax.dynamic_update_slice_in_dim(r, s, row, 0) for r, s in zip(carry.line, stored, strict=True))
            fetched = fetch(line, index + 1)

        # A response diverges when its output reaches the bound; a NaN (only
        # from absurd gains) counts as beyond it. The penalty then replaces its sums.
        y = stored[0]
        beyond = sum(jnp.where(jnp.abs(y[j]) < DIVERGENCE_BOUND, 0.0, 1.0) for j in range(rows_inside))
        if cfg.grid:
            # A member's nodes after its last part's start do not count.
            beyond = beyond * (index <= whole_steps)
        sample_time = (index // blocks_per_sample).astype(dtype) * (cfg.dt * size * blocks_per_sample / cfg.substeps)
        weight = 1.0 if blocks_per_sample == 1 else (index % blocks_per_sample == 0).astype(dtype)
        errors = [level - y[j] for j in rows_used]
        last = carry.last
        if cfg.integrals:
            nodes = [level - v for v in (y_start, y_end)]
            start_time = index.astype(dtype) * (size * h)
            w_data = [w_start, w_end]
            if hermite:
                w_data += [[mixed(k, slopes) for k in range(m)] for slopes in (dsig_start, dsig_end)]
            step_sums = _dead_time_step_sums(step_rows, seen, nodes, w_data, start_time, h, steps_inside)
            if cfg.grid:
                # A member's whole steps; the part of one that its horizon
                # ends in is kept, to be integrated after the scan.
                inside = (index < whole_steps).astype(dtype)
                step_sums = [inside * a for a in step_sums]
                now = (_step_data(seen, w_data, size)[:, 0], nodes[0][0])
                last = tuple(jnp.where(index == whole_steps, a, b) for a, b in zip(now, carry.last, strict=True))
            elif tail_rows is not None and steps_inside < size:
                # The horizon's last, partial step: the final block's only.
                tail_start = start_time + steps_inside * h
                data = _step_data(seen, w_data, size)[:, steps_inside]
                last_part = _dead_time_tail_sums(tail_rows, data, nodes[0][steps_inside], tail_start, cfg.tail * h)
                step_sums = [a + b for a, b in zip(step_sums, last_part, strict=True)]
        else:
            times = [sample_time + j // cfg.substeps * cfg.dt for j in rows_used]
            step_sums = [
                weight * sum(e * e for e in errors),
                weight * sum(jnp.abs(e) for e in errors),
                weight * sum(t * jnp.abs(e) for t, e in zip(times, errors, strict=True)),
                weight * sum(t * e * e for t, e in zip(times, errors, strict=True)),
            ]
        ise, iae, itae, itse = step_sums
        squares, absolutes = carry.squares + paired(ise, itse), carry.absolutes + paired(iae, itae)
        # Bounded instead of frozen: a state this large has long taken y past
        # the divergence bound, and a clip costs no pass over the block's outputs.
        if cfg.slots == 1:
            state = out
        else:
            state = jnp.clip(out[observed_rows:], -STATE_BOUND, STATE_BOUND)
        carry = _BlockCarry(state, line, fetched, squares, absolutes, carry.beyond + beyond, last)
        if not cfg.with_trajectory:
            return carry, errors[-1]
        # w = mix sigma + constant at the start of each step (t >= 0: r = 1);
        # the load, which is not the controller's, is left out.
        u = sum(mix[0, q] * signals_now[q] for q in range(p)) + level * constant[0]
        if trajectory_slope:
            # The regular part of the control signal: the impulses of an ideal
            # derivative at the jumps of the error are not representable.
            if hermite:
                slope = slope_start[0]
            else:
                dy = _lifted(loop.dy, 1)
                slope = (
                    seen[p, :size]
                    + sum(slope_g[0, k] * w_start[k] for k in range(m))
                    + slope_r[0]
                    + sum(dy[k] * (w_end[k] - w_start[k]) for k in range(m)) / h
                )
            u = u - gains[:, 2] * slope
        return carry, (jnp.stack([y[j] for j in rows_used]), jnp.stack([u[j] for j in rows_used]))

    if cfg.slots == 1:
        state = jnp.zeros((observed_rows + n, batch), dtype)
        line, fetched = (), (tuple(jnp.zeros((size + 1, batch), dtype) for _ in range(1 + p * hermite)),)
    elif cfg.slots:
        state = jnp.zeros((n, batch), dtype)
        line = tuple(jnp.zeros((cfg.slots, size + 1, batch), dtype) for _ in range(p * (1 + hermite)))
        fetched = (tuple(v[0] for v in line),)
    else:
        state = jnp.zeros((n, batch), dtype)
        line = tuple(jnp.zeros((ring_rows, batch), dtype) for _ in range(2 * p * (1 + hermite)))
        fetched = fetch(line, 0)
    zero = jnp.zeros((batch,), dtype)
    # The step data of the Hermite model: the observed signals, then w and w'
    # at both ends of the step.
    last = (jnp.zeros((n_observed + 4 * m, batch), dtype), zero) if cfg.grid else ()
    init = _BlockCarry(state, line, fetched, paired(zero, zero), paired(zero, zero), zero, last)

    # A delay of whole blocks reads from before the setpoint step in its first
    # ``slots`` blocks only: two loops, each knowing which it is.
    split = min(cfg.slots, full_blocks) if cfg.slots else full_blocks
    spans = [(0, split, 0.0 if cfg.slots else None)] + ([(split, full_blocks, 1.0)] if cfg.slots else [])
    spans = [span for span in spans if span[1] > span[0]]
    if cfg.with_trajectory:
        pieces = []
        for first, stop, after in spans:

            def scanned(carry, index, after=after):
                return block_step(carry, index, sample_rows, after=after)

            init, piece = lax.scan(scanned, init, jnp.arange(first, stop, dtype=jnp.int32))
            pieces.append(piece)
        outputs = [jnp.concatenate([piece[k] for piece in pieces]) for k in range(2)]
    else:
        for first, stop, after in spans:
            # The loop's own counter as the block index: no per-step slice of an index array.
            init = lax.fori_loop(
                first, stop, lambda index, c, after=after: block_step(c, index, sample_rows, after=after)[0], init
            )
    final_after = None if not cfg.slots else float(full_blocks >= cfg.slots)
    carry, last = block_step(
        init, jnp.asarray(full_blocks, jnp.int32), final_rows, last_node % size + 1, final_after, last_node % size
    )
    if cfg.with_trajectory:

        def samples(full, tail):
            return jnp.concatenate([jnp.reshape(full, (-1, batch))[::blocks_per_sample], tail])

        output, control = samples(outputs[0], last[0]), samples(outputs[1], last[1])
        last_error = level - output[-1]
    else:
        output = control = None
        last_error = last
    # Node 0 reads only the time before the step, when nothing is applied: a
    # delay of at least one internal step keeps y(0+) = 0.
    first_error = jnp.full((batch,), level, dtype)
    squares, absolutes = carry.squares, carry.absolutes
    if cfg.grid:
        data, e0 = carry.last
        ise, iae, itae, itse = _dead_time_tail_sums(tail_rows, data, e0, whole_steps.astype(dtype) * h, tail * h)
        squares, absolutes = squares + paired(ise, itse), absolutes + paired(iae, itae)
    sums = unpaired(squares, absolutes)
    diverged = carry.beyond > 0
    if cfg.grid:
        diverged = diverged | grid.outside
    return _result(sums, first_error, last_error, diverged, output, control, cfg)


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


def simulate_digital(gains, plant, opts, cfg: LoopConfig) -> LoopResult:
    """Sampled-data PID with actuator limits, plant and delay exact between steps."""
    batch = gains.shape[0]
    h = cfg.dt / cfg.substeps
    level = setpoint_level(cfg)

    def plant_setup(p):
        a_p, b_p, c_p = delayed_plant(p, cfg.delay_model, cfg.pade_order)
        if cfg.delay_model == "exact":
            ratio = _fractional_delay(p.delay, h, a_p.dtype)
        else:
            ratio = jnp.zeros((), a_p.dtype)
        whole = jnp.floor(ratio)
        fraction = ratio - whole
        phi, _ = _zoh(a_p, b_p, h)
        _, gamma_first = _zoh(a_p, b_p, fraction * h)
        phi_second, gamma_second = _zoh(a_p, b_p, (1.0 - fraction) * h)
        rows = None
        if cfg.integrals:
            # int y and int s y over a step in (x0, v_old, v_new - v_old):
            # the input is v_old throughout, plus the change from fraction h on.
            whole_first, whole_moment = _output_integrals(a_p, b_p, c_p, h)
            tau = (1.0 - fraction) * h
            late_first, late_moment = _output_integrals(a_p, b_p, c_p, tau)
            late = jnp.stack([late_first[-1], fraction * h * late_first[-1] + late_moment[-1]])
            rows = (jnp.stack([whole_first, whole_moment]), late)
        return phi, phi_second @ gamma_first, gamma_second, c_p, whole.astype(jnp.int32), rows

    phi, gamma_old, gamma_new, c_p, whole, rows = _map(plant_setup, plant)
    dtype = gains.dtype
    kp, ki, kd = gains[:, 0], gains[:, 1], gains[:, 2]
    b, c = _options(opts, dtype)
    tf = jnp.asarray(opts["filter_time"], dtype) if cfg.has_filter else jnp.zeros((), dtype)
    decay = tf / (tf + h)
    slope_gain = kd / (tf + h)
    u_min = jnp.asarray(opts["u_min"], dtype)
    u_max = jnp.asarray(opts["u_max"], dtype)
    if "tracking_time" in opts:
        tracking = jnp.asarray(opts["tracking_time"], dtype)
    else:
        safe_ki = jnp.where(ki > 0, ki, 1.0)
        tracking = jnp.where(
            (kd > 0) & (ki > 0), jnp.sqrt(jnp.abs(kd) / safe_ki), jnp.where(ki > 0, jnp.abs(kp) / safe_ki, 1.0)
        )
        tracking = jnp.maximum(tracking, h)
    nb = cfg.buffer_length

    def fine_step(carry: _DigitalCarry):
        k = carry.step
        y, out_of_bounds = _bounded(dot(c_p, carry.state))
        diverged = carry.diverged | out_of_bounds
        error = level - y
        error_c = c * level - y
        derivative = decay * carry.derivative + slope_gain * (error_c - carry.previous_error_c)
        unsaturated = kp * (b * level - y) + carry.integral + derivative
        u = jnp.clip(unsaturated, u_min, u_max)
        # The load adds to the actuator's output, after its limits.
        buffer = lax.dynamic_update_index_in_dim(carry.buffer, u + (1.0 - level), k % nb, 0)
        v_old = _read(buffer, (k - whole - 1) % nb)
        v_new = _read(buffer, (k - whole) % nb)
        advanced = matvec(phi, carry.state) + _column(gamma_old) * v_old + _column(gamma_new) * v_new
        state = jnp.where(diverged, carry.state, advanced)
        if cfg.antiwindup == "clamping":
            pushing = (u != unsaturated) & (jnp.sign(ki * error) == jnp.sign(unsaturated - u))
            integral = carry.integral + jnp.where(pushing, 0.0, h * ki * error)
        else:
            integral = carry.integral + h * (ki * error + (u - unsaturated) / tracking)
        sums = carry.sums
        if cfg.integrals:
            # The last sample's steps run past the horizon: not integrated.
            inside = k < (cfg.n_samples - 1) * cfg.substeps
            step_sums = _digital_step_sums(rows, carry.state, state, (v_old, v_new), c_p, level, k, h)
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
        jnp.zeros(batch, bool),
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


SIMULATORS = {
    "rational": simulate_rational,
    "dead_time": simulate_dead_time,
    "digital": simulate_digital,
}
