"""Gradient refinement of a GA's result through the differentiable simulator."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import lax

from pidjax._checks import check_integer


class Refinement(NamedTuple):
    """The best point the descent visited, per run.

    Attributes:
        gains: ``(runs, genes)``, inside the bounds.
        value: ``(runs,)`` its value, never above ``start_value``.
        start_value: ``(runs,)`` the value at the starting point.
        improvement: ``(runs,)`` relative decrease, ``1 - value / start_value``.
        trace: ``(runs, steps)`` the value at every step of the descent.
    """

    gains: jnp.ndarray
    value: jnp.ndarray
    start_value: jnp.ndarray
    improvement: jnp.ndarray
    trace: jnp.ndarray


DEFAULT_OPTIMIZER = optax.adam(1e-3)


def check_settings(optimizer, steps, steps_name="steps"):
    """The optimiser (Adam 1e-3 for None) and step count, or ValueError."""
    if optimizer is not None and not isinstance(optimizer, optax.GradientTransformation):
        raise ValueError(f"optimizer must be an optax.GradientTransformation; got {type(optimizer).__name__}")
    return (DEFAULT_OPTIMIZER if optimizer is None else optimizer), check_integer(steps_name, steps, 1)


def _keep_better(best_u, best_value, u, values):
    better = values < best_value
    return jnp.where(better[:, None], u, best_u), jnp.where(better, values, best_value)


def refine(
    fitness: Callable,
    start,
    lower,
    upper,
    *,
    optimizer: optax.GradientTransformation | None = None,
    steps: int = 200,
    on_step: Callable | None = None,
) -> Refinement:
    """Descend ``fitness`` from ``start`` with an optax optimiser, inside the box.

    The descent runs in box coordinates ``u = (x - lower) / (upper - lower)``,
    clipped to ``[0, 1]`` after every update, so one learning rate suits gains
    of any scale. Unstable loops carry pidjax's constant penalty, whose
    gradient is zero: a step into them is never kept, because the result is
    the best point visited, not the last. Runs stay independent as long as the
    optimiser is elementwise (Adam, SGD, ...) and each run's value depends
    on its own genes alone: the gradient is differentiated forward, along
    each gene in every run at once, so a fitness that mixes runs (a mean
    over the batch, say) gets a wrong gradient, and a step costs about one
    evaluation per gene.

    Args:
        fitness: ``(runs, genes) -> (runs,)`` values to minimise,
            differentiable forward (``jax.jvp``; not through a
            ``jax.custom_vjp``), each run's value a function of its own
            genes alone.
        start: ``(runs, genes)`` starting points, for example the GA's best.
        lower, upper: the box, ``(genes,)`` or ``(runs, genes)``.
        optimizer: an ``optax.GradientTransformation``; by default
            ``optax.adam(1e-3)`` in box coordinates.
        steps: gradient steps.
        on_step: called in the trace with the step's number (from 1) after
            each step, for progress reports.

    Returns:
        :class:`Refinement`.
    """
    optimizer, steps = check_settings(optimizer, steps)
    start = jnp.asarray(start)
    dtype = start.dtype if jnp.issubdtype(start.dtype, jnp.floating) else jnp.result_type(float)
    start = start.astype(dtype)
    lower = jnp.broadcast_to(jnp.asarray(lower, dtype), start.shape)
    width = jnp.broadcast_to(jnp.asarray(upper, dtype), start.shape) - lower
    safe_width = jnp.where(width > 0, width, 1.0)

    def objective(u):
        return fitness(lower + u * width)

    basis = jnp.eye(start.shape[-1], dtype=dtype)

    def value_and_gradient(u):
        """The values and each run's gradient, differentiated forward along
        every gene at once in all runs (they are independent): a tangent per
        gene through one pass, where reverse mode compiled about twice as
        long and stored every step of the simulations (see the
        documentation's benchmarks, Compilation)."""

        def along(direction):
            return jax.jvp(objective, (u,), (jnp.broadcast_to(direction, u.shape),))

        return jax.vmap(along, out_axes=(None, -1))(basis)

    def step(carry, number):
        u, opt_state, best_u, best_value = carry
        values, gradient = value_and_gradient(u)
        gradient = jnp.where(jnp.isfinite(gradient), gradient, 0.0)
        best_u, best_value = _keep_better(best_u, best_value, u, values)
        updates, opt_state = optimizer.update(gradient, opt_state, u)
        u = jnp.clip(optax.apply_updates(u, updates), 0.0, 1.0)
        if on_step is not None:
            on_step(number + 1)
        return (u, opt_state, best_u, best_value), values

    u0 = jnp.clip((start - lower) / safe_width, 0.0, 1.0)
    # The first step evaluates the start: its value is the trace's first.
    init = (u0, optimizer.init(u0), u0, jnp.full(u0.shape[:1], jnp.inf, dtype))
    (u, _, best_u, best_value), trace = lax.scan(step, init, jnp.arange(steps))
    start_value = trace[0]
    best_u, best_value = _keep_better(best_u, best_value, u, objective(u))
    improvement = 1.0 - best_value / jnp.where(start_value != 0, start_value, 1.0)
    return Refinement(lower + best_u * width, best_value, start_value, improvement, trace.T)
