"""Least squares through the open-loop simulator: Levenberg-Marquardt from
several starts at once, in one compiled program.

The fitted output is ``y(t) = y_rest + slope (t - t_0) + G(s) e^{-delay s}
(u - u_0)``, the response of the plant at rest (``u = u_0`` before the
record, held between samples; see :mod:`pidjax.identification.response`)
on an unknown level ``y_rest``; an integrating plant adds the ``slope`` of
an input off its balance. Each start runs Levenberg-Marquardt with
Marquardt's scaling (the damped Gauss-Newton step ``(J^T J + lambda
diag(J^T J)) step = -J^T r``, the delay projected onto ``[0,
max_delay]``) until a step lowers the cost by less than a part in 1e10
(converged) or no step lowers it (a stall). The best start wins, if its
fit explains the output better than noise does (:data:`MIN_F_STATISTIC`).
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from pidjax.identification.data import record
from pidjax.identification.response import model_output
from pidjax.identification.result import Identification
from pidjax.identification.starts import estimates
from pidjax.identification.structures import Structure, describe, plant, structure
from pidjax.sim.linalg import solve

# Starts per fit: a fixed number, so that every record of a size shares its
# program; the estimates fill them, then their variations.
STARTS = 12
# The search's variations of an estimate: its time constants (and damping)
# scaled, its delay scaled; every estimate takes the first before any takes
# the next, so that a few estimates get all of them.
_VARIATIONS = ((1.0, 1.0), (2.0, 0.7), (0.5, 1.3), (1.0, 0.5), (0.7, 1.3), (1.5, 0.7), (3.0, 1.0), (0.3, 1.0))
# A step that lowers the cost by less than this, relative, ends a start's search.
_TOLERANCE = 1e-10
_DAMPING_START, _DAMPING_MIN, _DAMPING_MAX = 1e-3, 1e-12, 1e12
# After this many iterations, a start whose cost is above this multiple of
# the best start's stops.
_WARMUP, _HOPELESS = 15, 2.0
# Time constants within these multiples of the shortest sample interval and
# of the record's length (in the logarithm the search works in).
_SHORTEST, _LONGEST = 1e-2, 1e3
_DAMPING_RANGE = (1e-3, 1e3)
# The fitted plant must explain this many times more of the output's
# variation, per parameter, than the noise does (the F statistic against
# the model without a plant: its level, and an integrating plant's drift).
MIN_F_STATISTIC = 10.0


def _layout(spec: Structure):
    """Sizes of the fitted vector: the plant's parameters, the delay (unless
    fixed), the level and, for an integrating plant, the slope."""
    free_delay = spec.fixed_delay is None
    return len(spec.names), free_delay, spec.integrating


def _natural(spec: Structure, theta):
    """The named parameters ``[plant..., delay, level, (slope)]`` of the
    search's vector (the logarithms taken back)."""
    p, free_delay, _ = _layout(spec)
    logarithmic = jnp.asarray(spec.logarithmic, bool)
    params = jnp.where(logarithmic, jnp.exp(theta[:p]), theta[:p])
    delay = theta[p : p + 1] if free_delay else jnp.full((1,), spec.fixed_delay, theta.dtype)
    return jnp.concatenate([params, delay, theta[p + free_delay :]])


