"""Exact integrals of the error of a linear system over a time step.

Between two nodes every kernel's error is ``e(s) = r . exp(M s) v`` for a
constant matrix ``M`` (the closed loop, or the plant driven by an input that
is constant or linear over the step) and the step's starting vector ``v``.
Then, exactly,

* ``integral e = i . v`` and ``integral s e = j . v`` with the rows
  ``i = r int_0^h exp(M s) ds`` and ``j = r int_0^h s exp(M s) ds``;
* ``integral e^2 = v^T Q0 v`` and ``integral s e^2 = v^T Q1 v`` with the
  Gramians ``Q0 = int_0^h exp(M^T s) r r^T exp(M s) ds`` and
  ``Q1 = int_0^h s exp(M^T s) r r^T exp(M s) ds``.

They are computed by scaling and doubling, as the matrix exponential is:
over a step ``delta = h / 2**q`` with ``||M delta|| <= 1/2`` by Taylor
series and Gauss-Legendre quadrature (both exact to round-off there), then
doubled ``q`` times with ``Q(2 d) = Q(d) + A^T Q(d) A``. Van Loan's block
exponential gives the same Gramians in one exponential, but it holds
``exp(-M^T h)``, which overflows for the fast modes of a stable loop over a
sample; the doubling only ever multiplies decaying (or slowly growing) maps.

``|e|`` has no such closed form: :func:`absolute_integrals` takes the exact
``integral e`` and ``integral s e`` of a step as they are where ``e`` keeps
its sign, and splits a step at the roots of the cubic that matches both
ends and both moments where its ends differ in sign or the cubic dips
through zero between ends of one sign.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from pidjax.sim.linalg import balancing, identity_like

# Taylor terms at a scaled norm of at most 1/2: the first omitted is below 1e-14.
_TAYLOR_TERMS = 14
_TARGET_NORM = 0.5
# Doublings cover norms up to 2**_MAX_DOUBLINGS / 2 per step, as the matrix exponential's squarings.
_MAX_DOUBLINGS = 22
# Gauss-Legendre nodes on [0, 1]: exact for polynomials of degree 15, and the
# integrands are entire functions of "frequency" at most 1 over the scaled step.
# Python floats, which take the dtype of the arrays they meet (float32 stays float32).
_GAUSS_NODES, _GAUSS_WEIGHTS = (
    [float(v) for v in values]
    for values in (0.5 * (np.polynomial.legendre.leggauss(8)[0] + 1.0), 0.5 * np.polynomial.legendre.leggauss(8)[1])
)


class StepIntegrals(NamedTuple):
    """Exact maps of one step of length ``h`` (batch-last, see ``pidjax.sim.linalg``)."""

    transition: jnp.ndarray  # (N, N, ...) exp(M h)
    integral: jnp.ndarray  # (N, ...) r int_0^h exp(M s) ds
    moment: jnp.ndarray  # (N, ...) r int_0^h s exp(M s) ds
    squares: jnp.ndarray  # (N, N, ...) int_0^h exp(M^T s) r r^T exp(M s) ds
    timed_squares: jnp.ndarray  # (N, N, ...) int_0^h s exp(M^T s) r r^T exp(M s) ds
    length: float


def product(a, b):
    """``a @ b`` for (M, N, batch) and (N, K, batch) batches, as a sum over the inner index of
    broadcast outer products: N elementwise operations on whole matrices.
    Measured at 5 x 5 x 512 on a 2-core CPU, 5 times as fast as a batched
    ``einsum`` (whose batch axes XLA moves to the front for tiny matrix
    products) and a fraction of the compile time of the fully unrolled
    N^3 scalar products (these maps are differentiated, and chains of
    unrolled products take XLA minutes to compile). A matrix shared by the
    batch against a batch goes to ``einsum``, which aligns the batch axes."""
    if a.ndim != b.ndim:
        return jnp.einsum("ij...,jk...->ik...", a, b)
    return sum(a[:, k][:, None] * b[k][None, :] for k in range(a.shape[1]))


def _row_times(row, matrix):
    """``row @ matrix`` for (N, ...) and (N, N, ...)."""
    return jnp.sum(row[:, None] * matrix, axis=0)


def _congruence(a, q):
    """``a^T q a``."""
    return product(jnp.swapaxes(a, 0, 1), product(q, a))


def _base(m, r, delta):
    """The maps over ``delta`` (per member) with ``||M delta|| <= 1/2``."""
    scaled = m * delta
    eye = identity_like(scaled)
    # Horner's scheme as a loop: one product compiled, not fourteen.
    transition = lax.fori_loop(
        0, _TAYLOR_TERMS, lambda i, t: eye + product(scaled, t) / (_TAYLOR_TERMS - i).astype(m.dtype), eye
    )
    # r exp(M delta x) at the Gauss nodes x, from the rows r (M delta)^k / k!.
    rows = [r]
    for k in range(1, _TAYLOR_TERMS + 1):
        rows.append(_row_times(rows[-1], scaled) / k)
    values = [sum(x**k * row for k, row in enumerate(rows)) for x in _GAUSS_NODES]
    integral = delta * sum(w * v for w, v in zip(_GAUSS_WEIGHTS, values, strict=True))
    moment = delta**2 * sum(w * x * v for w, x, v in zip(_GAUSS_WEIGHTS, _GAUSS_NODES, values, strict=True))
    outer = [v[:, None] * v[None, :] for v in values]
    squares = delta * sum(w * o for w, o in zip(_GAUSS_WEIGHTS, outer, strict=True))
    timed = delta**2 * sum(w * x * o for w, x, o in zip(_GAUSS_WEIGHTS, _GAUSS_NODES, outer, strict=True))
    return transition, integral, moment, squares, timed


def _doublings(m, h):
    norm = jnp.max(jnp.sum(jnp.abs(m), axis=0), axis=0) * h
    return jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-300) / _TARGET_NORM)), 0, _MAX_DOUBLINGS)


def _step_maps(m, r, h, bounded):
    """The maps over ``h``; ``bounded`` loops a fixed ``_MAX_DOUBLINGS`` times
    (masked), which reverse-mode differentiation needs, else only as often
    as the batch's largest member needs."""
    q = _doublings(m, h)
    delta = h * 2.0**-q
    state = _base(m, r, delta)

    def body(i, carry):
        maps, d = carry
        more = i < q
        half = StepIntegrals(*maps, length=d)
        doubled = _join(half, half)[:5]
        maps = tuple(jnp.where(more, new, old) for new, old in zip(doubled, maps, strict=True))
        return maps, jnp.where(more, 2.0 * d, d)

    if bounded:
        return lax.fori_loop(0, _MAX_DOUBLINGS, body, (state, delta))[0]
    most = jnp.max(q).astype(jnp.int32)
    return lax.fori_loop(0, most, body, (state, delta))[0]


