"""Accuracy of the rational models' integrals towards the edge of stability.

For each delay, 600 random detunings of the dfr2 Ziegler-Nichols gains of
``exp(-L s) / (s + 1)`` (each gain times its own factor from [0.2, 1.5]);
below each bound on the maximum sensitivity ``Ms`` the 20 least robust
stable ones. Their four integrals from ``pidjax.evaluate`` (dfr2, defaults)
against the tests' closed-form reference (``tests/reference.py``: the loop's
step response in partial fractions, Gauss-Legendre panels split at the
error's roots), which shares nothing with the kernels. Prints the worst
relative error of any index under each bound.

    python experiments/integral_edge.py [--delays 0.01 0.1 1.0]
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import jax
import numpy as np

import pidjax

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
from loops import closed_loop, delay_polynomials, plant_polynomials  # noqa: E402
from reference import rational_integrals  # noqa: E402

NAMES = ("ise", "iae", "itae", "itse")
BOUNDS = (5.0, 10.0, 20.0, 120.0)
DETUNINGS = 600
LEAST_ROBUST = 20
FACTORS = (0.2, 1.5)
HORIZON = 15.0


def worst_errors(delay):
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant, delay_model="dfr2"), float)
    gains = zn * np.random.default_rng(1).uniform(*FACTORS, size=(DETUNINGS, 3))
    ms = np.asarray(pidjax.margins(gains, plant, delay_model="dfr2").ms)
    stable = np.asarray(pidjax.is_stable(gains, plant, delay_model="dfr2"))
    got = pidjax.evaluate(gains, plant, delay_model="dfr2", horizon=HORIZON)
    rows = []
    for bound in BOUNDS:
        members = np.flatnonzero(stable & (ms <= bound))
        members = members[np.argsort(-ms[members])][:LEAST_ROBUST]
        worst, where = 0.0, None
        for i in members:
            num, den = closed_loop(gains[i], plant_polynomials("fopdt"), delay_polynomials("dfr2", delay))
            reference = rational_integrals(num, den, HORIZON, panel=2e-3, fast=(1000 * delay, delay / 8))
            for name in NAMES:
                error = abs(float(getattr(got, name)[i]) / reference[name] - 1.0)
                if error > worst:
                    worst, where = error, name
        rows.append((bound, float(ms[members].max()), len(members), worst, where))
    return rows


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--delays", type=float, nargs="+", default=[0.01, 0.1, 1.0])
    args = p.parse_args()
    print("| L | Ms bound | largest Ms | controllers | worst relative error | index |")
    print("|---|---|---|---|---|---|")
    for delay in args.delays:
        for bound, largest, count, worst, name in worst_errors(delay):
            print(f"| {delay:g} | {bound:g} | {largest:.1f} | {count} | {worst:.1e} | {name} |")


if __name__ == "__main__":
    main()