def _searches(spec, rec_arrays, starts, lower, upper, iterations, uniform):
    """Levenberg-Marquardt from every start at once: ``(theta, cost,
    iterations, converged)`` per start. A start whose cost stays above
    :data:`_HOPELESS` times the best's after :data:`_WARMUP` iterations
    stops there, so that a start gone astray does not hold up the others."""
    times, inputs, outputs, weights = rec_arrays

    def residual(th):
        # A where, not a product: a candidate that overflows in the padding
        # alone must not turn the cost to NaN.
        return jnp.where(weights > 0, model_output(spec, _natural(spec, th), times, inputs, uniform) - outputs, 0.0)

    def cost_of(r):
        c = r @ r
        return jnp.where(jnp.isfinite(c), c, jnp.inf)

    def step(th, cost, damping):
        r, jacobian = residual(th), jax.jacfwd(residual)(th)
        jacobian = jnp.where(jnp.isfinite(jacobian), jacobian, 0.0)
        normal = jacobian.T @ jacobian
        scale = jnp.diag(normal) + 1e-30
        change = solve(normal + damping * jnp.diag(scale), -(jacobian.T @ r))
        candidate = jnp.clip(th + jnp.where(jnp.isfinite(change), change, 0.0), lower, upper)
        new = cost_of(residual(candidate))
        better = new < cost
        converged = (better & (cost - new <= _TOLERANCE * cost)) | (new == 0)
        # No step lowers the cost however short: a stall, which ends the
        # start's search without calling it converged.
        stalled = damping >= _DAMPING_MAX
        damping = jnp.clip(jnp.where(better, damping * 0.3, damping * 4.0), _DAMPING_MIN, _DAMPING_MAX)
        return jnp.where(better, candidate, th), jnp.where(better, new, cost), damping, converged, stalled

    def active(state):
        _, cost, _, it, done, _, _ = state
        hopeless = (it >= _WARMUP) & (cost > _HOPELESS * jnp.min(cost))
        return ~done & ~hopeless

    def body(state):
        th, cost, damping, it, done, counts, converged_so_far = state
        moving = active(state)
        th_new, cost_new, damping_new, converged, stalled = jax.vmap(step)(th, cost, damping)
        keep = moving[:, None]
        return (
            jnp.where(keep, th_new, th),
            jnp.where(moving, cost_new, cost),
            jnp.where(moving, damping_new, damping),
            it + 1,
            done | (moving & (converged | stalled)),
            counts + moving,
            converged_so_far | (moving & converged),
        )

    def going(state):
        return jnp.any(active(state)) & (state[3] < iterations)

    costs = jax.vmap(lambda th: cost_of(residual(th)))(starts)
    damping = jnp.full(starts.shape[:1], _DAMPING_START, starts.dtype)
    flags = jnp.zeros(starts.shape[:1], bool)
    counts = jnp.zeros(starts.shape[:1], jnp.int32)
    start = (starts, costs, damping, jnp.zeros((), jnp.int32), flags, counts, flags)
    th, cost, _, _, _, counts, converged = lax.while_loop(going, body, start)
    return th, cost, counts, converged


@partial(jax.jit, static_argnames=("spec", "iterations", "uniform"))
def _fit(spec, times, inputs, outputs, weights, starts, lower, upper, iterations, uniform):
    """Every start's search, in one program."""
    return _searches(spec, (times, inputs, outputs, weights), starts, lower, upper, iterations, uniform)


@partial(jax.jit, static_argnames=("spec", "uniform"))
def _fitted(spec, times, inputs, natural, uniform):
    """The output at the named parameters and its Jacobian in them."""
    output = model_output(spec, natural, times, inputs, uniform)
    return output, jax.jacfwd(lambda ph: model_output(spec, ph, times, inputs, uniform))(natural)


def _start_vectors(spec, rec, found, max_delay):
    """The search's starting vectors ``(STARTS, size)`` from the estimates."""
    p, free_delay, integrating = _layout(spec)
    logarithmic = np.asarray(spec.logarithmic, bool)
    level = float(np.mean(rec.outputs[: rec.first_change + 1]))
    given = dict(spec.start)
    vectors = []
    for variation in _VARIATIONS:
        for params, delay in found:
            if len(vectors) == STARTS:
                break
            params = np.array(params, float)
            for k, name in enumerate(spec.names):
                if name in given:
                    params[k] = given[name]
            params = np.where(logarithmic, params * variation[0], params)
            head = np.where(logarithmic, np.log(np.where(logarithmic, params, 1.0)), params)
            tail = [min(delay * variation[1], max_delay)] if free_delay else []
            vector = np.concatenate([head, tail, [level], [0.0] if integrating else []])
            if not any(np.array_equal(vector, v) for v in vectors):
                vectors.append(vector)
    if not vectors:
        raise ValueError(
            f"no starting estimate for the model {describe(spec)}: the data do not fit its form "
            "(such as a time constant <= 0); try another model"
        )
    while len(vectors) < STARTS:
        vectors.extend(vectors[: STARTS - len(vectors)])
    return np.stack(vectors[:STARTS])


