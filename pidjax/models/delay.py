"""Delay models: the true dead time and its rational approximants.

An approximant is written in the scaled variable ``sigma = s * L`` as
``N(sigma) / M(sigma)`` with ``N(sigma) = M(-sigma)`` (all-pass), so that its
coefficients are fixed numbers and only the time scale depends on the delay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import ClassVar, NamedTuple

import jax.numpy as jnp
import numpy as np

DELAY_MODELS = ("exact", "dfr2", "pade")
PADE_ORDERS = (1, 2, 3, 4, 5, 6)


@dataclass(frozen=True)
class Exact:
    """The true dead time ``exp(-L s)``: the loop runs a delay line on a grid
    that holds the delay as whole steps (see the discretisation notes)."""

    name: ClassVar[str] = "exact"
    # No rational approximant; the kernels' key carries an order all the same.
    order: ClassVar[int] = 0


@dataclass(frozen=True)
class DFR2:
    """The paper's eq. 7: the second-order direct-frequency-response series
    ``exp(-L s) ~ (1 - 0.49 L s + 0.0954 (L s)^2) / (1 + 0.49 L s + 0.0954 (L s)^2)``."""

    name: ClassVar[str] = "dfr2"
    order: ClassVar[int] = 2


@dataclass(frozen=True)
class Pade:
    """The Pade ``[order/order]`` approximant of ``exp(-L s)``, ``order`` 1 to 6."""

    order: int = 4
    name: ClassVar[str] = "pade"

    def __post_init__(self):
        if isinstance(self.order, bool) or self.order not in PADE_ORDERS:
            raise ValueError(f"Pade order must be an integer from 1 to 6; got {self.order!r}")
        object.__setattr__(self, "order", int(self.order))


DelayModel = Exact | DFR2 | Pade


def check_delay_model(delay_model, name: str = "delay_model"):
    """``delay_model`` as the kernels' static key ``(family, order)``, or
    ValueError unless it is ``Exact()``, ``DFR2()`` or ``Pade(order)``."""
    if not isinstance(delay_model, (Exact, DFR2, Pade)):
        raise ValueError(f"{name} must be pidjax.Exact(), pidjax.DFR2() or pidjax.Pade(order); got {delay_model!r}")
    return delay_model.name, delay_model.order


def delay_model_of(name: str, order: int = 4):
    """The delay model of family ``name`` (one of :data:`DELAY_MODELS`)."""
    if name not in DELAY_MODELS:
        raise ValueError(f"delay model must be one of {', '.join(map(repr, DELAY_MODELS))}; got {name!r}")
    return {"exact": Exact, "dfr2": DFR2}.get(name, lambda: Pade(order))()


# The paper's eq. 7: second order "direct frequency response" series.
_DFR2_DENOMINATOR = (1.0, 0.49, 0.0954)


class Approximant(NamedTuple):
    """A rational delay approximant in the scaled variable ``sigma = s L``.

    The realisation is ``(a / L, b / L, c, d)`` for delay ``L``: ``a`` is a
    companion matrix of the scaled denominator, which keeps it well conditioned
    up to order 6.
    """

    numerator: np.ndarray  # (n + 1,) ascending powers of sigma
    denominator: np.ndarray  # (n + 1,)
    roots: np.ndarray  # (n,) complex roots of the denominator, in sigma
    a: np.ndarray  # (n, n)
    b: np.ndarray  # (n,)
    c: np.ndarray  # (n,)
    d: float

    @property
    def order(self) -> int:
        return len(self.roots)


def pade_denominator(order: int) -> tuple[float, ...]:
    """Coefficients of the Pade [n/n] denominator of exp(-sigma), ascending."""
    n = order
    return tuple(
        math.factorial(2 * n - k)
        * math.factorial(n)
        / (math.factorial(2 * n) * math.factorial(k) * math.factorial(n - k))
        for k in range(n + 1)
    )


@cache
def approximant(delay_model: str, pade_order: int = 4) -> Approximant:
    """The rational approximant named by ``delay_model`` ("dfr2" or "pade")."""
    if delay_model == "dfr2":
        den = np.array(_DFR2_DENOMINATOR)
    elif delay_model == "pade":
        den = np.array(pade_denominator(pade_order))
    else:
        raise ValueError(f"delay_model {delay_model!r} has no rational approximant")
    n = len(den) - 1
    num = den * (-1.0) ** np.arange(n + 1)
    roots = np.roots(den[::-1])
    # Scale sigma by the geometric mean root magnitude so that the companion
    # matrix has coefficients of order one; the realisation is then mapped back.
    scale = float(np.exp(np.mean(np.log(np.abs(roots)))))
    den_scaled = den * scale ** np.arange(n + 1)
    num_scaled = num * scale ** np.arange(n + 1)
    lead = den_scaled[n]
    monic = den_scaled / lead
    d = num_scaled[n] / lead
    remainder = (num_scaled - d * den_scaled) / lead
    companion = np.zeros((n, n))
    companion[:-1, 1:] = np.eye(n - 1)
    companion[-1, :] = -monic[:n]
    b = np.zeros(n)
    b[-1] = 1.0
    # In sigma' = sigma / scale the realisation is (companion, b, remainder, d);
    # in sigma it is (scale * companion, scale * b, remainder, d).
    return Approximant(
        numerator=num,
        denominator=den,
        roots=roots,
        a=scale * companion,
        b=scale * b,
        c=remainder[:n].copy(),
        d=float(d),
    )


def delay_response(delay, s, delay_model: str, pade_order: int):
    """Frequency response of the delay model at complex points ``s``."""
    if delay_model == "exact":
        return jnp.exp(-s * delay)
    approx = approximant(delay_model, pade_order)
    sigma = s * delay
    # In the points' precision, as the loop's approximant.
    real = jnp.real(sigma).dtype
    return jnp.polyval(jnp.asarray(approx.numerator[::-1], real), sigma) / jnp.polyval(
        jnp.asarray(approx.denominator[::-1], real), sigma
    )


def delay_phase(delay, omega, delay_model: str, pade_order: int):
    """Continuous (unwrapped) phase of the delay model at real ``omega``, in rad.

    For an all-pass approximant the phase is ``-2 arg M(j omega L)``; summing the
    argument of each root factor keeps it continuous without unwrapping.
    """
    if delay_model == "exact":
        return -omega * delay
    roots = approximant(delay_model, pade_order).roots
    x = omega * delay
    phase = 0.0
    for root in roots:
        phase = phase + jnp.arctan2(x - root.imag, -root.real) - np.arctan2(-root.imag, -root.real)
    return -2.0 * phase