@partial(jax.custom_jvp, nondiff_argnums=(2,))
def _maps(m, r, h):
    return _step_maps(m, r, h, bounded=False)


@_maps.defjvp
def _maps_tangent(h, primals, tangents):
    """Differentiated through the fixed loop (its masked doublings leave the
    values as they are), which reverse mode can transpose; undifferentiated,
    the loop stops where the batch's largest member does."""
    return jax.jvp(lambda m_, r_: _step_maps(m_, r_, h, bounded=True), primals, tangents)


def step_integrals(m, r, h: float, counts=(1,)) -> tuple[StepIntegrals, ...]:
    """The exact maps of ``count`` consecutive steps of length ``h`` for each
    count of ``counts`` (static positive integers).

    ``m`` is ``(N, N, ...)`` and ``r`` ``(N, ...)``, batch-last; a count of
    ``k`` steps is the step of length ``k h``.
    """
    # Balanced, the loop's norm and so the doublings fall (dfr2 at L = 0.01,
    # a step of 0.00125 s: from 12 to 2; at L = 0.1, 0.01 s: from 6 to 2);
    # the maps come back by the same similarity.
    d = balancing(lax.stop_gradient(m))
    rows, columns = d[:, None], d[None, :]
    transition, integral, moment, squares, timed = _maps(m * columns / rows, r * d, float(h))
    maps = StepIntegrals(
        transition * rows / columns,
        integral / d,
        moment / d,
        squares / (rows * columns),
        timed / (rows * columns),
        length=float(h),
    )
    return repeated(maps, counts)


