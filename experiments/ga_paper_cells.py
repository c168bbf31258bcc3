"""The paper's GA study in paper mode: the 45 delay x index cells, several seeds.

For every cell and seed, the index the GA reaches against the paper's GA
value (Table 2): prints the worst ratio per cell over the seeds and the cells
above the paper's value by more than 0.1 %. The box is derived from each plant's ultimate gain and period
(DFR model): Kp <= KP * Ku, Ki <= KI * Ku / Tu, Kd <= KD * Ku * Tu.

    python experiments/ga_paper_cells.py [--seeds 3] [--box 1.0 2.0 0.25]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import pidjax  # noqa: E402
from pidjax import paper  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--box", type=float, nargs=3, default=(1.0, 2.0, 0.25), metavar=("KP", "KI", "KD"))
    args = parser.parse_args()

    delays = np.repeat(np.asarray(paper.DELAYS), len(pidjax.INDEX_NAMES))
    names = list(pidjax.INDEX_NAMES) * len(paper.DELAYS)
    pick = jnp.array([pidjax.INDEX_NAMES.index(n) for n in names])
    plants = pidjax.FOPDT(1.0, 1.0, delays[:, None])
    ku, tu = (np.asarray(v) for v in pidjax.ultimate(pidjax.FOPDT(1.0, 1.0, delays), delay_model="dfr2"))
    kp, ki, kd = args.box
    upper = np.stack([kp * ku, ki * ku / tu, kd * ku * tu], axis=1)
    lower = np.zeros_like(upper)

    def fitness(gains):  # (runs, population, 3) -> (runs, population)
        indices = pidjax.evaluate(gains, plants, **paper.PAPER_MODE)
        values = jnp.stack([getattr(indices, n) for n in pidjax.INDEX_NAMES])
        return jnp.take_along_axis(values, pick[None, :, None], axis=0)[0]

    @jax.jit
    def study(keys):
        state, _ = pidjax.evolve(keys, fitness, lower, upper)
        return state.best_fitness

    published = np.array([paper.table2_ga()[(d, n.upper())] for d, n in zip(delays, names, strict=True)])
    ratios = []
    for seed in range(args.seeds):
        start = time.perf_counter()
        values = study(jax.random.split(jax.random.PRNGKey(seed), delays.size))
        ratios.append(np.asarray(values) / published)
        print(f"seed {seed}: {time.perf_counter() - start:.1f} s (the first includes compilation)")
    ratios = np.array(ratios)
    print(f"box Kp <= {kp} Ku, Ki <= {ki} Ku/Tu, Kd <= {kd} Ku Tu; {args.seeds} seeds")
    worst = ratios.max(axis=0)
    over = np.flatnonzero(worst > 1.001)
    print(f"worst ratio to the paper {worst.max():.4f}; cells above it by > 0.1 %: {over.size} of 45")
    for i in over:
        print(f"   L = {delays[i]:<5} {names[i].upper():4}  ratio per seed {np.round(ratios[:, i], 4).tolist()}")


if __name__ == "__main__":
    main()
