"""Argument checks shared by every layer, so that none imports a layer
above it for them: each raises ValueError naming the argument and what is
allowed, before anything is compiled; :func:`concrete` tells a value known
now from one traced, which only a check of the known can see."""

from __future__ import annotations

import math

import jax
import numpy as np


def concrete(x):
    """A numpy copy of ``x``, or None when it is traced."""
    if isinstance(x, jax.core.Tracer):
        return None
    try:
        return np.asarray(x)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return None


def check_integer(name, value, least):
    """``value`` as an int, or ValueError naming ``name`` unless it is an integer >= ``least``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise ValueError(f"{name} must be an integer >= {least}; got {value!r}")
    return int(value)


def check_choice(name, value, allowed):
    """ValueError naming ``name`` unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, allowed))}; got {value!r}")


def check_positive_float(name, value):
    """``value`` as a float, or ValueError naming ``name`` unless it is finite and > 0."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive finite number (a Python float); got {value!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number; got {value!r}")
    return value


def check_sampling(dt, horizon):
    """``(dt, horizon, n_samples)``: the sample time, the last sample time and
    the samples at ``k dt`` for ``k = 0 ... floor(horizon / dt)``."""
    dt = check_positive_float("dt", dt)
    horizon = check_positive_float("horizon", horizon)
    if horizon < dt:
        raise ValueError(f"horizon must be at least dt ({dt}); got {horizon}")
    # Tolerant of rounding: 15 / 0.01 is 1499.9999999999998.
    n_samples = int(math.floor(horizon / dt + 1e-9)) + 1
    return dt, horizon, n_samples
