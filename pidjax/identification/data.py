"""The measured record: checked, shifted to start at 0, and padded to a
length shared by records of similar size (so that a second record of about
the same length reuses the compiled fit)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# Samples after the input's first change, at least: fewer cannot show a
# response and its time scale.
MIN_RESPONSE_SAMPLES = 10
# Sample intervals within this fraction of their mean are even: the fit
# then takes one interval for all.
_UNIFORM = 1e-9
# Records are padded to a multiple of this many samples (weight 0 beyond the data).
_BUCKET = 256


class Record(NamedTuple):
    """A checked record, padded: ``times`` from 0, ``inputs`` as deviations
    from the first input sample, ``weights`` 1 on the data and 0 on the
    padding."""

    times: np.ndarray  # (m,)
    inputs: np.ndarray  # (m,)
    outputs: np.ndarray  # (m,)
    weights: np.ndarray  # (m,)
    samples: int  # the data's own length
    start_time: float  # t[0]
    input_at_rest: float  # u[0]
    first_change: int  # index of the input's first change
    noise: float  # robust estimate of the output noise's deviation
    uniform: bool  # evenly spaced samples


def _vector(name, values):
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of real numbers; got {type(values).__name__}") from None
    if array.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional (one sample per entry); got shape {array.shape}")
    bad = ~np.isfinite(array)
    if bad.any():
        first = int(np.argmax(bad))
        raise ValueError(
            f"{name} must be finite: {name}[{first}] is {array[first]} ({int(bad.sum())} of {array.size} samples); "
            "drop or fill those samples"
        )
    return array


def noise_level(y, held=None):
    """The deviation of white noise on ``y``, from the median absolute
    deviation of its differences (those where ``held``, if given): a smooth
    response adds little to them."""
    d = np.diff(y)
    if held is not None and held.sum() > MIN_RESPONSE_SAMPLES:
        d = d[held]
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


def record(t, u, y, parameters: int) -> Record:
    """The checked, padded record of the samples ``t``, ``u``, ``y`` for a
    model of ``parameters`` fitted parameters; ValueError naming what is
    wrong with them."""
    t, u, y = _vector("t", t), _vector("u", u), _vector("y", y)
    if not t.size == u.size == y.size:
        raise ValueError(f"t, u and y must have one entry per sample each; got {t.size}, {u.size} and {y.size}")
    least = parameters + MIN_RESPONSE_SAMPLES
    if t.size < least:
        raise ValueError(f"the record is too short: {t.size} samples, where this model needs {least} at least")
    steps = np.diff(t)
    if not (steps > 0).all():
        k = int(np.argmax(~(steps > 0)))
        raise ValueError(f"t must increase strictly: t[{k + 1}] = {t[k + 1]} follows t[{k}] = {t[k]}")
    span_u = np.ptp(u)
    if span_u == 0:
        raise ValueError(f"u is constant ({u[0]}): no excitation, nothing to identify; apply a step or another test")
    if np.ptp(y) == 0:
        raise ValueError(f"y is constant ({y[0]}): the output never responded to the input")
    changed = np.abs(u - u[0]) > 1e-12 * max(span_u, np.abs(u).max())
    first = int(np.argmax(changed))
    after = t.size - first
    if after < MIN_RESPONSE_SAMPLES:
        raise ValueError(
            f"the record is too short: the input first changes at t = {t[first]}, leaving {after} samples "
            f"to show a response, where {MIN_RESPONSE_SAMPLES} are needed at least"
        )
    # The noise from the differences over which the input held still (and
    # over the one before): a switching input's kick left out. It is only
    # reported, beside the residual.
    held = np.concatenate([[False], u[2:] == u[1:-1]]) & np.concatenate([[False], u[1:-1] == u[:-2]])
    noise = noise_level(y, held)
    m = -(-t.size // _BUCKET) * _BUCKET
    extra = m - t.size
    times = t - t[0]
    # The padding continues the time axis at the last interval, the input
    # held at its last value; its weight 0 keeps it out of the fit.
    last_step = steps[-1]
    padded_times = np.concatenate([times, times[-1] + last_step * np.arange(1, extra + 1)])
    inputs = np.concatenate([u - u[0], np.full(extra, u[-1] - u[0])])
    outputs = np.concatenate([y, np.full(extra, y[-1])])
    weights = np.concatenate([np.ones(t.size), np.zeros(extra)])
    uniform = bool(np.ptp(steps) <= _UNIFORM * steps.mean())
    return Record(padded_times, inputs, outputs, weights, int(t.size), float(t[0]), float(u[0]), first, noise, uniform)