def _bounds(spec, rec, max_delay):
    p, free_delay, integrating = _layout(spec)
    span = rec.times[rec.samples - 1]
    shortest = float(np.min(np.diff(rec.times[: rec.samples])))
    logarithmic = np.asarray(spec.logarithmic, bool)
    low = np.where(logarithmic, math.log(_SHORTEST * shortest), -np.inf)
    high = np.where(logarithmic, math.log(_LONGEST * span), np.inf)
    # The damping has no unit: its own bounds.
    dimensionless = np.array([name == "damping" for name in spec.names])
    low = np.where(dimensionless, math.log(_DAMPING_RANGE[0]), low)
    high = np.where(dimensionless, math.log(_DAMPING_RANGE[1]), high)
    extra = 1 + integrating
    lower = np.concatenate([low, [0.0] if free_delay else [], np.full(extra, -np.inf)])
    upper = np.concatenate([high, [max_delay] if free_delay else [], np.full(extra, np.inf)])
    return lower, upper


def identify(t, u, y, model="fopdt", *, max_delay=None, iterations: int = 200) -> Identification:
    """Fit a plant with a dead time to a sampled input/output record.

    Least squares through the exact open-loop response of the model (the
    input held between its samples, the dead time a fitted parameter),
    from several starting estimates at once (the integral equation at the
    best delays of a grid, and the two-point method for a step test).

    Args:
        t, u, y: the samples' times (increasing, from any origin, any
            spacing), the plant's input and its measured output. The plant
            is taken at rest before the record with the input at ``u[0]``;
            its output's level there is fitted, and an integrating plant's
            drift too.
        model: ``"fopdt"``, ``"sopdt"`` (real or complex poles), ``"ipdt"``,
            ``"ifopdt"`` (FOPDT with an integrator) or a
            :class:`pidjax.Template` with free coefficients.
        max_delay: the largest delay considered (default 95 % of the record
            after the input's first change).
        iterations: Levenberg-Marquardt iterations per start, at most.

    Returns:
        an :class:`Identification`: the plant, the parameters with their
        standard errors, the residual, R^2 and the plot of the fit.

    Raises:
        ValueError: on bad data (NaN, a constant input or output, a record
            without a response or too short for the model) or arguments,
            each saying what is wrong.
    """
    spec = structure(model)
    p, free_delay, integrating = _layout(spec)
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
        raise ValueError(f"iterations must be an integer >= 1; got {iterations!r}")
    fitted_count = p + free_delay + 1 + integrating
    rec = record(t, u, y, fitted_count)
    after = float(rec.times[rec.samples - 1] - rec.times[rec.first_change])
    if max_delay is None:
        max_delay = 0.95 * after
    elif isinstance(max_delay, bool) or not isinstance(max_delay, (int, float, np.integer, np.floating)):
        raise ValueError(f"max_delay must be a number > 0 (s), or None; got {max_delay!r}")
    elif not 0 < max_delay <= rec.times[rec.samples - 1]:
        span = rec.times[rec.samples - 1]
        raise ValueError(f"max_delay must be > 0 and within the record's {span:g} s; got {max_delay}")
    max_delay = float(max_delay)
    if spec.fixed_delay is not None and not spec.fixed_delay < after:
        raise ValueError(
            f"Template.delay = {spec.fixed_delay} leaves no response in the record: the input first changes "
            f"{after:g} s before its end"
        )
    found = estimates(spec, rec, max_delay)
    starts = _start_vectors(spec, rec, found, max_delay)
    lower, upper = _bounds(spec, rec, max_delay)
    with jax.enable_x64(True):
        arrays = [jnp.asarray(a, jnp.float64) for a in (rec.times, rec.inputs, rec.outputs, rec.weights)]
        theta, costs, counts, done = _fit(
            spec, *arrays, jnp.asarray(starts), jnp.asarray(lower), jnp.asarray(upper), int(iterations), rec.uniform
        )
        costs = np.asarray(costs)
        best = int(np.argmin(costs))
        if not np.isfinite(costs[best]):
            raise ValueError(
                f"no start gave a finite fit of the model {describe(spec)}: every candidate's response "
                "overflowed (an unstable structure?); give Template.start values or another model"
            )
        natural = _natural(spec, theta[best])
        output, jacobian = _fitted(spec, arrays[0], arrays[1], natural, rec.uniform)
        natural, output, jacobian = np.asarray(natural), np.asarray(output), np.asarray(jacobian)
    return _result(spec, rec, natural, output, jacobian, free_delay, int(counts[best]), bool(done[best]), max_delay)


