"""Accuracy of the true dead time's integrals where the kernel cannot choose
the grid: the delay traced (``jax.jit`` over it, as the ``Retuner`` does).

For each delay, Ziegler-Nichols gains of ``exp(-L s) / (s + 1)``, 0.7 times
them and a large-derivative controller (where stable), evaluated inside
``jax.jit`` with the delay as its argument at several ``substeps``, against
the tests' output-form integration (``tests/reference.py``: 40 and 80 nodes
per delay, Richardson-extrapolated), which shares nothing with the kernels.
Each horizon is a whole number of the reference's steps and of ``dt``.
Prints the worst relative error over the four integrals and controllers.

    python experiments/traced_delay.py [--substeps 1 4 10] [--delays 0.0997 0.3371]
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

import pidjax

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
from reference import dead_time_integrals, extrapolated  # noqa: E402

NAMES = ("ise", "iae", "itae", "itse")
DT = 0.01
# Delay: horizon, each a whole number of samples and of delays / 40.
CASES = {0.00997: 9.97, 0.0997: 9.97, 0.125: 15.05, 0.3371: 33.71, 1.125: 15.75}
NODES = 40


def controllers(delay):
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    ku, tu = (float(v) for v in pidjax.ultimate(plant))
    zn = np.array([0.6 * ku, 1.2 * ku / tu, 0.075 * ku * tu])
    gains = np.vstack([zn, 0.7 * zn, [0.6 / delay**0.9, 1.0 / delay**0.8, min(0.68, 0.3 + delay)]])
    return gains[np.asarray(pidjax.is_stable(gains, plant))]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--substeps", type=int, nargs="+", default=[1, 4, 10])
    parser.add_argument("--delays", type=float, nargs="+", default=list(CASES), choices=list(CASES))
    args = parser.parse_args()
    print("| L | horizon | " + " | ".join(f"substeps {n}" for n in args.substeps) + " |")
    print("|---|---|" + "---|" * len(args.substeps))
    for delay in args.delays:
        horizon = CASES[delay]
        gains = controllers(delay)
        coarse = dead_time_integrals(gains, 1.0, 1.0, delay, horizon, NODES)
        reference = extrapolated(coarse, dead_time_integrals(gains, 1.0, 1.0, delay, horizon, 2 * NODES))
        row = []
        for substeps in args.substeps:
            if DT / substeps > delay:
                row.append("(step > L)")
                continue

            @jax.jit
            def evaluate(d, substeps=substeps, gains=gains, horizon=horizon):
                plant = pidjax.FOPDT(1.0, 1.0, d)
                return pidjax.evaluate(
                    gains, plant, loop=pidjax.Loop(horizon=horizon, substeps=substeps, max_delay=2.0)
                )

            got = evaluate(jnp.asarray(delay))
            worst = max(float(np.max(np.abs(np.asarray(getattr(got, k)) / reference[k] - 1.0))) for k in NAMES)
            row.append(f"{worst:.1e}")
        print(f"| {delay} | {horizon} | " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
