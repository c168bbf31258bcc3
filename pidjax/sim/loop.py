"""Closed-loop step responses of one controller on one plant: what the
three kernels share (the static configuration of a simulation, its results,
the closed-loop matrices, the running sums of the indices, and the helpers
that the dead-time and sampled-data kernels both use).

Three discretisations, one module each; the per-controller set-up
(closed-loop matrices) is written for one controller and vmapped, and the
time loops run batch-last over the whole flat batch (see
``pidjax.sim.linalg`` for why):

* ``pidjax.sim.rational``: no actuator limits and a rational delay model (or
  no delay), discretised exactly at the sample time.
* ``pidjax.sim.dead_time``: no actuator limits and a true dead time, on an
  internal grid that holds the delay, with a delay line of past signals.
* ``pidjax.sim.digital``: actuator limits, the PID as a sampled-data
  controller.

``pidjax.sim.kernels`` names them by ``LoopConfig.path``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from pidjax.models.delay import approximant
from pidjax.models.linear import direct_term
from pidjax.sim.linalg import batch_last, dense_expm, solve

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
    # The dead-time kernel: the batch comes in runs of this many consecutive
    # members that share a plant (see ``pidjax.analysis.evaluation._chunked``).
    plant_runs: int = 1
    # Some plant of the batch has a direct term (a proper plant, with a
    # filter): behind a true dead time its output then echoes all of the
    # controller's stored signals, not only an ideal derivative's output.
    direct: bool = False
    # The digital kernel: internal steps per controller sample (1: the
    # controller runs at the internal step), and its integral's and
    # derivative's discretisation (see pidjax.models.controller).
    controller_steps: int = 1
    sampled: bool = False  # the controller has a sample time of its own
    integral_method: str = "forward"
    derivative_method: str = "backward"

    @property
    def controller_period(self) -> float:
        """The controller's step (s): its sample time, or the internal step."""
        return self.dt / self.substeps * self.controller_steps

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
    """(A, B, C, D) of plant times delay approximant, input at the approximant.

    A zero delay replaces the approximant by an unexcited dummy state and a
    unit feedthrough, so ``delay = 0`` is exact in every model. ``D`` is the
    plant's direct term times the approximant's (0 for a strictly proper plant).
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
    d_g = jnp.asarray(direct_term(plant), dtype)
    n_g = a_g.shape[0]
    a_p = jnp.block([[a_g, jnp.outer(b_g, c_d)], [jnp.zeros((n_d, n_g), dtype), a_d]])
    b_p = jnp.concatenate([b_g * d_d, b_d])
    c_p = jnp.concatenate([c_g, d_g * c_d])
    return a_p, b_p, c_p, d_g * d_d


class ClosedLoop(NamedTuple):
    """Continuous closed loop ``xi' = F xi + f r``, ``y = cy xi + direct r``,
    ``u = ku xi + kr r``."""

    f_matrix: jnp.ndarray
    f_vector: jnp.ndarray
    cy: jnp.ndarray
    ku: jnp.ndarray
    kr: jnp.ndarray
    initial: jnp.ndarray  # xi(0+), after the derivative impulse of the step
    well_posed: jnp.ndarray  # 1 + Kd C B > 0 for an ideal derivative
    direct: jnp.ndarray  # the output's part that the step passes straight through


def closed_loop(gains, a_p, b_p, c_p, d_p, opts, has_filter: bool, load: bool = False) -> ClosedLoop:
    """Closed loop of a PID and a proper plant (A, B, C, D), for t > 0.

    With an ideal derivative the control law ``u = ... + Kd (c r' - C x')``
    contains ``C B u`` itself; solving for ``u`` divides by ``1 + Kd C B``, and
    the setpoint impulse ``Kd c delta(t)`` moves the state to
    ``B Kd c / (1 + Kd C B)`` at ``t = 0+``. The plant's direct term ``D``
    needs a filter (with an ideal derivative the loop is improper): the
    controller's direct term ``Kp + Kd / filter_time`` and ``D`` close an
    algebraic loop, solved by dividing by ``1 + (Kp + Kd / filter_time) D``.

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
        # The controller's direct term, through which the plant's closes a loop.
        k_inf = kp + kd / tf
        den = 1.0 + k_inf * d_p
        # As for an ideal derivative: at 1 + Kc D <= 0 a pole has passed
        # through infinity (any unmodelled lag puts it in the right half plane).
        well_posed = den > 0
        den = jnp.where(jnp.abs(den) > 1e-12, den, 1e-12)
        load_step = 1.0 if load else 0.0
        setpoint = 1.0 - load_step
        ku_x = -k_inf * c_p / den
        ku = jnp.concatenate([ku_x, jnp.stack([ki, -kd / tf]) / den])
        kr = ((zero if load else kp * b + kd * c / tf) - k_inf * d_p * load_step) / den
        # y = cy xi + direct: the plant's output with u substituted.
        cy = jnp.concatenate([c_p, jnp.zeros(2, dtype)]) + d_p * ku
        direct = d_p * (kr + load_step)
        f_matrix = jnp.block(
            [
                [a_p + jnp.outer(b_p, ku_x), (b_p * ki / den)[:, None], (-b_p * kd / tf / den)[:, None]],
                [-cy[None, :]],
                [-cy[None, :] / tf - jnp.zeros((1, n + 2), dtype).at[0, n + 1].set(1.0 / tf)],
            ]
        )
        f_vector = jnp.concatenate(
            [b_p * (kr + load_step), jnp.stack([setpoint - direct, (setpoint * c - direct) / tf])]
        )
        initial = jnp.zeros(n + 2, dtype)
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
        direct = zero
    return ClosedLoop(f_matrix, f_vector, cy, ku, kr, initial, well_posed, direct)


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