def repeated(one: StepIntegrals, counts, cache=None) -> tuple[StepIntegrals, ...]:
    """The maps of ``count`` consecutive steps of ``one`` for each count of
    ``counts``: the powers of two by a scanned chain of doublings, the other
    counts by binary composition of those; ``cache`` (the maps by count) is
    shared between calls."""
    counts = tuple(counts)
    cache = {1: one} if cache is None else cache
    _double_into(cache, max(counts).bit_length() - 1)
    out = []
    for count in counts:
        if count not in cache:
            cache[count] = binary_power(one, count, _join, cache)
        out.append(cache[count])
    return tuple(out)


def _double_into(cache, doublings: int):
    """Puts the powers ``2**k`` of ``cache[1]`` up to ``k = doublings`` into
    ``cache``, each the last one joined with itself in a scan: one join
    compiled where unrolled doublings compiled one each (the first
    ``jax.grad`` of dfr2's ITAE at L = 0.1 spent most of its compilation
    on seven of them)."""
    done = 0
    while 2 ** (done + 1) in cache:
        done += 1
    if done >= doublings:
        return
    last = cache[2**done]

    def double(maps, length):
        half = StepIntegrals(*maps, length=length)
        doubled = tuple(_join(half, half))[:5]
        return doubled, doubled

    # Each doubling's half length, exact as a power of two of the first.
    dtype = last.transition.dtype
    lengths = jnp.asarray(last.length, dtype) * 2.0 ** jnp.arange(doublings - done, dtype=dtype)
    _, stacked = lax.scan(double, tuple(last)[:5], lengths)
    for k in range(done + 1, doublings + 1):
        maps = (field[k - done - 1] for field in stacked)
        cache[2**k] = StepIntegrals(*maps, length=last.length * 2 ** (k - done))


def _join(first: StepIntegrals, second: StepIntegrals) -> StepIntegrals:
    """The maps of ``first`` followed by ``second``."""
    a = first.transition
    t = first.length
    return StepIntegrals(
        product(second.transition, a),
        first.integral + _row_times(second.integral, a),
        first.moment + _row_times(second.moment + t * second.integral, a),
        first.squares + _congruence(a, second.squares),
        first.timed_squares + _congruence(a, second.timed_squares + t * second.squares),
        first.length + second.length,
    )


def binary_power(one, count, join, cache=None):
    """``one`` joined with itself ``count`` times by binary powering, for an
    associative ``join`` (``_join`` for step maps, ``product`` for
    matrices); ``cache`` holds powers of two by count and keeps those made."""
    cache = {1: one} if cache is None else cache
    power, result, k = one, None, count
    size = 1
    while k:
        if k & 1:
            result = power if result is None else join(result, power)
        k >>= 1
        if k:
            size *= 2
            if size not in cache:
                cache[size] = join(power, power)
            power = cache[size]
    return result


# The cubic p(x) = e0 + a1 x + a2 x^2 + a3 x^3 on x in [0, 1] with p(1) = e1,
# int p = m0 and int x p = m1: (a1, a2, a3) = _MOMENT_SOLVE @ (e1 - e0, m0 - e0, m1 - e0 / 2).
_MOMENT_SOLVE = np.linalg.inv(np.array([[1.0, 1.0, 1.0], [1 / 2, 1 / 3, 1 / 4], [1 / 3, 1 / 4, 1 / 5]]))


