"""The GAOT operators against their definitions, and whole GA runs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compilations

import pidjax
from pidjax import internal, paper

LOWER = jnp.array([0.0, -1.0, 2.0])
UPPER = jnp.array([10.0, 1.0, 3.0])
PARAMS = pidjax.GAParams(LOWER, UPPER, jnp.asarray(0.08), jnp.asarray(3.0))


def _parents(n=500, seed=0):
    key = jax.random.PRNGKey(seed)
    first = internal.initial_population(jax.random.fold_in(key, 1), PARAMS, n)
    second = internal.initial_population(jax.random.fold_in(key, 2), PARAMS, n)
    return first, second


def test_initial_population_is_uniform_within_bounds():
    """Every gene within its bounds, with the mean and spread of a uniform
    distribution (5 standard errors over 20 000 draws)."""
    population = np.asarray(internal.initial_population(jax.random.PRNGKey(3), PARAMS, 20_000))
    lower, width = np.asarray(LOWER), np.asarray(UPPER - LOWER)
    assert np.all((population >= lower) & (population <= lower + width))
    unit = (population - lower) / width
    np.testing.assert_allclose(unit.mean(axis=0), 0.5, atol=5 * np.sqrt(1 / 12 / 20_000))
    np.testing.assert_allclose(unit.std(axis=0), np.sqrt(1 / 12), atol=5e-3)


def test_selection_follows_normalised_geometric_ranking():
    """Rank r (1 = best) is drawn with probability q' (1 - q)^(r - 1),
    q' = q / (1 - (1 - q)^P): frequencies over 2 000 selections of 20 within
    0.01 (about 6 standard errors)."""
    size, q = 20, 0.08
    fitness = jax.random.permutation(jax.random.PRNGKey(0), jnp.arange(size, dtype=float))
    keys = jax.random.split(jax.random.PRNGKey(1), 2000)
    chosen = jax.vmap(lambda k: internal.geometric_selection(k, fitness, q))(keys)
    ranks = np.asarray(fitness)[np.asarray(chosen)].astype(int)  # fitness value = rank - 1
    frequency = np.bincount(ranks.ravel(), minlength=size) / ranks.size
    expected = q / (1 - (1 - q) ** size) * (1 - q) ** np.arange(size)
    np.testing.assert_allclose(frequency, expected, atol=0.01)


def test_selection_ranks_nan_last():
    fitness = jnp.array([jnp.nan, 1.0, 2.0])
    chosen = jax.vmap(lambda k: internal.geometric_selection(k, fitness, 0.9))(
        jax.random.split(jax.random.PRNGKey(0), 500)
    )
    assert np.mean(np.asarray(chosen) == 0) < 0.05


def test_arithmetic_crossover_gives_complementary_convex_combinations():
    first, second = _parents()
    one, two = internal.arithmetic_crossover(jax.random.PRNGKey(5), first, second)
    np.testing.assert_allclose(one + two, first + second, rtol=1e-12)
    # one = a first + (1 - a) second with one a per pair, in [0, 1].
    a = (one - second) / (first - second)
    np.testing.assert_allclose(a, a[:, :1] * np.ones((1, 3)), rtol=1e-9)
    assert np.all((a >= 0) & (a <= 1))


def test_simple_crossover_swaps_tails_after_one_cut():
    first, second = _parents()
    one, two = internal.simple_crossover(jax.random.PRNGKey(6), first, second)
    from_first = np.asarray(one == first)
    # Heads from the first parent, tails from the second, the cut after gene 1 or 2.
    cuts = from_first.sum(axis=1)
    assert set(np.unique(cuts)) == {1, 2}
    for row, cut in enumerate(cuts):
        assert from_first[row, :cut].all() and np.all(np.asarray(one)[row, cut:] == np.asarray(second)[row, cut:])
    np.testing.assert_array_equal(np.asarray(one) + np.asarray(two), np.asarray(first + second))


def test_heuristic_crossover_extrapolates_from_the_better_parent():
    """c2 is the better parent; c1 = best + a (best - worst), a in [0, 1],
    inside the bounds, or the worse parent when no retry was inside."""
    first, second = _parents()
    first_fitness = jnp.sum(first, axis=1)
    second_fitness = jnp.sum(second, axis=1)
    one, two = internal.heuristic_crossover(
        jax.random.PRNGKey(7), first, second, first_fitness, second_fitness, PARAMS, 3
    )
    better = (first_fitness <= second_fitness)[:, None]
    best, worst = np.where(better, first, second), np.where(better, second, first)
    np.testing.assert_array_equal(np.asarray(two), best)
    one = np.asarray(one)
    fell_back = np.all(one == worst, axis=1)
    a = (one - best) / (best - worst)
    extrapolated = ~fell_back
    np.testing.assert_allclose(a[extrapolated], a[extrapolated][:, :1] * np.ones((1, 3)), rtol=1e-9)
    assert np.all((a[extrapolated] >= 0) & (a[extrapolated] <= 1))
    assert np.all((one >= np.asarray(LOWER)) & (one <= np.asarray(UPPER)))
    assert 0 < fell_back.mean() < 1


def _changed(before, after):
    return np.asarray(before != after)


def test_single_gene_mutations_change_one_gene_as_gaot_picks_it():
    """Uniform and boundary mutation change at most one gene, the middle one
    half the time (GAOT's round(u (n - 1))); boundary mutation sets it to a
    bound, uniform mutation redraws it within the bounds."""
    members, _ = _parents(4000)
    uniform = internal.uniform_mutation(jax.random.PRNGKey(8), members, PARAMS)
    boundary = internal.boundary_mutation(jax.random.PRNGKey(9), members, PARAMS)
    for mutated in (uniform, boundary):
        changed = _changed(members, mutated)
        assert np.all(changed.sum(axis=1) <= 1)
        np.testing.assert_allclose(changed.mean(axis=0), [0.25, 0.5, 0.25], atol=0.03)
        assert np.all((np.asarray(mutated) >= np.asarray(LOWER)) & (np.asarray(mutated) <= np.asarray(UPPER)))
    at_bound = np.asarray((boundary == LOWER) | (boundary == UPPER))
    assert np.all(at_bound[_changed(members, boundary)])


@pytest.mark.parametrize("progress", [0.0, 0.5, 0.99])
def test_non_uniform_mutations_move_toward_a_bound_by_the_schedule(progress):
    """Each moved gene goes a fraction (u (1 - g/G))^b, b = 3, of its distance
    toward the bound it chose: a fraction in [0, (1 - g/G)^3]; the one-gene
    form moves one gene, the multi form every gene."""
    members, _ = _parents(4000)
    single = np.asarray(internal.non_uniform_mutation(jax.random.PRNGKey(10), members, PARAMS, progress))
    multi = np.asarray(internal.multi_non_uniform_mutation(jax.random.PRNGKey(11), members, PARAMS, progress))
    members = np.asarray(members)
    assert np.all(_changed(members, single).sum(axis=1) <= 1)
    for mutated in (single, multi):
        up = mutated > members
        distance = np.where(up, np.asarray(UPPER) - members, members - np.asarray(LOWER))
        fraction = np.abs(mutated - members) / distance
        assert np.all(fraction <= (1 - progress) ** 3 * (1 + 1e-12))
        assert np.all((mutated >= np.asarray(LOWER)) & (mutated <= np.asarray(UPPER)))
    assert np.mean(_changed(members, multi).sum(axis=1) == 3) > 0.99


def test_operators_take_distinct_members_and_small_populations_fewer():
    rows = internal.operator_rows(pidjax.GAConfig())
    assert sum(2 * rows[n] for n in internal.CROSSOVERS) + sum(rows[n] for n in internal.MUTATIONS) == 30
    small = internal.operator_rows(pidjax.GAConfig(population=5))
    assert small["arithmetic_crossovers"] == 2 and small["heuristic_crossovers"] == 0
    assert small["boundary_mutations"] == 1 and sum(small.values()) == 3


def _quadratic(x):
    return jnp.sum((x - jnp.array([2.0, -0.5, 2.5])) ** 2, axis=-1)


def test_evolve_minimises_and_a_seed_fixes_the_run():
    """Each run finds the minimum of a quadratic to 1e-6; the best value never
    rises (elitism); the same keys repeat the runs bit for bit, other keys differ;
    a second call of the same shapes does not compile again."""
    config = pidjax.GAConfig(population=60, generations=120)
    run = jax.jit(lambda keys: pidjax.evolve(keys, _quadratic, LOWER, UPPER, config=config))
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    state, trace = run(keys)
    assert np.all(np.asarray(state.best_fitness) < 1e-6)
    assert np.all(np.diff(np.asarray(trace.best), axis=1) <= 0)
    assert trace.best.shape == (3, 120)
    np.testing.assert_allclose(trace.median[:, -1], np.median(np.asarray(state.fitness), axis=1), rtol=1e-12)
    again, _ = run(keys)
    np.testing.assert_array_equal(np.asarray(state.best), np.asarray(again.best))
    with compilations() as count:
        other, _ = run(jax.random.split(jax.random.PRNGKey(1), 3))
    assert count[0] == 0
    assert not np.any(np.asarray(other.best) == np.asarray(state.best))


def test_generations_in_slices_repeat_the_run_at_once():
    """The tuner runs the GA's generations in slices of one program, to
    report progress between them: the same runs, bit for bit."""
    from pidjax.optim.ga import GAParams, _evolve, evolve_generations, evolve_start, join_traces

    config = pidjax.GAConfig(population=12, generations=9)
    keys = jax.random.split(jax.random.PRNGKey(4), 2)
    params = GAParams(jnp.tile(LOWER, (2, 1)), jnp.tile(UPPER, (2, 1)), jnp.full(2, 0.08), jnp.full(2, 3.0))
    whole, whole_trace = _evolve(keys, params, _quadratic, config)
    state, first, step_keys = evolve_start(keys, params, _quadratic, config)
    traces = []
    for start in range(0, 8, 2):
        state, trace = evolve_generations(state, step_keys[start : start + 2], params, _quadratic, config)
        traces.append(trace)
    for a, b in zip((*state, *join_traces(first, *traces)), (*whole, *whole_trace), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # Slices of 3, the last of 2 padded with a generation that changes nothing.
    state, _, _ = evolve_start(keys, params, _quadratic, config)
    traces = []
    for start in (0, 3, 6):
        rows = step_keys[start : start + 3]
        padded = jnp.concatenate([rows, rows[-1:]]) if rows.shape[0] < 3 else rows
        active = jnp.arange(3) < rows.shape[0]
        state, trace = evolve_generations(state, padded, params, _quadratic, config, active)
        traces.append(trace)
    for a, b in zip(state, whole, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # The padding repeats the last generation's trace; the run's is the rest.
    for a, b in zip(join_traces(first, *traces), whole_trace, strict=True):
        np.testing.assert_array_equal(np.asarray(a)[:, : config.generations], np.asarray(b))


def test_initial_members_replace_the_first_uniform_draws():
    """With one generation the initial population is the whole run: a member
    given at the optimum is the best, exactly; members outside the box are
    clipped to it; the other members are the uniform draws they would be."""
    config = pidjax.GAConfig(population=10, generations=1)
    keys = jax.random.split(jax.random.PRNGKey(2), 2)
    initial = jnp.array([[2.0, -0.5, 2.5], [20.0, -5.0, 0.0]])
    state, _ = pidjax.evolve(keys, _quadratic, LOWER, UPPER, config=config, initial=initial)
    np.testing.assert_array_equal(np.asarray(state.best), np.tile([2.0, -0.5, 2.5], (2, 1)))
    np.testing.assert_array_equal(np.asarray(state.population[:, 1]), np.tile([10.0, -1.0, 2.0], (2, 1)))
    plain, _ = pidjax.evolve(keys, _quadratic, LOWER, UPPER, config=config)
    np.testing.assert_array_equal(np.asarray(state.population[:, 2:]), np.asarray(plain.population[:, 2:]))
    for bad in (jnp.zeros((11, 3)), jnp.zeros((2, 2)), jnp.zeros((3, 1, 3)), jnp.full((1, 3), jnp.nan)):
        with pytest.raises(ValueError, match="initial"):
            pidjax.evolve(keys, _quadratic, LOWER, UPPER, config=config, initial=bad)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"lower": [0.0, 2.0, 0.0]},
        {"upper": [1.0, np.inf, 1.0]},
        {"config": pidjax.GAConfig(population=1)},
        {"config": pidjax.GAConfig(generations=0)},
        {"config": pidjax.GAConfig(uniform_mutations=-1)},
        {"selection_pressure": 1.0},
        {"non_uniform_shape": 0.0},
    ],
)
def test_evolve_rejects_bad_settings(kwargs):
    args = {"lower": [0.0, 0.0, 0.0], "upper": [1.0, 1.0, 1.0]} | kwargs
    lower, upper = args.pop("lower"), args.pop("upper")
    with pytest.raises(ValueError):
        pidjax.evolve(jax.random.split(jax.random.PRNGKey(0), 2), _quadratic, lower, upper, **args)


def test_paper_mode_runs_reach_the_papers_ga_values():
    """Paper mode (dfr2, paper convention), population 100, 300 generations:
    the index reached is at or below the paper's GA value (0.1 % tolerance)
    in two cells, both runs advancing in one compiled scan."""
    cells = [(0.1, "ISE"), (1.0, "ITAE")]
    delays = np.array([d for d, _ in cells])
    plant = pidjax.FOPDT(1.0, 1.0, delays[:, None])
    pick = jnp.array([pidjax.INDEX_NAMES.index(name.lower()) for _, name in cells])

    def fitness(gains):
        indices = pidjax.evaluate(gains, plant, loop=paper.LOOP)
        values = jnp.stack([getattr(indices, name) for name in pidjax.INDEX_NAMES])
        return jnp.take_along_axis(values, pick[None, :, None], axis=0)[0]

    keys = jax.random.split(jax.random.PRNGKey(0), len(cells))
    state, _ = jax.jit(lambda k: pidjax.evolve(k, fitness, [0.0, 0.0, 0.0], [30.0, 60.0, 3.0]))(keys)
    published = paper.table2_ga()
    for row, cell in enumerate(cells):
        assert float(state.best_fitness[row]) <= published[cell] * (1 + 1e-3)


def test_trace_median_ignores_a_minority_of_penalties():
    """The trace's median of a population with penalised and infinite
    members is that of its finite values, where the mean is the penalty's;
    with no finite value both are 0."""
    from pidjax.optim.ga import GAState, _trace

    def traced(fitness):
        fitness = jnp.asarray(fitness)
        return _trace(
            GAState(jnp.zeros((fitness.size, 3)), fitness, jnp.zeros(3), jnp.min(fitness), jnp.ones((), jnp.int32))
        )

    trace = traced([1.0, 2.0, 3.0, pidjax.UNSTABLE_PENALTY, jnp.inf])
    assert float(trace.median) == 2.5 and float(trace.mean) > 1e9
    empty = traced([jnp.inf, jnp.nan])
    assert float(empty.median) == 0.0 and float(empty.mean) == 0.0