# The options that the plant's side of a kernel involves (the filter), as
# opposed to the controller's.
PLANT_OPTIONS = ("filter_time", "derivative_setpoint_weight")


def plant_groups(plant, batch: int) -> int:
    """``G`` where the plant's batched leaves are ``(G,)`` for a ``batch`` of
    ``G`` equal runs of members that share a plant (member ``j`` on plant
    ``j // (batch / G)``, see ``pidjax.analysis.evaluation._chunked``); 0
    where the batch shares the plant or has one per member."""
    sizes = {jnp.shape(v)[0] for v in jax.tree_util.tree_leaves(plant) if jnp.ndim(v)}
    if not sizes or sizes == {batch}:
        return 0
    (groups,) = sizes
    return groups


def per_member_plant(plant, batch: int):
    """A plant of :func:`plant_groups` runs with its leaves repeated per member."""
    groups = plant_groups(plant, batch)
    if not groups:
        return plant
    return jax.tree_util.tree_map(lambda v: jnp.repeat(v, batch // groups) if jnp.ndim(v) else v, plant)


def rational_closed_loop(gains, plant, opts, cfg: LoopConfig) -> ClosedLoop:
    """The closed loop of one controller with the configured rational delay model."""
    a_p, b_p, c_p, d_p = delayed_plant(plant, cfg.delay_model, cfg.pade_order)
    return closed_loop(gains, a_p, b_p, c_p, d_p, opts, cfg.has_filter, cfg.load)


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


def residual_tolerance(dtype) -> float:
    """The largest relative residual of a usable equilibrium (the kernels'
    deviation bases): 1e-10 in float64, a thousand rounding units where that
    is coarser (float32's solve never gets below 1e-10, and its settled
    errors need the equilibrium basis the most)."""
    return max(1e-10, 1e3 * float(jnp.finfo(dtype).eps))


def equilibrium(matrix, vector):
    """``(x, usable)``: the rest point ``matrix x + vector = 0`` of a loop,
    and whether it is one (a finite solution within
    :func:`residual_tolerance`; without integral action ``matrix`` is
    singular). Whether it is usable is found without a gradient; the system
    is then solved again with a regular stand-in where it is not, so that
    neither the value (0 there) nor the gradient sees the singular solve's
    infinities."""
    m, v = lax.stop_gradient((matrix, vector))
    x = solve(m, -v)
    residual = m @ x + v
    scale = jnp.max(jnp.abs(m)) * jnp.max(jnp.abs(x)) + jnp.max(jnp.abs(v))
    usable = jnp.all(jnp.isfinite(x)) & (jnp.max(jnp.abs(residual)) <= residual_tolerance(scale.dtype) * scale)
    stand_in = jnp.eye(m.shape[0], dtype=m.dtype)
    x = solve(jnp.where(usable, matrix, stand_in), jnp.where(usable, -vector, 0.0))
    return jnp.where(usable, x, 0.0), usable


def whole_steps_tolerance(dtype) -> float:
    """Relative distance from a whole number of steps that counts as whole: a
    few units of the delay's own precision (a float32 0.1 s is 1.5e-8 off)."""
    return max(1e-9, 4.0 * float(jnp.finfo(dtype).eps))


def _fractional_delay(delay, h, dtype):
    """``delay / h``, snapped to a whole number of steps when within rounding."""
    ratio = jnp.asarray(delay, dtype) / h
    nearest = jnp.round(ratio)
    close = jnp.abs(ratio - nearest) <= whole_steps_tolerance(dtype) * jnp.maximum(1.0, ratio)
    return jnp.where(close, nearest, ratio)


def _column(v):
    """A vector shared by the batch, ``(n,)``, as ``(n, 1)``; a batched one as is."""
    return jnp.reshape(v, (v.shape[0], -1))


def _read(buffer, node):
    """``buffer[node]`` along the first axis; ``node`` shared or per member."""
    if jnp.ndim(node) == 0:
        return lax.dynamic_index_in_dim(buffer, node, 0, keepdims=False)
    index = jnp.reshape(node, (1,) * (buffer.ndim - 1) + node.shape)
    return jnp.take_along_axis(buffer, index, axis=0)[0]


def _lifted(a, dims):
    """``a`` with its batch axis last, of length 1 where the batch shares it."""
    return jnp.reshape(a, a.shape[:dims] + (-1,))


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