# One function of about 100 lines, not split: its operations are arranged for
# XLA's CPU fusion (each division and square root with one use, the crossing
# and the lobe sharing one square root), which pieces would hide from the
# reader who must keep that arrangement.
def absolute_integrals(e0, e1, integral, moment, start, h, lobes: bool = True):
    """``int |e|`` and ``int (start + s) |e|`` over a step of length ``h``.

    Args:
        e0, e1: the error at the step's ends (its one-sided limits there).
        integral, moment: the exact ``int e`` and ``int s e`` over the step.
        start: the step's start time.
        lobes: whether to look for a lobe between ends of one sign (static).

    The step is read through the cubic ``p`` that matches ``e0``, ``e1``
    and both moments. Where the ends differ in sign, the step is split at
    the root of ``p`` (one Newton step from the root of the quadratic
    matching both ends and ``int e``, where one from the secant's root had
    leapt out of the step near the cubic's extremum: IAE 3e-3 off over a
    0.25 s step). With ``lobes``, where they share a sign, the extremum of
    ``p`` towards zero, if it lies inside the step beyond zero, bounds a
    lobe of the other sign: its ends from the parabola through the extremum,
    each refined by one Newton step on ``p`` (a dip through zero for 6 ms
    inside a 10 ms step had left ITAE 1.4e-5 off). Each part's ``int e`` is
    taken from ``p``, the whole step's from the exact integrals: the split
    is accurate to the fifth order in the step, the rest exact. A step must
    still resolve the response: three sign changes inside one are not seen
    (see the documentation's discretisation notes).
    """
    crossing = e0 * e1 < 0
    m0 = integral * (1.0 / h)
    m1 = moment * (1.0 / (h * h))
    rhs = (e1 - e0, m0 - e0, m1 - 0.5 * e0)
    a1, a2, a3 = (sum(float(_MOMENT_SOLVE[i, k]) * rhs[k] for k in range(3)) for i in range(3))

    def cubic(x):
        return e0 + x * (a1 + x * (a2 + x * a3))

    def cubic_slope(x):
        return a1 + x * (2.0 * a2 + 3.0 * a3 * x)

    # Where the ends differ in sign, the quadratic matching both ends and
    # int e has one root in the step, where its slope b1 + 2 b2 x is
    # sign(e1) sqrt(disc); of its two forms the one without cancellation,
    # as one division (finding both roots and keeping the one inside took
    # two). Where they share one, the cubic's extremum towards zero is a root
    # of p', where p'' = 2 sign(e0) sqrt(d) with d = a2^2 - 3 a1 a3: one
    # square root serves either case. Only of a positive discriminant, as
    # one that rounds to zero at a sign change has the double root's 0,
    # without sqrt's infinite slope there.
    b2 = 3.0 * (e0 + e1) - 6.0 * m0
    b1 = (e1 - e0) - b2
    disc = b1 * b1 - 4.0 * b2 * e0
    if lobes:
        disc = jnp.where(crossing, disc, a2 * a2 - 3.0 * a1 * a3)
        real = disc > 0
    else:
        # The crossing alone, in the form that runs fastest in the true dead
        # time's kernel (measured: 15 % faster per block than the same
        # operations arranged as with lobes).
        real = crossing & (disc > 0)
    root = jnp.where(real, jnp.sqrt(jnp.where(real, disc, 1.0)), 0.0)
    signed = jnp.where(e1 < 0, -root, root)
    same = (b1 < 0) == (e1 < 0)
    numerator = jnp.where(same, 2.0 * e0, signed - b1)
    denominator = jnp.where(same, -b1 - signed, 2.0 * b2)
    valid = crossing
    if lobes:
        # p' = 0 at q / (3 a3) and a1 / q; p'' at the first is
        # -2 sign(a2) sqrt(d): the extremum towards zero there where a2 and
        # e0 differ in sign.
        q = -(a2 + jnp.where(a2 < 0, -root, root))
        first = (a2 < 0) == (e0 > 0)
        numerator = jnp.where(crossing, numerator, jnp.where(first, q, a1))
        denominator = jnp.where(crossing, denominator, jnp.where(first, 3.0 * a3, q))
        valid = crossing | real
    valid = valid & (denominator != 0)
    x = jnp.clip(numerator / jnp.where(valid, denominator, 1.0), 0.0, 1.0)
    value, slope = cubic(x), cubic_slope(x)
    # Each division and square root has one use: XLA's CPU fusion does not
    # duplicate an expensive value into a second loop, and one quotient
    # shared by the crossing and the lobe had split this function into a
    # dozen loops through memory (the lobe's cost six times the crossing's).
    newton = x - value / jnp.where(slope != 0, slope, 1.0)
    upper = jnp.where(crossing, jnp.where((newton >= 0) & (newton <= 1), newton, x), 0.0)
    lower = None
    if lobes:
        depth = jnp.where(e0 < 0, value, -value)
        lobe = ~crossing & valid & (x > 0) & (x < 1) & (depth > 0)
        # The parabola through the extremum, p(x) +- sqrt(d) (s - x)^2, is
        # zero at a half-width sqrt(depth / sqrt(d)).
        half = jnp.where(lobe, jnp.sqrt(jnp.where(lobe, depth, 0.0) / jnp.where(lobe, root, 1.0)), 0.0)

        def refined(r, low, high):
            slope = cubic_slope(r)
            n = r - cubic(r) / jnp.where(lobe & (slope != 0), slope, 1.0)
            return jnp.where(lobe & (n >= low) & (n <= high), n, jnp.where(lobe, r, 0.0))

        upper = jnp.where(crossing, upper, refined(jnp.clip(x + half, x, 1.0), x, 1.0))
        lower = refined(jnp.clip(x - half, 0.0, x), 0.0, x)

    # The split points carry no derivative: at a root of p, d/dθ int_0^r p =
    # int_0^r dp/dθ, since p(r) = 0, so the derivative of the split is that
    # of each part's polynomial at fixed ends (to the Newton step's residual).
    # Reverse mode then never passes through the root finding, whose sqrt has
    # an infinite slope at a double root, and compiles far less: the first
    # jax.grad of dfr2's ITAE at L = 0.1 in 61 s where 285 s through the
    # roots (98 s before the search for lobes).
    upper = lax.stop_gradient(upper)
    lower = None if lower is None else lax.stop_gradient(lower)

    def antiderivatives(x):
        """``int_0^x p`` and ``int_0^x s p`` over the step."""
        return (
            h * x * (e0 + x * (a1 / 2 + x * (a2 / 3 + x * a3 / 4))),
            h * h * x * x * (e0 / 2 + x * (a1 / 3 + x * (a2 / 4 + x * a3 / 5))),
        )

    # The part from lower to upper (a crossing step's first part, a lobe,
    # or nothing) and the rest: where e keeps its sign, the exact integrals
    # as they are.
    part, part_moment = antiderivatives(upper)
    if lower is not None:
        before, before_moment = antiderivatives(lower)
        part, part_moment = part - before, part_moment - before_moment
    rest, rest_moment = integral - part, moment - part_moment
    iae = jnp.abs(part) + jnp.abs(rest)
    itae = jnp.abs(start * part + part_moment) + jnp.abs(start * rest + rest_moment)
    if not lobes:
        iae = jnp.where(crossing, iae, jnp.abs(integral))
        itae = jnp.where(crossing, itae, jnp.abs(start * integral + moment))
    return iae, itae


