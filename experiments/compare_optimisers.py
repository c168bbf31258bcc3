"""pidjax's GA against CMA-ES (evosax) at the same number of evaluations, on
the paper's 45 cells in paper mode.

Every optimiser searches the same box, pidjax's automatic ``"log-time"`` box
(log Kp, log Ti, log Td from the ultimate gain and period), with 100
candidates for 300 generations (30 000 evaluations per run):

* ``GA``: pidjax's GAOT GA with its warm start (the default of ``tune``);
* ``GA cold``: the same GA, uniform initial population only;
* ``CMA-ES``: evosax's CMA-ES from the centre of the box (in box coordinates
  scaled to [0, 1], initial step 0.3; a candidate outside the box is
  evaluated at its projection, its value raised by the squared distance);
* ``CMA-ES warm``: the same from the best warm-start controller.

Printed per cell: the worst and median value over seeds relative to the
paper's GA (Table 2), and which optimiser has the lowest worst value.

    python experiments/compare_optimisers.py [--seeds 5] [--quick]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from evosax.algorithms import CMA_ES

jax.config.update("jax_enable_x64", True)

import pidjax  # noqa: E402
from pidjax import internal, paper  # noqa: E402


def cells(quick):
    delays = paper.DELAYS[:2] if quick else paper.DELAYS
    return [(d, n) for d in delays for n in pidjax.INDEX_NAMES]


def ga_values(grid, seeds, generations, warm):
    table = pidjax.sweep(
        sorted({d for d, _ in grid}),
        pidjax.INDEX_NAMES,
        seeds,
        loop=paper.LOOP,
        search=pidjax.GA(population=100, generations=generations, warm_start=warm),
    )
    return np.array([r.ga_value for r in table.results]).reshape(len(grid), seeds)


def cma_values(grid, seeds, generations, warm):
    runs = [(d, n, s) for d, n in grid for s in range(seeds)]
    delays = np.array([r[0] for r in runs])
    plant = pidjax.FOPDT(np.ones_like(delays), np.ones_like(delays), delays)
    lower, upper, _, _ = internal.search_box("auto", "log-time", plant, paper.LOOP.delay_model)
    width = upper - lower
    picks = jnp.asarray([pidjax.INDEX_NAMES.index(r[1]) for r in runs])
    target = internal.SETPOINT_TARGET
    fitness = internal.fitness_function(plant, picks, paper.LOOP, "log-time", (), None, target, None)
    if warm:
        starts = internal.encode(np.asarray(pidjax.warm_start(plant, paper.LOOP.delay_model)), "log-time")
        values = np.asarray(fitness(jnp.asarray(starts)))
        best = starts[np.arange(len(runs)), np.argmin(values, axis=1)]
        mean = np.clip((best - lower) / width, 0.0, 1.0)
    else:
        mean = np.full_like(lower, 0.5)
    es = CMA_ES(population_size=100, solution=jnp.zeros(3))
    params = es.default_params.replace(std_init=jnp.asarray(0.3))
    keys = jnp.stack([jax.random.PRNGKey(1000 + r[2]) for r in runs])

    @jax.jit
    def search(keys, mean):
        state = jax.vmap(es.init, in_axes=(0, 0, None))(keys, mean, params)

        def generation(carry, run_keys):
            state, best = carry
            ask_keys, tell_keys = run_keys, jax.vmap(lambda k: jax.random.fold_in(k, 1))(run_keys)
            x, state = jax.vmap(es.ask, in_axes=(0, 0, None))(ask_keys, state, params)
            inside = jnp.clip(x, 0.0, 1.0)
            value = fitness(lower[:, None] + inside * width[:, None])
            outside = jnp.sum((x - inside) ** 2, axis=-1)
            state, _ = jax.vmap(es.tell, in_axes=(0, 0, 0, 0, None))(tell_keys, x, value * (1 + outside), state, params)
            return (state, jnp.minimum(best, value.min(axis=1))), None

        start = jnp.full((len(runs),), jnp.inf)
        per_run = jax.vmap(lambda k: jax.random.split(jax.random.fold_in(k, 2), generations))(keys)
        (_, best), _ = jax.lax.scan(generation, (state, start), jnp.swapaxes(per_run, 0, 1))
        return best

    return np.asarray(search(keys, jnp.asarray(mean))).reshape(len(grid), seeds)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="two delays, 20 generations")
    args = parser.parse_args()
    grid = cells(args.quick)
    generations = 20 if args.quick else 300
    published = np.array([paper.table2_ga()[(d, n.upper())] for d, n in grid])
    methods = {}
    for name, fn, warm in (
        ("GA", ga_values, True),
        ("GA cold", ga_values, False),
        ("CMA-ES", cma_values, False),
        ("CMA-ES warm", cma_values, True),
    ):
        start = time.perf_counter()
        methods[name] = fn(grid, args.seeds, generations, warm) / published[:, None]
        print(f"{name}: {time.perf_counter() - start:.1f} s")
    names = list(methods)
    worst = np.stack([methods[n].max(axis=1) for n in names])
    median = np.stack([np.median(methods[n], axis=1) for n in names])
    print(f"\nvalue / paper's GA value, worst and median over {args.seeds} seeds, 100 x {generations} evaluations")
    print(f"{'L':>6} {'index':5} " + " ".join(f"{n:>20}" for n in names) + "  lowest worst")
    wins = dict.fromkeys(names, 0)
    for i, (d, n) in enumerate(grid):
        lowest = worst[:, i].min()
        winners = [names[k] for k in range(len(names)) if worst[k, i] <= lowest * 1.001]
        for w in winners:
            wins[w] += 1
        cols = " ".join(f"{worst[k, i]:9.4f} / {median[k, i]:8.4f}" for k in range(len(names)))
        print(f"{d:>6} {n.upper():5} {cols}  {', '.join(winners)}")
    print("\ncells where each has the lowest worst value (ties within 0.1 % count for all):")
    for n in names:
        fails = int(np.sum(methods[n] > 1.001))
        print(f"  {n:12} {wins[n]:2} of {len(grid)}; runs above the paper by > 0.1 %: {fails} of {methods[n].size}")


if __name__ == "__main__":
    main()
