"""The real-coded GA of the paper's toolbox (GAOT), as pure JAX functions.

Everything is written for one GA run and vmapped over runs, so that many
independent runs advance together: one generation of every run is one
selection, one set of operators and one call of the fitness function on the
whole (runs, population, 3) batch. The state is a small pytree in the
ask/tell style; a whole run is one ``lax.scan`` over generations.

GAOT (Houck, Joines and Kay, 1995) as the paper used it, with its defaults:

* initialisation: every gene uniform within its bounds;
* normalised geometric selection: rank ``r`` (1 = best) drawn with
  probability ``q' (1 - q)**(r - 1)``, ``q' = q / (1 - (1 - q)**P)``,
  ``P`` draws with replacement;
* crossovers, a fixed number of pairs per generation: arithmetic (one
  ``a ~ U(0, 1)``, children ``a p1 + (1 - a) p2`` and ``(1 - a) p1 + a p2``),
  heuristic (``best + a (best - worst)``, ``a`` redrawn up to ``retries``
  times until inside the bounds, else the worse parent; the second child is
  the better parent) and simple (one cut point, tails swapped);
* mutations, a fixed number of members per generation: uniform (one gene
  redrawn within its bounds), boundary (one gene set to a bound, either with
  probability 1/2), non-uniform (one gene moved toward a bound, either with
  probability 1/2, by ``y (u (1 - g / G))**b`` of its distance ``y`` to it)
  and multi-non-uniform (the same on every gene). A single gene is drawn as
  GAOT draws it, ``round(u (n - 1))``, so the middle gene of three is chosen
  half the time;
* elitism: the best member found so far replaces the worst of the new
  population.

Where pidjax departs from GAOT, for vectorisation: each generation the
operators act on distinct members of the selected population (GAOT picks
them one after another, with replacement, so a member may be changed twice),
and the whole population is evaluated once per generation. The paper's
"mutation rate around 0.1 %" has no counterpart in GAOT, which mutates a
fixed number of members: pidjax keeps GAOT's counts (18 of 100 members per
generation by default).

Fitness is the value to minimise (an index; GAOT maximises ``1 / index``,
which ranks the same); NaN counts as the worst value.

References:
    C. R. Houck, J. A. Joines, M. G. Kay, "A genetic algorithm for function
    optimization: a Matlab implementation", NCSU-IE TR 95-09, 1995.
    Z. Michalewicz, "Genetic Algorithms + Data Structures = Evolution
    Programs", Springer, 1996 (non-uniform mutation).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from pidjax._checks import check_integer, concrete


class GAConfig(NamedTuple):
    """Static settings: sizes and GAOT's per-generation operator counts.

    ``generations`` counts evaluated populations, the first one included, so a
    run costs ``population * generations`` evaluations.
    """

    population: int = 100
    generations: int = 300
    arithmetic_crossovers: int = 2
    heuristic_crossovers: int = 2
    simple_crossovers: int = 2
    boundary_mutations: int = 4
    multi_non_uniform_mutations: int = 6
    non_uniform_mutations: int = 4
    uniform_mutations: int = 4
    heuristic_retries: int = 3


class GAParams(NamedTuple):
    """Traced settings of one run (batched over runs with a leading axis)."""

    lower: jnp.ndarray  # (genes,)
    upper: jnp.ndarray  # (genes,)
    selection_pressure: jnp.ndarray  # q of the normalised geometric selection
    non_uniform_shape: jnp.ndarray  # b of the non-uniform mutations


class GAState(NamedTuple):
    population: jnp.ndarray  # (population, genes)
    fitness: jnp.ndarray  # (population,), lower is better
    best: jnp.ndarray  # (genes,), the best member found so far
    best_fitness: jnp.ndarray  # ()
    generation: jnp.ndarray  # () int32, populations evaluated so far


class GATrace(NamedTuple):
    """Per generation (GAOT's traceInfo): the best value so far, and the mean
    and standard deviation of the population's finite values; then, not in
    GAOT, their median, which a few penalised members (an unstable controller's
    :data:`pidjax.UNSTABLE_PENALTY`) leave where the rest of the population
    is, as long as fewer than half of the members carry a penalty."""

    best: jnp.ndarray
    mean: jnp.ndarray
    spread: jnp.ndarray
    median: jnp.ndarray


CROSSOVERS = ("arithmetic_crossovers", "heuristic_crossovers", "simple_crossovers")
MUTATIONS = ("boundary_mutations", "multi_non_uniform_mutations", "non_uniform_mutations", "uniform_mutations")


def operator_rows(config: GAConfig) -> dict[str, int]:
    """How many pairs or members each operator takes per generation.

    GAOT's counts, granted in order while distinct members remain: a small
    population gets fewer operations than the counts ask for.
    """
    free = config.population
    granted = {}
    for name in CROSSOVERS + MUTATIONS:
        width = 2 if name in CROSSOVERS else 1
        granted[name] = min(getattr(config, name), free // width)
        free -= width * granted[name]
    return granted


def _clean(fitness):
    return jnp.where(jnp.isnan(fitness), jnp.inf, fitness)


def initial_population(key, params: GAParams, population: int):
    """Every gene uniform within its bounds: (population, genes)."""
    u = jax.random.uniform(key, (population, params.lower.shape[0]), params.lower.dtype)
    return params.lower + u * (params.upper - params.lower)


def geometric_selection(key, fitness, selection_pressure):
    """Indices of ``len(fitness)`` members drawn by normalised geometric ranking."""
    size = fitness.shape[0]
    order = jnp.argsort(_clean(fitness), stable=True)
    q = selection_pressure
    ranks = jnp.arange(size, dtype=fitness.dtype)
    probability = q / (1.0 - (1.0 - q) ** size) * (1.0 - q) ** ranks
    cumulative = jnp.cumsum(probability)
    draws = jax.random.uniform(key, (size,), fitness.dtype) * cumulative[-1]
    position = jnp.minimum(jnp.searchsorted(cumulative, draws), size - 1)
    return order[position]


def arithmetic_crossover(key, first, second):
    """Children ``a p1 + (1 - a) p2`` and ``(1 - a) p1 + a p2``; pairs (k, genes)."""
    a = jax.random.uniform(key, first.shape[:1] + (1,), first.dtype)
    return a * first + (1.0 - a) * second, (1.0 - a) * first + a * second


def heuristic_crossover(key, first, second, first_fitness, second_fitness, params: GAParams, retries: int):
    """``best + a (best - worst)`` inside the bounds (else the worse parent), and the better parent."""
    first_better = (_clean(first_fitness) <= _clean(second_fitness))[:, None]
    best = jnp.where(first_better, first, second)
    worst = jnp.where(first_better, second, first)
    a = jax.random.uniform(key, (retries,) + first.shape[:1] + (1,), first.dtype)
    candidates = best + a * (best - worst)
    inside = jnp.all((candidates >= params.lower) & (candidates <= params.upper), axis=-1)
    chosen = jnp.broadcast_to(jnp.argmax(inside, axis=0)[None, :, None], (1,) + first.shape)
    child = jnp.take_along_axis(candidates, chosen, axis=0)[0]
    return jnp.where(jnp.any(inside, axis=0)[:, None], child, worst), best


def simple_crossover(key, first, second):
    """One cut point after gene ``c`` (1 <= c < genes), tails swapped."""
    genes = first.shape[1]
    if genes < 2:
        return first, second
    cut = jax.random.randint(key, first.shape[:1] + (1,), 1, genes)
    head = jnp.arange(genes) < cut
    return jnp.where(head, first, second), jnp.where(head, second, first)


def _one_gene(key, rows, genes):
    """GAOT's gene choice, ``round(u (genes - 1))``, as a (rows, genes) mask."""
    u = jax.random.uniform(key, (rows, 1))
    return jnp.arange(genes) == jnp.round(u * (genes - 1))


def uniform_mutation(key, members, params: GAParams):
    """One gene of each member redrawn uniform within its bounds."""
    gene_key, value_key = jax.random.split(key)
    mask = _one_gene(gene_key, *members.shape)
    redrawn = params.lower + jax.random.uniform(value_key, members.shape, members.dtype) * (params.upper - params.lower)
    return jnp.where(mask, redrawn, members)


def boundary_mutation(key, members, params: GAParams):
    """One gene of each member set to its lower or upper bound."""
    gene_key, side_key = jax.random.split(key)
    mask = _one_gene(gene_key, *members.shape)
    upper = jax.random.bernoulli(side_key, 0.5, members.shape)
    return jnp.where(mask, jnp.where(upper, params.upper, params.lower), members)


def _non_uniform_step(key, members, params: GAParams, progress):
    """Every gene moved toward a bound chosen with probability 1/2, by
    ``y (u (1 - progress))**b`` of its distance ``y`` to that bound."""
    side_key, size_key = jax.random.split(key)
    up = jax.random.bernoulli(side_key, 0.5, members.shape)
    u = jax.random.uniform(size_key, members.shape, members.dtype)
    change = (u * (1.0 - progress)) ** params.non_uniform_shape
    return jnp.where(up, members + change * (params.upper - members), members - change * (members - params.lower))


def non_uniform_mutation(key, members, params: GAParams, progress):
    """One gene of each member moved by :func:`_non_uniform_step`."""
    gene_key, step_key = jax.random.split(key)
    mask = _one_gene(gene_key, *members.shape)
    return jnp.where(mask, _non_uniform_step(step_key, members, params, progress), members)


def multi_non_uniform_mutation(key, members, params: GAParams, progress):
    """Every gene of each member moved by :func:`_non_uniform_step`."""
    return _non_uniform_step(key, members, params, progress)


def _vary(key, population, fitness, params: GAParams, progress, config: GAConfig):
    """GAOT's operators on distinct, randomly chosen members of ``population``."""
    rows = operator_rows(config)
    order_key, *keys = jax.random.split(key, 1 + len(rows))
    keys = dict(zip(rows, keys, strict=True))
    order = jax.random.permutation(order_key, config.population)
    start = 0
    for name in CROSSOVERS:
        count = rows[name]
        if count == 0:
            continue
        first_rows, second_rows = order[start : start + count], order[start + count : start + 2 * count]
        start += 2 * count
        first, second = population[first_rows], population[second_rows]
        if name == "arithmetic_crossovers":
            children = arithmetic_crossover(keys[name], first, second)
        elif name == "heuristic_crossovers":
            children = heuristic_crossover(
                keys[name], first, second, fitness[first_rows], fitness[second_rows], params, config.heuristic_retries
            )
        else:
            children = simple_crossover(keys[name], first, second)
        population = population.at[first_rows].set(children[0]).at[second_rows].set(children[1])
    mutations = {
        "boundary_mutations": lambda k, m: boundary_mutation(k, m, params),
        "multi_non_uniform_mutations": lambda k, m: multi_non_uniform_mutation(k, m, params, progress),
        "non_uniform_mutations": lambda k, m: non_uniform_mutation(k, m, params, progress),
        "uniform_mutations": lambda k, m: uniform_mutation(k, m, params),
    }
    for name in MUTATIONS:
        count = rows[name]
        if count == 0:
            continue
        members = order[start : start + count]
        start += count
        population = population.at[members].set(mutations[name](keys[name], population[members]))
    return population


def ga_ask(key, state: GAState, params: GAParams, config: GAConfig):
    """The next population: selection from ``state``, then the operators."""
    select_key, vary_key = jax.random.split(key)
    chosen = geometric_selection(select_key, state.fitness, params.selection_pressure)
    # GAOT's non-uniform schedule g / G, held below 1 as GAOT holds it (0.99).
    progress = jnp.minimum(state.generation / config.generations, 0.99).astype(state.population.dtype)
    return _vary(vary_key, state.population[chosen], state.fitness[chosen], params, progress, config)


def ga_tell(population, fitness, state: GAState | None):
    """The state after evaluating ``population``; with elitism, the best member
    so far replaces the worst new one."""
    fitness = _clean(fitness)
    if state is not None:
        worst = jnp.argmax(fitness)
        population = population.at[worst].set(state.best)
        fitness = fitness.at[worst].set(state.best_fitness)
        generation = state.generation + 1
    else:
        generation = jnp.ones((), jnp.int32)
    leader = jnp.argmin(fitness)
    return GAState(population, fitness, population[leader], fitness[leader], generation)


def _trace(state: GAState) -> GATrace:
    finite = jnp.isfinite(state.fitness)
    count = jnp.maximum(jnp.sum(finite), 1)
    values = jnp.where(finite, state.fitness, 0.0)
    mean = jnp.sum(values) / count
    spread = jnp.sqrt(jnp.sum(jnp.where(finite, (values - mean) ** 2, 0.0)) / count)
    # As the mean, 0 where no value is finite.
    median = jnp.where(jnp.any(finite), jnp.nanmedian(jnp.where(finite, state.fitness, jnp.nan)), 0.0)
    return GATrace(state.best_fitness, mean, spread, median)


def _check_config(config: GAConfig):
    least = {"population": 2, "generations": 1, "heuristic_retries": 1}
    for name in GAConfig._fields:
        check_integer(name, getattr(config, name), least.get(name, 0))


def _check(config: GAConfig, lower, upper, selection_pressure, non_uniform_shape):
    _check_config(config)
    check_box(lower, upper)
    check_shapes(selection_pressure, non_uniform_shape)


def check_box(lower, upper):
    """ValueError unless ``lower`` and ``upper`` are one finite box."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    if lower.shape != upper.shape or lower.ndim not in (1, 2) or lower.shape[-1] < 1:
        raise ValueError(
            f"lower and upper must be (genes,) or (runs, genes) of one shape; got {lower.shape}, {upper.shape}"
        )
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise ValueError("bounds must be finite")
    if np.any(lower > upper):
        raise ValueError("bounds must have lower <= upper in every gene")


def check_shapes(selection_pressure, non_uniform_shape):
    """ValueError unless q is in (0, 1) and b positive and finite."""
    q = np.asarray(selection_pressure, float)
    if not np.all((q > 0) & (q < 1)):
        raise ValueError(f"selection_pressure must be in (0, 1); got {selection_pressure!r}")
    b = np.asarray(non_uniform_shape, float)
    if not np.all(np.isfinite(b) & (b > 0)):
        raise ValueError(f"non_uniform_shape must be positive and finite; got {non_uniform_shape!r}")


def evolve(
    keys,
    fitness: Callable,
    lower,
    upper,
    *,
    config: GAConfig | None = None,
    selection_pressure=0.08,
    non_uniform_shape=3.0,
    initial=None,
):
    """Run GAs, one per key, all advancing together.

    Args:
        keys: ``(runs,)`` PRNG keys (``jax.random.split(key, runs)``); each run
            is fixed by its key.
        fitness: maps a ``(runs, population, genes)`` batch to ``(runs,
            population)`` values to minimise (for example an index of
            :func:`pidjax.evaluate`); traced once.
        lower, upper: bounds, ``(genes,)`` shared or ``(runs, genes)``.
        config: population, generations and GAOT's operator counts
            (:class:`GAConfig`'s defaults when None).
        selection_pressure: q of the normalised geometric selection (GAOT's 0.08).
        non_uniform_shape: b of the non-uniform mutations (GAOT's 3).
        initial: optional members placed in every initial population in
            place of its first uniform draws (for example controllers of
            classical rules), ``(members, genes)`` shared or ``(runs,
            members, genes)``, at most ``population`` members; clipped to
            the bounds.

    Returns:
        ``(state, trace)``: the final :class:`GAState` batched over runs (its
        ``best`` and ``best_fitness`` the result), and the :class:`GATrace`,
        ``(runs, generations)`` per field.
    """
    config = GAConfig() if config is None else config
    _check(config, lower, upper, selection_pressure, non_uniform_shape)
    keys = jnp.asarray(keys)
    if keys.ndim < 1 or keys.shape[0] < 1:
        raise ValueError(f"keys must hold one PRNG key per run, (runs, ...); got shape {keys.shape}")
    runs = keys.shape[0]
    if np.ndim(lower) == 2 and np.shape(lower)[0] != runs:
        raise ValueError(f"lower and upper must have one row per run ({runs}); got {np.shape(lower)[0]}")
    dtype = jnp.result_type(float)
    lower, upper = jnp.asarray(lower, dtype), jnp.asarray(upper, dtype)
    params = GAParams(
        jnp.broadcast_to(lower, (runs, lower.shape[-1])),
        jnp.broadcast_to(upper, (runs, upper.shape[-1])),
        jnp.broadcast_to(jnp.asarray(selection_pressure, dtype), (runs,)),
        jnp.broadcast_to(jnp.asarray(non_uniform_shape, dtype), (runs,)),
    )
    if initial is not None:
        initial = _check_initial(initial, runs, lower.shape[-1], config.population, dtype)
    return _evolve(keys, params, fitness, config, initial)


def _check_initial(initial, runs, genes, population, dtype):
    value = concrete(initial)
    if value is not None and not np.all(np.isfinite(np.asarray(value, float))):
        raise ValueError("initial members must be finite")
    initial = jnp.asarray(initial, dtype)
    if initial.ndim == 2:
        initial = jnp.broadcast_to(initial, (runs, *initial.shape))
    if initial.ndim != 3 or initial.shape[0] != runs or initial.shape[2] != genes or initial.shape[1] > population:
        raise ValueError(
            f"initial must be (members, {genes}) or ({runs}, members, {genes}) with at most population "
            f"({population}) members; got shape {initial.shape}"
        )
    return initial


def _evolve(keys, params: GAParams, fitness: Callable, config: GAConfig, initial=None):
    """The runs of ``evolve``: :func:`evolve_start`, then every generation."""
    state, first, step_keys = evolve_start(keys, params, fitness, config, initial)
    state, trace = evolve_generations(state, step_keys, params, fitness, config)
    return state, join_traces(first, trace)


def evolve_start(keys, params: GAParams, fitness: Callable, config: GAConfig, initial=None):
    """The first generation of ``evolve``'s runs: ``(state, trace, step_keys)``,
    the trace of that generation ``(runs,)`` per field and the keys of the
    generations after it, ``(generations - 1, runs, ...)``, for
    :func:`evolve_generations` (all at once, or in consecutive slices:
    the same runs)."""
    split = jax.vmap(lambda k: jax.random.split(k, config.generations))(keys)
    population = jax.vmap(lambda k, p: initial_population(k, p, config.population))(split[:, 0], params)
    if initial is not None:
        placed = jnp.clip(initial, params.lower[:, None, :], params.upper[:, None, :])
        population = population.at[:, : initial.shape[1]].set(placed)
    state = jax.vmap(lambda x, f: ga_tell(x, f, None))(population, fitness(population))
    return state, jax.vmap(_trace)(state), jnp.swapaxes(split[:, 1:], 0, 1)


def evolve_generations(state: GAState, step_keys, params: GAParams, fitness: Callable, config: GAConfig, active=None):
    """The generations of ``step_keys`` (a slice of :func:`evolve_start`'s),
    one ``lax.scan``: ``(state, trace)``, the trace ``(generations, runs)`` per field.

    ``active`` (generations,) of bools, if given, marks the generations that
    count: the others leave the state as it is (and repeat its trace), so
    that a last, shorter slice padded to the others' length runs their
    compiled program."""
    # The configuration fixes shapes and loop counts: closed over, not mapped.
    ask = jax.vmap(lambda k, s, p: ga_ask(k, s, p, config))

    def generation(state, inputs):
        keys, counts = inputs
        population = ask(keys, state, params)
        told = jax.vmap(ga_tell)(population, fitness(population), state)
        if counts is not None:
            told = jax.tree_util.tree_map(lambda new, old: jnp.where(counts, new, old), told, state)
        return told, jax.vmap(_trace)(told)

    return lax.scan(generation, state, (step_keys, active))


def join_traces(first: GATrace, *rest: GATrace) -> GATrace:
    """The first generation's trace and the scans' after it as one
    ``(runs, generations)`` per field."""
    return jax.tree_util.tree_map(lambda a, *b: jnp.concatenate([a[:, None], *(x.T for x in b)], axis=1), first, *rest)
