"""Model structures for identification: each maps its named parameters to the
coefficients of ``num(s) / den(s)`` (differentiably, for the fit) and back
to a pidjax plant.

The families fit their time constants and damping in logarithms, so that a
step of the search can never make them negative; the gain, the delay, the
offsets and a :class:`Template`'s coefficients are fitted as they are. The
standard errors are those of the named parameters themselves.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from pidjax.models.linear import TransferFunction, underdamped
from pidjax.models.plants import FOPDT, IPDT, SOPDT

MODELS = ("fopdt", "sopdt", "ipdt", "ifopdt")
"""The model families :func:`pidjax.identify` fits by name (any other
structure is a :class:`Template`): see ``MODEL_FORMS`` for their forms."""
MODEL_FORMS = {
    "fopdt": "gain e^{-delay s} / (time_constant s + 1)",
    "sopdt": "gain e^{-delay s} / (time_constant^2 s^2 + 2 damping time_constant s + 1), real poles for damping >= 1",
    "ipdt": "gain e^{-delay s} / s",
    "ifopdt": "gain e^{-delay s} / (s (time_constant s + 1))",
}


class Template(NamedTuple):
    """A transfer-function structure with free coefficients, highest power
    first: each entry a number (fixed) or a name (fitted).

    ``Template(num=["b0"], den=[1, "a2", "a1", "a0"])`` fits a third-order
    plant without zeros; ``Template(num=["k"], den=["t", 1, 0])`` is the
    FOPDT with an integrator. One denominator coefficient at least must be a
    fixed non-zero number (it sets the scale), and a name may appear once.
    ``delay=None`` fits the dead time; a number fixes it. ``start`` gives
    first values of some or all names (the others come from the data).
    """

    num: tuple
    den: tuple
    delay: float | None = None
    start: tuple = ()


class Free(NamedTuple):
    """A fitted coefficient: the index of its parameter. Not an int, which
    would equal (and hash as) the fixed coefficient of its value, so that two
    structures differing only there would share a compiled fit."""

    index: int


class Structure(NamedTuple):
    """A model structure as the fit sees it (static, hashable)."""

    name: str
    names: tuple  # the plant's parameters, the delay not among them
    num: tuple  # per coefficient: a fixed float, or the Free parameter
    den: tuple
    logarithmic: tuple  # per parameter: fitted in its logarithm
    fixed_delay: float | None
    start: tuple  # (name, value) pairs

    @property
    def order(self) -> int:
        return len(self.den) - 1

    @property
    def integrating(self) -> bool:
        """One pole at the origin: its output drifts where the input is off balance."""
        return _fixed(self.den[-1]) and self.den[-1] == 0.0


def _fixed(entry) -> bool:
    return not isinstance(entry, Free)


def _entry(value, names, where):
    if isinstance(value, str):
        if not value.isidentifier():
            raise ValueError(f"Template.{where} names must be identifiers, such as 'a1'; got {value!r}")
        if value in names:
            raise ValueError(f"Template.{where}: the name {value!r} appears twice; each coefficient has its own")
        names.append(value)
        return Free(len(names) - 1)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"Template.{where} entries must be numbers (fixed) or names (fitted); got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"Template.{where} entries must be finite; got {value!r}")
    return float(value)


def _template(template: Template) -> Structure:
    names: list = []
    num, den = tuple(template.num), tuple(template.den)
    if len(den) < 2:
        raise ValueError(f"Template.den must have degree 1 or more (2 or more entries); got {list(den)!r}")
    if not 1 <= len(num) <= len(den):
        raise ValueError(
            f"Template.num must have 1 to {len(den)} entries (a proper plant); got {len(num)}: {list(num)!r}"
        )
    den = tuple(_entry(v, names, f"den[{i}]") for i, v in enumerate(den))
    num = tuple(_entry(v, names, f"num[{i}]") for i, v in enumerate(num))
    if not any(_fixed(v) and v != 0.0 for v in den):
        raise ValueError("Template.den needs one fixed non-zero coefficient (such as a leading 1): it sets the scale")
    if _fixed(den[0]) and den[0] == 0.0:
        raise ValueError("Template.den's leading coefficient must be a name or a non-zero number (it fixes the order)")
    if not any(not _fixed(v) for v in num):
        raise ValueError("Template.num needs one fitted coefficient at least (the gain)")
    if all(_fixed(v) and v == 0.0 for v in den[-2:]):
        raise ValueError("Template.den: one pole at the origin at most (a double integrator has no rest to start from)")
    delay = template.delay
    if delay is not None:
        if isinstance(delay, bool) or not isinstance(delay, (int, float, np.integer, np.floating)) or not delay >= 0:
            raise ValueError(f"Template.delay must be None (fitted) or a number >= 0 (fixed); got {delay!r}")
        delay = float(delay)
    start = dict(template.start)
    unknown = sorted(set(start) - set(names))
    if unknown:
        raise ValueError(f"Template.start names {unknown}, which are not among the template's names {names}")
    return Structure(
        "template", tuple(names), num, den, (False,) * len(names), delay, tuple((k, float(v)) for k, v in start.items())
    )


_FAMILIES = {
    # num and den as a template of parameter indices: the linear form that the
    # starting estimates fit (sopdt's as the free a2 s^2 + a1 s + 1, which
    # from_coefficients turns into its time constant and damping; its
    # coefficients() writes the square).
    "fopdt": Structure("fopdt", ("gain", "time_constant"), (Free(0),), (Free(1), 1.0), (False, True), None, ()),
    "sopdt": Structure(
        "sopdt",
        ("gain", "time_constant", "damping"),
        (Free(0),),
        (Free(1), Free(2), 1.0),
        (False, True, True),
        None,
        (),
    ),
    "ipdt": Structure("ipdt", ("gain",), (Free(0),), (1.0, 0.0), (False,), None, ()),
    "ifopdt": Structure("ifopdt", ("gain", "time_constant"), (Free(0),), (Free(1), 1.0, 0.0), (False, True), None, ()),
}


def structure(model) -> Structure:
    """The structure of ``model``: one of :data:`MODELS` or a :class:`Template`."""
    if isinstance(model, Template):
        return _template(model)
    if isinstance(model, str) and model.lower() in _FAMILIES:
        return _FAMILIES[model.lower()]
    raise ValueError(f"model must be one of {', '.join(map(repr, MODELS))} or a pidjax.Template; got {model!r}")


def coefficients(spec: Structure, params):
    """``(num, den)`` of the parameters ``params`` (natural, not logarithmic),
    highest power first, as jax arrays."""
    if spec.name == "sopdt":
        gain, tau, damping = params[0], params[1], params[2]
        return jnp.stack([gain]), jnp.stack([tau * tau, 2.0 * damping * tau, jnp.ones_like(tau)])

    def fill(entries):
        return jnp.stack([params[v.index] if isinstance(v, Free) else jnp.asarray(v, params.dtype) for v in entries])

    return fill(spec.num), fill(spec.den)


def from_coefficients(spec: Structure, num, den):
    """The parameters whose coefficients are ``num`` and ``den`` (numpy, the
    same layout as the structure's, scaled so that its fixed entries hold),
    or None where none has them (a time constant <= 0)."""
    values = np.zeros(len(spec.names))
    if spec.name == "sopdt":
        a2, a1, a0 = den / den[-1]
        gain = num[0] / den[-1]
        if not (a2 > 0 and a1 > 0):
            return None
        tau = math.sqrt(a2)
        return np.array([gain, tau, a1 / (2.0 * tau)])
    for entries, given in ((spec.num, num), (spec.den, den)):
        for v, g in zip(entries, given, strict=True):
            if isinstance(v, Free):
                values[v.index] = g
    if any(log and not value > 0 for log, value in zip(spec.logarithmic, values, strict=True)):
        return None
    return values


def plant(spec: Structure, params, delay):
    """The pidjax plant of fitted parameters: the family's own class where it
    has one, else a :class:`TransferFunction`."""
    p = [float(v) for v in params]
    delay = float(delay)
    if spec.name == "fopdt":
        return FOPDT(p[0], p[1], delay)
    if spec.name == "ipdt":
        return IPDT(p[0], delay)
    if spec.name == "sopdt":
        gain, tau, damping = p
        if damping >= 1.0:
            root = math.sqrt(damping * damping - 1.0)
            # tau / (damping + root), not tau (damping - root): no cancellation at large damping.
            return SOPDT(gain, tau * (damping + root), tau / (damping + root), delay)
        return underdamped(gain, tau, damping, delay)
    num, den = coefficients(spec, jnp.asarray(p))
    return TransferFunction(np.asarray(num), np.asarray(den), delay)


def describe(spec: Structure) -> str:
    """The structure in words, for reports and errors."""
    if spec.name in MODEL_FORMS:
        return MODEL_FORMS[spec.name]

    def poly(entries, names):
        n = len(entries) - 1
        terms = []
        for i, v in enumerate(entries):
            coefficient = names[v.index] if isinstance(v, Free) else f"{v:g}"
            if coefficient == "0":
                continue
            power = n - i
            terms.append(coefficient + ("" if power == 0 else " s" if power == 1 else f" s^{power}"))
        return " + ".join(terms)

    return f"({poly(spec.num, spec.names)}) / ({poly(spec.den, spec.names)}) e^{{-delay s}}"
