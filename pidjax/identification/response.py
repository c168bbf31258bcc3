"""The open-loop response of ``num(s)/den(s) e^{-delay s}`` to a sampled
input, exactly, at the samples of any time axis.

The input is held between its samples (``u(t) = u_k`` on ``[t_k,
t_{k+1})``, as a digital-to-analogue converter holds it) and at ``u_0``
before the record. Behind the dead time the plant's input changes at
``t_k + delay``; the states at those instants follow one another by the
intervals ``t_k - t_{k-1}``, which do not depend on the delay, and each
sample's output is the last such state carried on to it: ``y(t_j) = C
(Phi(tau) x_k + Gamma(tau) v_k) + D v_k`` with ``tau = t_j - delay - t_k``
and ``k`` the last input sample at or before ``t_j - delay``. So the
response is exact (the matrix exponential to round-off) and smooth in
every coefficient; the delay enters only through ``tau``, and where ``t_j
- delay`` crosses a sample the output's derivative in the delay jumps (a
strictly proper plant's output stays continuous; one with a direct term
jumps there by ``D`` times the input's change).
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from pidjax.identification.structures import Structure, coefficients
from pidjax.sim.linalg import dense_expm

# |a tau| below this: (e^z - 1) / z by its series, where expm1(z) / z
# would divide round-off by round-off.
_SERIES_LIMIT = 1e-8


# Relative to the record's length: where an input change reaching the plant
# and a sample coincide.
_COINCIDENCE = 1e-12


def companion(num, den):
    """``(A, B, C, D)`` of ``num / den`` in controllable canonical form."""
    num, den = num / den[0], den / den[0]
    n = den.shape[0] - 1
    num = jnp.concatenate([jnp.zeros(n + 1 - num.shape[0], num.dtype), num])
    d = num[0]
    # The strictly proper part's numerator, lowest power first.
    c = (num[1:] - d * den[1:])[::-1]
    a = jnp.zeros((n, n), den.dtype).at[-1, :].set(-den[1:][::-1])
    if n > 1:
        a = a.at[jnp.arange(n - 1), jnp.arange(1, n)].set(1.0)
    b = jnp.zeros(n, den.dtype).at[-1].set(1.0)
    return a, b, c, d


def transitions(a, b, tau):
    """``exp(A tau)`` (n, n, m) and ``int_0^tau exp(A s) ds B`` (n, m) for
    the times ``tau`` (m,): first-order plants in closed form, others by the
    exponential of the augmented matrix ``[[A, B], [0, 0]] tau``."""
    n = a.shape[0]
    if n == 1:
        z = a[0, 0] * tau
        small = jnp.abs(z) < _SERIES_LIMIT
        safe = jnp.where(small, 1.0, z)
        growth = jnp.where(small, 1.0 + 0.5 * z, jnp.expm1(safe) / safe)
        return jnp.exp(z)[None, None, :], (b[0] * tau * growth)[None, :]
    m = jnp.zeros((n + 1, n + 1, tau.shape[0]), a.dtype)
    m = m.at[:n, :n].set(a[:, :, None] * tau).at[:n, n].set(b[:, None] * tau)
    e = dense_expm(m)
    return e[:n, :n], e[:n, n]


def _chain(phi, gamma, inputs):
    """The states ``x_k = Phi_k x_(k-1) + Gamma_k v_(k-1)`` from ``x_0 = 0`` (m, n)."""
    maps = jnp.broadcast_to(jnp.moveaxis(phi, -1, 0), (inputs.shape[0] - 1, *phi.shape[:2]))
    shifts = jnp.moveaxis(gamma, -1, 0) * inputs[:-1, None]

    def advance(x, step):
        m, g = step
        x = m @ x + g
        return x, x

    _, states = lax.scan(advance, jnp.zeros(phi.shape[0], phi.dtype), (maps, shifts))
    return jnp.concatenate([jnp.zeros_like(states[:1]), states])


def held_response(num, den, delay, times, inputs, uniform: bool = False):
    """The response at ``times`` (m,), from 0 and increasing, of the plant
    at rest to ``inputs`` (m,) held from each time to the next, with
    ``inputs[0] = 0`` (deviations from the input at rest). ``uniform``: the
    times are evenly spaced, so that one interval and one remainder of the
    delay serve every sample (two matrix exponentials, not ``2 m``)."""
    a, b, c, d = companion(num, den)
    tolerance = _COINCIDENCE * times[-1]
    if uniform:
        step = times[1] - times[0]
        phi, gamma = transitions(a, b, step[None])
        # Whole steps until the input reaches the plant, counting one that
        # reaches it at a sample, to round-off, as reached.
        behind = jnp.ceil((delay - tolerance) / step)
        last = jnp.arange(times.shape[0]) - behind.astype(jnp.int32)
        remainder = (behind * step - delay)[None]
    else:
        phi, gamma = transitions(a, b, jnp.diff(times))
        # An input change that reaches the plant at a sample, to round-off,
        # has reached it (the output's right limit, as without a delay).
        last = jnp.searchsorted(times, times - delay + tolerance, side="right") - 1
    states = _chain(phi, gamma, inputs)
    arrived = last >= 0
    k = jnp.maximum(last, 0)
    if not uniform:
        remainder = jnp.where(arrived, times - delay - times[k], 0.0)
    phi_t, gamma_t = transitions(a, b, remainder)
    x = jnp.einsum("...ij,...j->...i", jnp.moveaxis(phi_t, -1, 0), states[k]) + gamma_t.T * inputs[k][:, None]
    y = x @ c + d * inputs[k]
    return jnp.where(arrived, y, 0.0)


def model_output(spec: Structure, natural, times, inputs, uniform: bool = False):
    """The fitted output at ``times`` (from the record's start) of the named
    parameters ``natural`` (``[plant..., delay, level, (slope)]``) for
    ``inputs`` held as deviations from the input at rest."""
    p = len(spec.names)
    num, den = coefficients(spec, natural[:p])
    y = held_response(num, den, natural[p], times, inputs, uniform) + natural[p + 1]
    if spec.integrating:
        y = y + natural[p + 2] * times
    return y
