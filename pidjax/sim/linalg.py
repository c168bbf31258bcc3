"""Small dense linear algebra on batches laid out batch-last.

The time loops run over whole populations at once. Measured on a 2-core CPU
(``experiments/bench_layout.py``, 10 000 members), a step written with the
batch as the last, contiguous axis and the tiny matrix products unrolled into
elementwise operations is about twice as fast as ``vmap`` over a
one-controller step, whose ``dot_general`` on 4 x 4 matrices XLA does not
fuse, and about five times as fast when run in chunks of 512 members that stay
in cache (``pidjax.analysis.evaluation._chunked``). So matrices
here are ``(n, m, *batch)`` and vectors ``(n, *batch)``; a matrix shared by the
whole batch is simply ``(n, m)`` and broadcasts.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax import lax

# Squarings cover scaled norms up to 2**_MAX_SQUARINGS * _TARGET_NORM: with
# dt = 0.01 a closed-loop matrix norm of 4e7. Larger ones only come from absurd
# gains, whose loops the stability verdict rejects anyway.
_MAX_SQUARINGS = 22
_TARGET_NORM = 0.5
# With the scaled norm at most 0.5 the truncation error is below 0.5**11 / 11!.
_TAYLOR_ORDER = 10
# ... and 0.5**19 / 19! (2e-23) for the setup's exponentials.
_ACCURATE_ORDER = 18


# Products with more scalar multiplications than this are left to einsum:
# unrolling them would make compilation, not execution, the bottleneck.
_UNROLL_LIMIT = 128


def matvec(m, x):
    """``m @ x`` for ``m`` of shape (n, k, ...) and ``x`` of shape (k, ...)."""
    n, k = m.shape[0], m.shape[1]
    if n * k > _UNROLL_LIMIT:
        return jnp.einsum("ij...,j...->i...", m, x)
    return jnp.stack([sum(m[i, j] * x[j] for j in range(k)) for i in range(n)])


def matmul(a, b):
    """``a @ b`` for ``a`` (n, k, ...) and ``b`` (k, p, ...)."""
    n, k, p = a.shape[0], a.shape[1], b.shape[1]
    if n * k * p > _UNROLL_LIMIT:
        return _einsum_matmul(a, b)
    return jnp.stack([jnp.stack([sum(a[i, j] * b[j, q] for j in range(k)) for q in range(p)]) for i in range(n)])


def _einsum_matmul(a, b):
    """``a @ b`` as one ``einsum``, whatever the size."""
    return jnp.einsum("ij...,jk...->ik...", a, b)


def dot(v, x):
    """``sum_j v[j] x[j]`` for vectors (k, ...)."""
    return sum(v[j] * x[j] for j in range(v.shape[0]))


# Sweeps of the balancing: for the closed loops of a delay approximant (one
# state scaled by 1 / L^2 against another by 1) three bring the norm times
# the integration step at L = 0.01 (0.00125 s) from about 1200 to 1 (median
# over 512 detunings of Ziegler-Nichols; LAPACK's gebal, converged, about 2).
_BALANCE_SWEEPS = 3
# A factor of at most 2**_BALANCE_STEP per state and sweep: no overflow.
_BALANCE_STEP = 60


def balancing(m, sweeps: int = _BALANCE_SWEEPS):
    """The diagonal ``d`` (n, ...) of powers of two for which ``D^-1 m D``
    has each state's row and column equal in norm (Parlett and Reinsch's
    balancing, without permutations).

    A similarity, so exponentials and their integrals carry over exactly,
    and scaled by powers of two, so without round-off; but its norm, which
    sets the scaling steps (see ``pidjax.sim.quadrature``), can fall by orders of
    magnitude. A state without other entries in its row or column keeps
    its scale. ``m`` is taken as a constant (the result is the same matrix's
    exponential whatever ``d``): callers differentiate through the scaled
    matrix, not ``d``.
    """
    n = m.shape[0]
    batch = m.shape[2:]
    magnitude = [[jnp.abs(m[i, j]) for j in range(n)] for i in range(n)]
    exponents = [jnp.zeros(batch, jnp.int32) for _ in range(n)]
    for _ in range(sweeps):
        for i in range(n):
            column = sum(magnitude[j][i] for j in range(n) if j != i)
            row = sum(magnitude[i][j] for j in range(n) if j != i)
            usable = (column > 0) & (row > 0)
            ratio = jnp.where(usable, row, 1.0) / jnp.where(usable, column, 1.0)
            # round(log2(ratio) / 2), halves up, from the binary exponent
            # alone: with 2 ratio = f 2**k, f in [0.5, 1), it is
            # floor((k - 1) / 2). Bit operations, where log2, round and
            # ldexp took six times as long (measured: 0.43 ms against
            # 0.07 ms for 256 closed loops of dfr2 on one core).
            _, k = jnp.frexp(2.0 * ratio)
            step = jnp.clip((k - 1) >> 1, -_BALANCE_STEP, _BALANCE_STEP)
            up, down = _power_of_two(step, m.dtype), _power_of_two(-step, m.dtype)
            for j in range(n):
                if j != i:
                    magnitude[j][i] = magnitude[j][i] * up
                    magnitude[i][j] = magnitude[i][j] * down
            exponents[i] = exponents[i] + step
    return _power_of_two(jnp.stack(exponents), m.dtype)


def _power_of_two(exponent, dtype):
    """``2.0**exponent`` for integers, built from its exponent bits; held
    to the normal range of ``dtype`` (three sweeps of float32 could reach
    2**180, whose bits would spill into the sign)."""
    info = jnp.finfo(dtype)
    integer = jnp.int64 if info.bits == 64 else jnp.int32
    exponent = jnp.clip(exponent.astype(integer), info.minexp, info.maxexp - 1)
    bits = (exponent - info.minexp + 1) << info.nmant
    return lax.bitcast_convert_type(bits, dtype)


def identity_like(a):
    """The identity in ``a``'s batch-last layout ``(n, n, ...)``."""
    n = a.shape[0]
    return jnp.broadcast_to(jnp.eye(n, dtype=a.dtype).reshape((n, n) + (1,) * (a.ndim - 2)), a.shape)


