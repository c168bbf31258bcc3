"""The dead-time kernel: no actuator limits and a true dead time.

The plant and the controller's integrator (and derivative filter) are
integrated exactly over an internal step ``h = dt / substeps``; only the
delayed controller signal is interpolated, linearly, from a buffer of the
past signals it is formed from (output, integrator, filter state). An ideal
derivative is moved through the plant, so its impulses at the setpoint step
and at every multiple of the delay are represented exactly as jumps of the
output; so is a proper plant's direct term ``D``, through which the output
echoes the controller's output a delay earlier (the integrator's and the
filter's stored values included); the buffer keeps both one-sided limits of
the output at every internal node so that those jumps are not smeared when
the delay is a whole number of steps. The scan advances a block of internal steps at a time, no
longer than the shortest delay, so a block's delayed inputs all come from
earlier blocks. The integrals, where the delays are whole numbers of steps,
take the cubic Hermite of the delayed signal; where no grid of the batch
divides every delay, each member runs on a grid of its own, ``h = L / n``
(``LoopConfig.grid``). How the past is stored and read, the delay line, is
one of three strategies of ``pidjax.sim.delay_line``. In float32 the kernel
carries the loop's deviation from its equilibrium after the step (see
``_Equilibrium``), so that the settled error keeps its digits; float64
keeps the absolute coordinates, its rounding unit (1e-16) far below the
discretisation's own error.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from pidjax.models.linear import direct_term
from pidjax.sim.delay_line import BlockRing, Delayed, LineShape, PreviousBlock, StepRing
from pidjax.sim.linalg import dense_expm, matmul, solve
from pidjax.sim.loop import (
    DIVERGENCE_BOUND,
    PLANT_OPTIONS,
    STATE_BOUND,
    LoopConfig,
    LoopResult,
    _column,
    _fractional_delay,
    _integral_rows,
    _lifted,
    _map,
    _options,
    _result,
    paired,
    per_member_plant,
    plant_groups,
    setpoint_level,
    unpaired,
    whole_steps_tolerance,
)
from pidjax.sim.loop import equilibrium as rest_point
from pidjax.sim.quadrature import (
    absolute_integrals,
    squared_integrals,
)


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


def dead_time_plant(plant, opts, has_filter: bool, load: bool = False, direct: bool = False) -> DeadTimeLoop:
    """The gain-free part of the dead-time loop: plant, integrator, filter.

    For the load step ``r = 0``: nothing but the delayed drive enters. With
    ``direct`` the plant's direct term ``D`` passes the delayed drive
    straight to the output, ``y = C x + D w[0](t-L)``, and so into the
    integrator's and the filter's inputs.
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
        if direct:
            d = jnp.asarray(direct_term(plant), dtype)
            drive = jnp.concatenate([b_in, jnp.stack([-d, -d / tf])])
            g_matrix = jnp.stack([drive, jnp.zeros(n + 2, dtype)], axis=1)
            dy = jnp.stack([d, jnp.zeros((), dtype)])
        else:
            g_matrix = jnp.concatenate([jnp.stack([b_in, jnp.zeros(n, dtype)], axis=1), jnp.zeros((2, 2), dtype)])
            dy = jnp.zeros(2, dtype)
        g_setpoint = jnp.concatenate([jnp.zeros(n, dtype), jnp.stack([jnp.ones((), dtype), c / tf])])
        cy = jnp.concatenate([c_out, jnp.zeros(2, dtype)])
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
    derivative, or through a plant's direct term, ``y`` carries the echo of
    the past signals, ``y = (cy xi) + echo . sigma(t-L) + echo_constant r(t-L)``.
    """

    mix: jnp.ndarray  # (m, p)
    constant: jnp.ndarray  # (m,)
    echo: jnp.ndarray  # (p,)
    echo_constant: jnp.ndarray


def echoed_signals(has_filter: bool, direct: bool) -> tuple:
    """The stored signals that the output echoes a dead time later: the
    output itself behind an ideal derivative (``Kd C B``), every one of them
    through a plant's direct term (``D w[0]``), none otherwise."""
    if not has_filter:
        return (0,)
    return (0, 1, 2) if direct else ()


