"""Starting estimates for the fit, from the data alone.

The integral equation (the area methods' idea, made general): dividing
``den(s) y = num(s) e^{-delay s} u`` by ``s^n`` turns it into one linear
in the coefficients, ``sum_i den_i I^i y = sum_j num_j I^(n-m+j) u(t -
delay) + c_0 + c_1 t + ... + c_n t^n``, where ``I`` integrates from the
record's start and the polynomial takes the unknown initial level, drift
and state (Wang, Guo and Zhang 2001; Ahmed, Huang and Shah 2007). For each
delay of a grid, ordinary least squares gives the coefficients; the best
few delays start the fit. For a record with one dominant step, the
two-point method (Smith 1972: 28.3 % and 63.2 % of the response, ``T =
1.5 (t63 - t28)``, ``L = t63 - T``) adds its first-order estimate.

References:
    Wang, Q.-G., Guo, X. and Zhang, Y. (2001), Direct identification of
    continuous time delay systems from step responses, J. Process Control
    11(5), 531-542.
    Ahmed, S., Huang, B. and Shah, S. L. (2007), Novel identification
    method from step response, Control Engineering Practice 15(5), 545-556.
    Smith, C. L. (1972), Digital Computer Process Control, Intext.
"""

from __future__ import annotations

import numpy as np

from pidjax.identification.data import Record
from pidjax.identification.structures import Free, Structure, from_coefficients

# Delays tried by the integral equation, evenly from 0 to 80 % of the bound.
_DELAY_GRID = 48
# The best delays of the grid (separate local minima) that start a fit each.
_BEST_DELAYS = 3
# ... of those whose equation error is within this multiple of the best's.
_CLOSE = 10.0
# The share of the input's total variation in one step for the two-point method.
_STEP_SHARE = 0.9


def _integrals(times, values):
    """The running trapezoidal integral of ``values`` (..., m) over ``times`` from 0."""
    steps = np.diff(times)
    parts = 0.5 * steps * (values[..., 1:] + values[..., :-1])
    return np.concatenate([np.zeros_like(values[..., :1]), np.cumsum(parts, axis=-1)], axis=-1)


def _held(times, inputs, delays):
    """``u(t - delay)`` at the samples and its running integral, exactly, for
    the input held between its samples (0 before the record): (delays, m) each."""
    shifted = times[None, :] - np.asarray(delays)[:, None]
    k = np.searchsorted(times, shifted, side="right") - 1
    arrived, k = k >= 0, np.maximum(k, 0)
    value = np.where(arrived, inputs[k], 0.0)
    running = np.concatenate([[0.0], np.cumsum(inputs[:-1] * np.diff(times))])
    integral = np.where(arrived, running[k] + value * (shifted - times[k]), 0.0)
    return value, integral


def integral_equation(spec: Structure, rec: Record, delays):
    """For each of ``delays``, the coefficients ``(num, den)`` of the
    structure's linear form that solve the integral equation in least
    squares, and its residual's sum of squares."""
    n = rec.samples
    times, inputs, outputs = rec.times[:n], rec.inputs[:n], rec.outputs[:n]
    order, num_degree = spec.order, len(spec.num) - 1
    count = len(delays)
    y_integrals = [outputs]
    for _ in range(order):
        y_integrals.append(_integrals(times, y_integrals[-1]))
    held, first = _held(times, inputs, delays)
    u_integrals = [held, first]
    for _ in range(order - 1):
        u_integrals.append(_integrals(times, u_integrals[-1]))
    scale = times[-1]
    columns, free, rhs = [], [], np.zeros((count, n))
    for i, entry in enumerate(spec.den):
        if isinstance(entry, Free):
            columns.append(np.broadcast_to(y_integrals[i], (count, n)))
            free.append(("den", i))
        else:
            rhs = rhs - entry * y_integrals[i]
    for j, entry in enumerate(spec.num):
        column = u_integrals[order - num_degree + j]
        if isinstance(entry, Free):
            columns.append(-column)
            free.append(("num", j))
        else:
            rhs = rhs + entry * column
    for k in range(order + 1):
        columns.append(np.broadcast_to(-((times / scale) ** k), (count, n)))
    matrix = np.stack(columns, axis=-1)
    # The normal equations with unit columns: the estimates only start the
    # search, and one batched solve serves every delay at once.
    norms = np.linalg.norm(matrix, axis=1, keepdims=True)
    norms[norms == 0] = 1.0
    unit = matrix / norms
    normal = np.einsum("dmi,dmj->dij", unit, unit)
    solution = np.linalg.solve(
        normal + 1e-13 * np.eye(normal.shape[-1]), np.einsum("dmi,dm->di", unit, rhs)[..., None]
    )[..., 0]
    solution = solution / norms[:, 0, :]
    residual = np.einsum("dmi,di->dm", matrix, solution) - rhs
    results = []
    for d in range(count):
        num = np.array([0.0 if isinstance(e, Free) else e for e in spec.num])
        den = np.array([0.0 if isinstance(e, Free) else e for e in spec.den])
        for (part, index), value in zip(free, solution[d], strict=False):
            (num if part == "num" else den)[index] = value
        results.append((num, den, float(residual[d] @ residual[d])))
    return results