def _baseline(rec, integrating):
    """The residual sum of squares of the output without a plant: its mean,
    with an integrating plant's drift a straight line."""
    n = rec.samples
    columns = [np.ones(n)] + ([rec.times[:n]] if integrating else [])
    matrix = np.stack(columns, axis=1)
    solution, *_ = np.linalg.lstsq(matrix, rec.outputs[:n], rcond=None)
    residual = rec.outputs[:n] - matrix @ solution
    return float(residual @ residual), matrix.shape[1]


def _result(spec, rec, natural, output, jacobian, free_delay, iterations, converged, max_delay):
    n = rec.samples
    p = len(spec.names)
    names = [*spec.names, "delay", "output_at_rest"] + (["initial_slope"] if spec.integrating else [])
    fitted = [i for i in range(len(names)) if free_delay or names[i] != "delay"]
    residual = output[:n] - rec.outputs[:n]
    rss = float(residual @ residual)
    dof = n - len(fitted)
    variance = rss / dof
    base, base_count = _baseline(rec, spec.integrating)
    extra = len(fitted) - base_count
    statistic = (base - rss) / extra / max(variance, 1e-300 * max(base, 1e-300))
    if statistic < MIN_F_STATISTIC:
        raise ValueError(
            f"y does not respond to u within the record: the fitted plant explains no more of the output than "
            f"noise does (F = {statistic:.3g} against a level{' and a drift' if spec.integrating else ''}, where "
            f"{MIN_F_STATISTIC:g} is needed); the record is too short for the delay, or the step too small"
        )
    jac = jacobian[:n][:, fitted]
    normal = jac.T @ jac
    # Inverted with the columns scaled to unit norm, so that its condition is
    # that of the parameters' correlation, not of their units. A parameter
    # the data do not determine (its column nil, or the matrix singular) has
    # an infinite standard error.
    scale = np.sqrt(np.diag(normal))
    undetermined = scale == 0
    scale[undetermined] = 1.0
    scaled = normal / np.outer(scale, scale)
    try:
        inverse = np.linalg.inv(scaled)
    except np.linalg.LinAlgError:
        inverse = np.full_like(scaled, np.inf)
    covariance = variance * inverse / np.outer(scale, scale)
    covariance[undetermined, :] = covariance[:, undetermined] = np.inf
    errors = dict.fromkeys(names)
    for row, i in enumerate(fitted):
        value = covariance[row, row]
        errors[names[i]] = float(math.sqrt(value)) if value >= 0 else math.inf
    total = float(np.sum((rec.outputs[:n] - rec.outputs[:n].mean()) ** 2))
    parameters = {name: float(value) for name, value in zip(names, natural, strict=True)}
    return Identification(
        plant=plant(spec, natural[:p], natural[p]),
        model=spec.name,
        form=describe(spec),
        parameters=parameters,
        standard_errors=errors,
        covariance=covariance,
        covariance_names=tuple(names[i] for i in fitted),
        residual_rms=math.sqrt(rss / n),
        r_squared=1.0 - rss / total,
        noise=rec.noise,
        times=rec.times[:n] + rec.start_time,
        inputs=rec.inputs[:n] + rec.input_at_rest,
        outputs=rec.outputs[:n].copy(),
        fitted=output[:n],
        input_at_rest=rec.input_at_rest,
        iterations=iterations,
        converged=converged,
        max_delay=max_delay,
        spec=spec,
    )