def _squarings(a):
    """Per member, the squarings that bring ``a``'s norm to ``_TARGET_NORM``."""
    norm = jnp.max(jnp.sum(jnp.abs(a), axis=1), axis=0)
    return jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-300) / _TARGET_NORM)), 0, _MAX_SQUARINGS)


def _exponential(a, order: int):
    """Scaling, Taylor of degree ``order`` in the Paterson-Stockmeyer form
    (a third of the products) and squaring, for one matrix or a batch-last
    batch; squared back only as often as its largest member needs."""
    squarings = _squarings(a)
    scaled = a / (2.0**squarings)
    eye = identity_like(a)
    # Its products as einsums, whatever the size: an exponential is taken
    # once a member, outside the time loops, and unrolled its products were
    # 4 900 of the 17 000 operations of a dfr2 step response with its
    # indices (compiled in 5.3 s where 7.6 s).
    square = _einsum_matmul(scaled, scaled)
    cube = _einsum_matmul(square, scaled)
    coefficients = [1.0 / math.factorial(k) for k in range(order + 1)]

    def chunk(k):
        """``sum_{i<3} c[3k+i] scaled**i``, the k-th coefficient in powers of the cube."""
        terms = [eye, scaled, square]
        return sum(coefficients[3 * k + i] * terms[i] for i in range(3) if 3 * k + i <= order)

    result = chunk(order // 3)
    for k in range(order // 3 - 1, -1, -1):
        result = chunk(k) + _einsum_matmul(cube, result)

    def body(state):
        i, x = state
        return i + 1, jnp.where(i < squarings, _einsum_matmul(x, x), x)

    most = jnp.max(squarings)
    return lax.while_loop(lambda state: state[0] < most, body, (jnp.zeros((), squarings.dtype), result))[1]


def _frechet_tangent(a, tangent, order: int):
    """The Frechet derivative ``L(A, E)`` of the degree-``order`` exponential
    at ``a`` along ``tangent``: the derivative of Horner's scheme and of
    the squarings, ``L <- X L + L X`` as ``X <- X X``, all linear in ``E``.
    Both loops run a fixed number of times (the squarings masked per
    member), so that reverse mode can transpose them; the exponential they
    carry beside the derivative is only the derivative's, so that the value
    stays the undifferentiated one."""
    squarings = _squarings(a)
    scale = 2.0**-squarings
    scaled, step = a * scale, tangent * scale
    eye = identity_like(a)
    coefficients = jnp.asarray([1.0 / math.factorial(k) for k in range(order + 1)], a.dtype)

    def horner(i, state):
        x, derivative = state
        k = order - 1 - i
        return coefficients[k] * eye + matmul(scaled, x), matmul(step, x) + matmul(scaled, derivative)

    x, derivative = lax.fori_loop(0, order, horner, (coefficients[order] * eye, jnp.zeros_like(tangent)))

    def square(i, state):
        x, derivative = state
        more = i < squarings
        doubled = matmul(x, derivative) + matmul(derivative, x)
        return jnp.where(more, matmul(x, x), x), jnp.where(more, doubled, derivative)

    return lax.fori_loop(0, _MAX_SQUARINGS, square, (x, derivative))[1]


def _with_frechet_tangent(order: int, doc: str):
    """:func:`_exponential` of degree ``order`` with the tangent of
    :func:`_frechet_tangent`: the undifferentiated squarings loop only as
    often as the batch's largest member needs, a ``while_loop`` that reverse
    mode cannot differentiate. A tangent rule, so that the refinement can
    differentiate forward (one pass carrying a tangent per gene, which
    compiles in about half the time of reverse mode), and ``jax.grad``
    still works: reverse mode transposes the rule's linear part. The value
    is the undifferentiated one, to the bit."""

    @jax.custom_jvp
    def exponential(a):
        return _exponential(a, order)

    @exponential.defjvp
    def _(primals, tangents):
        (a,), (tangent,) = primals, tangents
        return exponential(a), _frechet_tangent(a, tangent, order)

    exponential.__doc__ = doc
    return exponential


expm = _with_frechet_tangent(
    _TAYLOR_ORDER,
    """Matrix exponential of a batch ``(n, n, ...)`` by scaling, Taylor and squaring.

    Each member is scaled to norm at most 0.5; the degree-10 Taylor polynomial
    is evaluated in the Paterson-Stockmeyer form (five products instead of
    ten) and squared back only as often as the largest member of the batch
    needs.
    """,
)
dense_expm = _with_frechet_tangent(
    _ACCURATE_ORDER,
    """The matrix exponential to round-off, for the kernels' setup: as
    :func:`expm` with the degree-18 Taylor polynomial (its first omitted term
    at the scaled norm of 0.5 is 2e-23 of the result).

    Used instead of ``jax.scipy.linalg.expm``, whose Pade form solves a
    linear system with LAPACK: jaxlib's batched LU waits for the CPU thread
    pool's workers inside one of them, and two such calls run at once on a
    2-core machine wait for each other for ever (seen in a GA sweep of the
    true dead time).
    """,
)


def solve(a, b):
    """``x`` with ``a x = b`` for one small system (``vmap`` it over a batch),
    by Gaussian elimination with partial pivoting, unrolled; ``b`` is
    ``(n,)`` or ``(n, k)``. Not ``jnp.linalg.solve``, for the reason given
    in :func:`dense_expm`: its LAPACK LU can deadlock on a busy CPU pool."""
    n = a.shape[0]
    vector = b.ndim == 1
    system = jnp.concatenate([a, b[:, None] if vector else b], axis=1)
    for k in range(n - 1):
        pivot = k + jnp.argmax(jnp.abs(system[k:, k]))
        top, chosen = system[k], system[pivot]
        system = system.at[pivot].set(top).at[k].set(chosen)
        factors = system[k + 1 :, k] / system[k, k]
        system = system.at[k + 1 :].add(-factors[:, None] * system[k][None, :])
    rhs = system[:, n:]
    rows = [None] * n
    for k in reversed(range(n)):
        known = sum((system[k, j] * rows[j] for j in range(k + 1, n)), jnp.zeros_like(rhs[k]))
        rows[k] = (rhs[k] - known) / system[k, k]
    x = jnp.stack(rows)
    return x[:, 0] if vector else x


def batch_last(x):
    """Move the leading batch axis of ``x`` to the end."""
    return jnp.moveaxis(x, 0, -1)