def _local_minima(costs, count):
    """Indices of up to ``count`` of the smallest local minima of ``costs``."""
    padded = np.concatenate([[np.inf], costs, [np.inf]])
    minima = [i for i in range(len(costs)) if padded[i + 1] <= padded[i] and padded[i + 1] <= padded[i + 2]]
    minima = [i for i in minima if np.isfinite(costs[i])]
    return sorted(minima, key=lambda i: costs[i])[:count]


def two_point(rec: Record):
    """Smith's first-order ``(gain, time_constant, delay)`` of a record
    whose input's variation is one step, else None."""
    n = rec.samples
    times, inputs, outputs = rec.times[:n], rec.inputs[:n], rec.outputs[:n]
    jumps = np.diff(inputs)
    total = np.abs(jumps).sum()
    k = int(np.argmax(np.abs(jumps)))
    if total == 0 or abs(jumps[k]) < _STEP_SHARE * total:
        return None
    before = outputs[: k + 1].mean()
    tail = max(n // 10, 1)
    after = outputs[-tail:].mean()
    change = after - before
    if change == 0:
        return None
    fraction = (outputs[k + 1 :] - before) / change
    step_time = times[k + 1]

    def crossing(level):
        above = np.nonzero(fraction >= level)[0]
        return None if above.size == 0 else times[k + 1 + above[0]] - step_time

    t28, t63 = crossing(0.283), crossing(0.632)
    if t28 is None or t63 is None or not t63 > t28:
        return None
    time_constant = 1.5 * (t63 - t28)
    return change / jumps[k], time_constant, max(t63 - time_constant, 0.0)


def _from_first_order(spec: Structure, gain, time_constant):
    """A structure's parameters from a first-order estimate, where it has an
    obvious one."""
    if spec.name == "fopdt":
        return np.array([gain, time_constant])
    if spec.name == "sopdt":
        return np.array([gain, 0.5 * time_constant, 1.0])
    return None


def estimates(spec: Structure, rec: Record, max_delay: float):
    """Starting ``(parameters, delay)`` pairs: the integral equation's at its
    best delays, and the two-point method's where it applies."""
    delays = np.linspace(0.0, 0.8 * max_delay, _DELAY_GRID) if spec.fixed_delay is None else [spec.fixed_delay]
    fits = integral_equation(spec, rec, delays)
    params = [from_coefficients(spec, num, den) for num, den, _ in fits]
    costs = np.array([cost if p is not None else np.inf for (_, _, cost), p in zip(fits, params, strict=True)])
    best = _local_minima(costs, _BEST_DELAYS)
    found = [(params[i], float(delays[i])) for i in best if costs[i] <= _CLOSE * costs[best[0]]]
    smith = two_point(rec)
    if smith is not None:
        first = _from_first_order(spec, smith[0], smith[1])
        if first is not None:
            found.append((first, smith[2] if spec.fixed_delay is None else spec.fixed_delay))
    return found