def dead_time_controller(
    gains, plant, opts, has_filter: bool, load: bool = False, direct: bool = False
) -> DeadTimeController:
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
        if not direct:
            return DeadTimeController(mix, constant, jnp.zeros(3, dtype), zero)
        # y = C x + D w[0](t-L): the drive's mix and constant, times D.
        d = jnp.asarray(direct_term(plant), dtype)
        return DeadTimeController(mix, constant, d * mix[0], d * constant[0])
    cb = c_out @ b_in
    mix = jnp.stack([jnp.stack([-kp, ki]), jnp.stack([-kd, zero])])
    echo = jnp.stack([-cb * kd, zero])
    if load:
        return DeadTimeController(mix, jnp.stack([1.0 + zero, zero]), echo, zero)
    constant = jnp.stack([kp * b, kd * c])
    return DeadTimeController(mix, constant, echo, cb * kd * c)


def dead_time_signals(loop: DeadTimeLoop, has_filter: bool):
    """``P`` (p, n): ``P xi`` are the stored signals before the output's echo,
    the output, the integrator and with a filter its state."""
    n = loop.cy.shape[0]
    states = [n - 2, n - 1] if has_filter else [n - 1]
    return jnp.stack([loop.cy] + [jnp.zeros(n, loop.cy.dtype).at[i].set(1.0) for i in states])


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
    state; for a higher order the plant's other states are observed too:
    all but the one the output involves most (for a plant made of the three
    families' states, the last), so that with the output they span the plant.
    """
    dtype = loop.f_matrix.dtype
    n, m = loop.g_matrix.shape
    n_plant = n - (signals.shape[0] - 1)
    others = jnp.arange(n_plant - 1)
    if n_plant > 1:
        # The last of the largest entries, as the families' output is their last state.
        seen_most = n_plant - 1 - jnp.argmax(jnp.abs(loop.cy[:n_plant][::-1]))
        others = others + (others >= seen_most)
    completion = jnp.eye(n, dtype=dtype)[others]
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


class _DeadTimeSetup(NamedTuple):
    """What every block of the dead-time kernel uses, set up once per call:
    the block's map, the controller's mix of the stored signals, the
    in-step model of the delayed signal and the indices' rows."""

    cfg: LoopConfig
    gains: jnp.ndarray
    batch: int
    size: int  # internal steps per block
    h: object  # the internal step: a float, or (batch,) on members' own grids
    level: float  # the setpoint after the step
    hermite: bool  # the integrals' cubic Hermite in-step model
    trajectory_slope: bool  # the output's slope is observed, for the control signal
    loop: DeadTimeLoop
    n_observed: int
    observed_rows: int  # rows of observed signals in the block map's output
    transfer: jnp.ndarray  # the block map (see _observed_transfer)
    shared_plant: bool
    # G where the batch is G runs of members that share a plant (member j on
    # plant j // (batch / G)), and the block map is a product per plant; else 0.
    groups: int
    # What the delayed drive and the setpoint add to the stored signals'
    # slopes (the setpoint's part, as gamma_r's, zero where the deviation
    # basis is used: the equilibrium balances it).
    slope_g: jnp.ndarray
    slope_r: jnp.ndarray
    ctrl: DeadTimeController
    n: int  # plant and controller states
    m: int  # components of the delayed signal w
    p: int  # stored signals
    mix: jnp.ndarray  # w = mix sigma + constant r
    constant: jnp.ndarray
    from_data: list  # the plant's drive over a step from each datum of w
    constant_start: jnp.ndarray
    constant_end: jnp.ndarray
    gamma_r: jnp.ndarray
    step_rows: _DeadTimeStepRows | None
    tail_rows: _DeadTimeStepRows | None
    grid: object  # MemberGrid on members' own grids, else ()
    blocks_per_sample: int
    slope_bound: object
    echoed: tuple  # the stored signals the output echoes (see echoed_signals)
    # The deviation basis (see _Equilibrium), or None where the kernel runs in
    # absolute coordinates; then error_level is the setpoint and u_offset its
    # part of the control signal.
    equilibrium: object
    error_level: object
    u_offset: object


def _plant_setup(p, o, cfg: LoopConfig, h, hermite: bool, trajectory_slope: bool, level, dtype):
    """One member's plant side of the kernel (vmapped where the batch does not
    share it): the loop's matrices, what is observed at each node, the
    stored signals' slope terms, the in-step model's discretisation, the
    indices' step rows, and on members' own grids the member's grid."""
    step, tail, grid = h, cfg.tail or None, ()
    if cfg.grid:
        # The member's own step, and the last part of one its horizon ends in.
        grid = member_grid(p.delay, cfg, dtype)
        step, tail = grid.step, grid.tail
        p = p._replace(delay=jnp.zeros((), p.delay.dtype))
    loop = dead_time_plant(p, o, cfg.has_filter, cfg.load, cfg.direct)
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


def _drive_terms(on_data, mix, constant):
    """The plant's drive over a step from the data of the delayed signal
    (:func:`_hold_data`), ``sum_d on_data[d] d + gamma_r``, with ``w = mix
    sigma + constant r`` (whose slope is ``mix sigma'``): ``on_data[d] @ mix``
    (n, p, batch) per datum, and ``on_data[d] @ constant`` (n, batch) at the
    step's start and end."""
    m = mix.shape[0]

    def times_mix(gamma, vector=False):
        if vector:
            return sum(gamma[:, k] * constant[k] for k in range(m))
        return sum(gamma[:, k, None] * mix[k][None] for k in range(m))

    return [times_mix(a) for a in on_data], times_mix(on_data[0], True), times_mix(on_data[1], True)


class _Equilibrium(NamedTuple):
    """Every member's loop at rest after the step, the origin of float32's
    deviation basis: the state ``xi_eq`` (n, batch), the stored signals
    ``sigma_eq`` (p entries of (batch,), the output exactly the setpoint) and
    ``shift``, 1 where the basis is used and 0 where the member has no
    equilibrium (no integral action), which then runs in absolute
    coordinates.

    The kernel then carries ``xi - xi_eq`` and ``sigma - sigma_eq``: they
    decay with the error, where the absolute state settles at O(1) and its
    round-off, a rounding unit of float32 (6e-8), floors the settled error
    ``1 - y`` that the indices integrate (5 % at L = 0.01 over 15 s). The
    past before the step is ``-sigma_eq``, a delayed setpoint ``r - 1``, and
    the setpoint's own drive, which the equilibrium balances, is dropped.
    """

    state: jnp.ndarray
    signals: list
    shift: jnp.ndarray


def _member_equilibrium(g, p, o, cfg: LoopConfig, level):
    """``(xi_eq, sigma_eq, shift)`` of one member (see :class:`_Equilibrium`):
    ``F xi + G w + g r = 0`` with ``w = mix sigma + constant`` and the
    stored signals ``sigma = P xi + echo sigma + echo_constant e_0``, solved
    in two stages, each by the shared rest-point solve
    (``pidjax.sim.loop.equilibrium``, which keeps a singular stage, such as
    no integral action, out of the value and the gradient): first ``sigma =
    S xi + s0``, then ``xi``. Solved as one system in ``(xi, sigma)`` it is
    worse conditioned in float32."""
    loop = dead_time_plant(p, o, cfg.has_filter, cfg.load, cfg.direct)
    ctrl = dead_time_controller(g, p, o, cfg.has_filter, cfg.load, cfg.direct)
    signals = dead_time_signals(loop, cfg.has_filter)
    count, n = signals.shape
    dtype = signals.dtype
    echo = jnp.zeros((count, count), dtype)
    for q in echoed_signals(cfg.has_filter, cfg.direct):
        echo = echo.at[0, q].set(ctrl.echo[q])
    offset = jnp.zeros(count, dtype).at[0].set(ctrl.echo_constant)
    # (I - echo) [S, s0] = [P, echo_constant e_0].
    both, regular = rest_point(jnp.eye(count, dtype=dtype) - echo, -jnp.concatenate([signals, offset[:, None]], axis=1))
    s, s0 = both[:, :n], both[:, n]
    a = loop.f_matrix + loop.g_matrix @ ctrl.mix @ s
    b = loop.g_matrix @ (ctrl.mix @ s0 + ctrl.constant) + loop.g_setpoint
    xi, at_rest = rest_point(a, b)
    sigma = s @ xi + s0
    # An equilibrium near the state bound (integral action all but absent)
    # would be clipped with the first state: absolute coordinates instead.
    usable = regular & at_rest & (lax.stop_gradient(jnp.max(jnp.abs(xi))) < 1e-3 * STATE_BOUND)
    # At rest the integrator's input vanishes: the output is the setpoint
    # exactly, where S xi + s0 carries the solves' round-off.
    sigma = sigma.at[0].set(level)
    return jnp.where(usable, xi, 0.0), jnp.where(usable, sigma, 0.0), usable.astype(dtype)


def _dead_time_setup(gains, plant, opts, cfg: LoopConfig):
    """The kernel's set-up and its delay line (see ``pidjax.sim.delay_line``)."""
    batch = gains.shape[0]
    h = cfg.dt / cfg.substeps
    size = cfg.block
    level = setpoint_level(cfg)

    trajectory_slope = cfg.with_trajectory and not cfg.has_filter
    # The integrals' in-step model of the delayed signal: a cubic Hermite
    # from the stored signals' values and slopes at both ends (fourth order),
    # where the echoes' jumps fall on nodes; linear otherwise.
    hermite = cfg.integrals and cfg.aligned

    # The discretisation does not involve the delay, so a delay sweep of one
    # plant shares it; on members' own grids it does, through their steps.
    plant_setup = partial(
        _plant_setup, cfg=cfg, h=h, hermite=hermite, trajectory_slope=trajectory_slope, level=level, dtype=gains.dtype
    )
    setup_plant = plant if cfg.grid else plant._replace(delay=jnp.zeros((), plant.delay.dtype))
    groups = plant_groups(setup_plant, batch)
    # Runs of members that share a plant set it up once a run: the options it
    # involves must then be shared too.
    plant_opts = {k: opts[k] for k in PLANT_OPTIONS if k in opts} if groups else opts
    setup = _map(plant_setup, setup_plant, plant_opts)
    loop, observe, (slope_g, slope_r), (phi, on_data, gamma_r), (step_rows, tail_rows), grid = setup
    n_observed = observe.shape[0]
    transfer = _observed_transfer(_block_transfer(phi, size), _lifted(observe, 2), size)
    on_data, gamma_r = [_lifted(a, 2) for a in on_data], _lifted(gamma_r, 1)
    slope_g, slope_r = _lifted(slope_g, 2), _lifted(slope_r, 1)
    if groups:
        # All but the block map (a product per plant) per member: the vmapped
        # set-up has every leaf's last axis over the plants.
        per_plant = (loop, on_data, gamma_r, slope_g, slope_r, step_rows, tail_rows, grid)
        loop, on_data, gamma_r, slope_g, slope_r, step_rows, tail_rows, grid = jax.tree_util.tree_map(
            lambda v: jnp.repeat(v, batch // groups, axis=-1), per_plant
        )
    # The delays, which a set-up off the members' own grids leaves out, per member.
    plant = per_member_plant(plant, batch)
    if cfg.grid:
        h = grid.step
    controller = partial(dead_time_controller, has_filter=cfg.has_filter, load=cfg.load, direct=cfg.direct)
    ctrl = _map(controller, gains, plant, opts)
    k_echoed = echoed_signals(cfg.has_filter, cfg.direct)
    dtype = ctrl.mix.dtype
    n, m = on_data[0].shape[:2]
    p = 3 if cfg.has_filter else 2
    mix, constant = _lifted(ctrl.mix, 2), _lifted(ctrl.constant, 1)

    from_data, constant_start, constant_end = _drive_terms(on_data, mix, constant)

    equilibrium, error_level, u_offset = None, level, level * constant[0]
    if dtype == jnp.float32:
        state, sigma, shift = _map(partial(_member_equilibrium, cfg=cfg, level=level), gains, plant, opts)
        equilibrium = _Equilibrium(state, [sigma[q] for q in range(p)], shift)
        # What the equilibrium balances is left out where the basis is used.
        kept = 1.0 - shift
        gamma_r, slope_r, error_level = gamma_r * kept, slope_r * kept, level * kept
        step_rows, tail_rows = (
            None if rows is None else rows._replace(constant=_lifted(rows.constant, 1) * kept)
            for rows in (step_rows, tail_rows)
        )
        u_offset = u_offset + sum(mix[0, q] * equilibrium.signals[q] for q in range(p))

    if not _compatible(size, cfg.substeps):
        raise ValueError(f"block {size} must be a multiple or a divisor of substeps {cfg.substeps}")
    observed_rows = (size + 1) * n_observed
    shape = LineShape(size, p, hermite, k_echoed, observed_rows, n, batch, dtype)
    if cfg.slots == 1:
        line = PreviousBlock(shape)
    elif cfg.slots:
        line = BlockRing(shape, cfg.slots)
    else:
        line = StepRing(shape, cfg.buffer_length, _fractional_delay(plant.delay, h, dtype), cfg.aligned)
    blocks_per_sample = 1 if size % cfg.substeps == 0 else cfg.substeps // size
    setup = _DeadTimeSetup(
        cfg,
        gains,
        batch,
        size,
        h,
        level,
        hermite,
        trajectory_slope,
        loop,
        n_observed,
        observed_rows,
        transfer,
        phi.ndim == 2,
        groups,
        slope_g,
        slope_r,
        ctrl,
        n,
        m,
        p,
        mix,
        constant,
        from_data,
        constant_start,
        constant_end,
        gamma_r,
        step_rows,
        tail_rows,
        grid,
        blocks_per_sample,
        STATE_BOUND / h,
        k_echoed,
        equilibrium,
        error_level,
        u_offset,
    )
    return setup, line


def _mixed(k: _DeadTimeSetup, component, values):
    """Component ``component`` of ``mix values``: of ``w'`` for the signals' slopes."""
    return sum(k.mix[component, q] * values[q] for q in range(k.p))


def _delayed_w(k: _DeadTimeSetup, component, signals, after):
    """Component ``component`` of ``w = mix sigma + constant r`` from delayed signals."""
    return _mixed(k, component, signals) + k.constant[component] * after


def _node_slopes(k: _DeadTimeSetup, observed, w, delayed_slopes):
    """The stored signals' slopes at some of the block's nodes from their
    ``observed`` part ``P F xi``, the delayed signal ``w`` and the delayed
    signals' slopes there (which the output's echo carries)."""
    echo = sum(k.ctrl.echo[q] * delayed_slopes[q] for q in k.echoed)
    return [
        jnp.clip(
            observed[q] + sum(k.slope_g[q, c] * w[c] for c in range(k.m)) + k.slope_r[q] + (echo if q == 0 else 0.0),
            -k.slope_bound,
            k.slope_bound,
        )
        for q in range(k.p)
    ]


def _block_map(k: _DeadTimeSetup, state, delayed: Delayed):
    """The block's map output from its first state and the delayed signals:
    the observed signals at every node, then the last state."""
    drive_data = [delayed.start, delayed.end, delayed.slope_start, delayed.slope_end][: len(k.from_data)]
    drive = [
        sum(f[i, q] * d[q] for f, d in zip(k.from_data, drive_data, strict=True) for q in range(k.p))
        + k.constant_start[i] * delayed.after_start
        + k.constant_end[i] * delayed.after_end
        + k.gamma_r[i]
        for i in range(k.n)
    ]  # the plant's drive over each step, (block, batch) per state component
    inputs = jnp.concatenate([state, *drive])
    if k.shared_plant:
        return jnp.dot(k.transfer[:, :, 0], inputs, precision=lax.Precision.HIGHEST)
    if k.groups:
        runs = jnp.reshape(inputs, (inputs.shape[0], k.groups, -1))
        out = jnp.einsum("rcg,cgm->rgm", k.transfer, runs, precision=lax.Precision.HIGHEST)
        return jnp.reshape(out, (out.shape[0], -1))
    return sum(k.transfer[:, c] * inputs[c] for c in range(inputs.shape[0]))


def _block_integrals(k: _DeadTimeSetup, seen, y_ends, w_data, delayed: Delayed, index, steps_inside, last):
    """ISE, IAE, ITAE and ITSE over the block's first ``steps_inside``
    steps, exact for the in-step model, and on members' own grids the data
    of the step each member's horizon ends in (``last``, kept for after the
    scan); the horizon's last, partial step of a grid shared by the batch is
    the final block's."""
    cfg, dtype, h = k.cfg, k.ctrl.mix.dtype, k.h
    nodes = [k.error_level - v for v in y_ends]
    start_time = index.astype(dtype) * (k.size * h)
    if k.hermite:
        slopes = (delayed.slope_start, delayed.slope_end)
        w_data = w_data + [[_mixed(k, c, ends) for c in range(k.m)] for ends in slopes]
    step_sums = _dead_time_step_sums(k.step_rows, seen, nodes, w_data, start_time, h, steps_inside)
    if cfg.grid:
        # A member's whole steps; the part of one that its horizon
        # ends in is kept, to be integrated after the scan.
        inside = (index < k.grid.whole_steps).astype(dtype)
        step_sums = [inside * a for a in step_sums]
        now = (_step_data(seen, w_data, k.size)[:, 0], nodes[0][0])
        last = tuple(jnp.where(index == k.grid.whole_steps, a, b) for a, b in zip(now, last, strict=True))
    elif k.tail_rows is not None and steps_inside < k.size:
        tail_start = start_time + steps_inside * h
        data = _step_data(seen, w_data, k.size)[:, steps_inside]
        last_part = _dead_time_tail_sums(k.tail_rows, data, nodes[0][steps_inside], tail_start, cfg.tail * h)
        step_sums = [a + b for a, b in zip(step_sums, last_part, strict=True)]
    return step_sums, last


def _block_control(k: _DeadTimeSetup, seen, signals_now, slope_start, w_start, w_end):
    """The control signal at the start of each step: ``w = mix sigma +
    constant`` (t >= 0: r = 1; in the deviation basis ``mix (sigma -
    sigma_eq)`` plus the equilibrium's, ``u_offset``), the load left out (it
    is not the controller's); without a filter, less ``Kd`` times the output's slope,
    the regular part of an ideal derivative (its impulses at the jumps of
    the error are not representable)."""
    u = sum(k.mix[0, q] * signals_now[q] for q in range(k.p)) + k.u_offset
    if not k.trajectory_slope:
        return u
    if k.hermite:
        slope = slope_start[0]
    else:
        dy = _lifted(k.loop.dy, 1)
        slope = (
            seen[k.p, : k.size]
            + sum(k.slope_g[0, c] * w_start[c] for c in range(k.m))
            + k.slope_r[0]
            + sum(dy[c] * (w_end[c] - w_start[c]) for c in range(k.m)) / k.h
        )
    return u - k.gains[:, 2] * slope


def _block_step(k: _DeadTimeSetup, line, carry: _BlockCarry, index, rows_used, rows_inside, after, steps_inside):
    """One block of ``k.size`` internal steps: read the delay line, map the
    block's first state and its delayed inputs to its signals, store them,
    and add the block's share of the indices (of its first ``steps_inside``
    steps; of the samples ``rows_used``, its first ``rows_inside`` nodes
    judged for divergence). Returns the new carry and the block's last error,
    or with the trajectory its outputs and controls at ``rows_used``."""
    cfg, size, p, m, dtype = k.cfg, k.size, k.p, k.m, k.ctrl.mix.dtype
    state, fetched = line.begin(carry.state, carry.fetched)
    delayed = line.delayed(fetched, index, after)
    if k.equilibrium is not None:
        # The delayed setpoint in the deviation basis: r - 1.
        shift = k.equilibrium.shift
        delayed = delayed._replace(after_start=delayed.after_start - shift, after_end=delayed.after_end - shift)
    w_start = w_end = None
    if cfg.integrals or k.trajectory_slope:
        # The delayed controller signal at both ends of each step.
        w_start = [_delayed_w(k, c, delayed.start, delayed.after_start) for c in range(m)]
        w_end = [_delayed_w(k, c, delayed.end, delayed.after_end) for c in range(m)]
    out = _block_map(k, state, delayed)
    seen = jnp.reshape(out[: k.observed_rows], (k.n_observed, size + 1, k.batch))
    slopes = None
    if k.hermite:
        slopes = (
            _node_slopes(k, seen[p : 2 * p, :size], w_start, delayed.slope_start),
            _node_slopes(k, seen[p : 2 * p, 1:], w_end, delayed.slope_end),
        )
    # The signals other than the output are held within STATE_BOUND.
    others = [jnp.clip(seen[q], -STATE_BOUND, STATE_BOUND) for q in range(1, p)]
    stored, y_start, y_end = line.stored(seen, others, fetched, delayed, slopes, k.ctrl.echo, k.ctrl.echo_constant)
    signals_now = [y_start] + [v[:size] for v in others]
    lines, fetched = line.write(carry.line, stored, index)

    # A response diverges when its output reaches the bound; a NaN (only
    # from absurd gains) counts as beyond it. The penalty then replaces its sums.
    if k.equilibrium is None:
        y = stored[0]
        beyond = sum(jnp.where(jnp.abs(y[j]) < DIVERGENCE_BOUND, 0.0, 1.0) for j in range(rows_inside))
    else:
        # The deviation is held within the bound (by the line), the output
        # is that plus the equilibrium's: either at the bound diverges.
        y = stored[0] + k.equilibrium.signals[0]
        beyond = sum(
            jnp.where((jnp.abs(stored[0][j]) < DIVERGENCE_BOUND) & (jnp.abs(y[j]) < DIVERGENCE_BOUND), 0.0, 1.0)
            for j in range(rows_inside)
        )
    if cfg.grid:
        # A member's nodes after its last part's start do not count.
        beyond = beyond * (index <= k.grid.whole_steps)
    per_sample = k.blocks_per_sample
    sample_time = (index // per_sample).astype(dtype) * (cfg.dt * size * per_sample / cfg.substeps)
    weight = 1.0 if per_sample == 1 else (index % per_sample == 0).astype(dtype)
    errors = [k.error_level - stored[0][j] for j in rows_used]
    last = carry.last
    if cfg.integrals:
        step_sums, last = _block_integrals(
            k, seen, (y_start, y_end), [w_start, w_end], delayed, index, steps_inside, last
        )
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
    state = line.next_state(out)
    carry = _BlockCarry(state, lines, fetched, squares, absolutes, carry.beyond + beyond, last)
    if not cfg.with_trajectory:
        return carry, errors[-1]
    u = _block_control(k, seen, signals_now, None if slopes is None else slopes[0], w_start, w_end)
    return carry, (jnp.stack([y[j] for j in rows_used]), jnp.stack([u[j] for j in rows_used]))


def simulate_dead_time(gains, plant, opts, cfg: LoopConfig) -> LoopResult:
    """Sampled step response of the linear loop with a true dead time.

    The scan advances ``cfg.block`` internal steps at a time, never more than
    the shortest delay spans: every delayed value a block needs was written by
    earlier blocks, so they are all read at once, and the block's signals
    follow from its first state and those inputs by one linear map
    (:func:`_block_transfer`), a matrix product when the batch shares the plant.
    The delayed signals are stored and read by one of the strategies of
    ``pidjax.sim.delay_line``.

    With ``cfg.grid`` each member steps at ``h = L / n`` of its own (see
    :func:`member_grid`), one step per scan step, and its indices stop at
    its horizon: its whole steps, then the part of one it ends in.

    In float32 the state, the stored signals and the errors are the loop's
    deviations from its equilibrium (see :class:`_Equilibrium`); the
    outputs returned are the loop's own.
    """
    k, line = _dead_time_setup(gains, plant, opts, cfg)
    batch, size, dtype = k.batch, k.size, k.ctrl.mix.dtype
    # A block of whole samples holds a sample every substeps rows; a shorter one at most one.
    sample_rows = list(range(0, size, cfg.substeps)) if k.blocks_per_sample == 1 else [0]
    last_node = (cfg.n_samples - 1) * cfg.substeps
    full_blocks = last_node // size
    final_rows = sample_rows[: (last_node % size) // cfg.substeps + 1]

    state, lines, fetched = line.initial(k.equilibrium)
    zero = jnp.zeros((batch,), dtype)
    # The step data of the Hermite model: the observed signals, then w and w'
    # at both ends of the step.
    last = (jnp.zeros((k.n_observed + 4 * k.m, batch), dtype), zero) if cfg.grid else ()
    init = _BlockCarry(state, lines, fetched, paired(zero, zero), paired(zero, zero), zero, last)

    def block(carry, index, after):
        return _block_step(k, line, carry, index, sample_rows, size, after, size)

    if cfg.with_trajectory:
        pieces = []
        for first, stop, after in line.spans(full_blocks):
            init, piece = lax.scan(partial(block, after=after), init, jnp.arange(first, stop, dtype=jnp.int32))
            pieces.append(piece)
        outputs = [jnp.concatenate([piece[i] for piece in pieces]) for i in range(2)]
    else:
        for first, stop, after in line.spans(full_blocks):
            # The loop's own counter as the block index: no per-step slice of an index array.
            init = lax.fori_loop(first, stop, lambda index, c, after=after: block(c, index, after)[0], init)
    final = jnp.asarray(full_blocks, jnp.int32)
    rows_inside, steps_inside = last_node % size + 1, last_node % size
    final_after = line.final_after(full_blocks)
    carry, last = _block_step(k, line, init, final, final_rows, rows_inside, final_after, steps_inside)
    if cfg.with_trajectory:

        def samples(full, tail):
            return jnp.concatenate([jnp.reshape(full, (-1, batch))[:: k.blocks_per_sample], tail])

        output, control = samples(outputs[0], last[0]), samples(outputs[1], last[1])
        if k.equilibrium is not None:
            # Before its delay nothing has reached the plant: its output is 0,
            # which the deviation basis gives only to its rounding (the
            # 0 % level of the rise time would read that residue). The sample
            # at the delay itself, rounded either way, is kept.
            delay = jnp.asarray(per_member_plant(plant, batch).delay, dtype)
            times = jnp.arange(output.shape[0], dtype=dtype)[:, None] * cfg.dt
            output = jnp.where(times < delay * (1.0 - 1e-6), 0.0, output)
        last_error = k.level - output[-1]
    else:
        output = control = None
        last_error = last
    # Node 0 reads only the time before the step, when nothing is applied: a
    # delay of at least one internal step keeps y(0+) = 0.
    first_error = jnp.full((batch,), k.level, dtype)
    squares, absolutes = carry.squares, carry.absolutes
    if cfg.grid:
        data, e0 = carry.last
        whole_steps, tail, h = k.grid.whole_steps, k.grid.tail, k.h
        ise, iae, itae, itse = _dead_time_tail_sums(k.tail_rows, data, e0, whole_steps.astype(dtype) * h, tail * h)
        squares, absolutes = squares + paired(ise, itse), absolutes + paired(iae, itae)
    sums = unpaired(squares, absolutes)
    diverged = carry.beyond > 0
    if cfg.grid:
        diverged = diverged | k.grid.outside
    return _result(sums, first_error, last_error, diverged, output, control, cfg)