def _moment_basis_gramians():
    """``G[k, l] = int phi_k phi_l`` and ``H[k, l] = int x phi_k phi_l`` over
    [0, 1] for the moment cubic ``p = sum_k c_k phi_k`` with
    ``c = (e0, e1, m0, m1)`` (see :func:`absolute_integrals`)."""
    # Coefficients (ascending powers) of each basis cubic: e0 enters a0 and,
    # through the right-hand side, a1..a3; the others only a1..a3.
    rhs = np.array([[-1.0, 1.0, 0.0, 0.0], [-1.0, 0.0, 1.0, 0.0], [-0.5, 0.0, 0.0, 1.0]])
    coefficients = np.zeros((4, 4))
    coefficients[0, 0] = 1.0
    coefficients[:, 1:] = (_MOMENT_SOLVE @ rhs).T
    power = np.array([[1.0 / (i + j + 1) for j in range(4)] for i in range(4)])
    timed = np.array([[1.0 / (i + j + 2) for j in range(4)] for i in range(4)])
    return coefficients @ power @ coefficients.T, coefficients @ timed @ coefficients.T


_SQUARE_GRAMIAN, _TIMED_SQUARE_GRAMIAN = _moment_basis_gramians()


def squared_integrals(e0, e1, integral, moment, start, h):
    """``int e^2`` and ``int (start + s) e^2`` over a step of length ``h``
    from the moment cubic of :func:`absolute_integrals` (fifth order in the
    step): for kernels whose in-step model is itself only of second order,
    where a Gramian per step would cost more than it buys."""
    c = (e0, e1, integral / h, moment / (h * h))
    square = h * quadratic_form(jnp.asarray(_SQUARE_GRAMIAN, e0.dtype), c)
    timed = h * h * quadratic_form(jnp.asarray(_TIMED_SQUARE_GRAMIAN, e0.dtype), c)
    return square, start * square + timed


def quadratic_form(matrix, z):
    """``z^T matrix z`` for a symmetric batch of matrices, unrolled: it runs
    at every step of a scan, where a reduction over leading axes is slow."""
    n = len(z)
    diagonal = sum(matrix[i, i] * z[i] * z[i] for i in range(n))
    return diagonal + 2.0 * sum(matrix[i, k] * z[i] * z[k] for i in range(n) for k in range(i + 1, n))
