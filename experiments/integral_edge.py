"""Accuracy of the rational models' integrals towards the edge of stability.

For each delay, 600 random detunings of the dfr2 Ziegler-Nichols gains of
``exp(-L s) / (s + 1)`` (each gain times its own factor from [0.2, 1.5]);
below each bound on the maximum sensitivity ``Ms`` the 20 least robust
stable ones. Their four integrals from ``pidjax.evaluate`` (dfr2, defaults)
against the tests' closed-form reference (``tests/reference.py``: the loop's
step response in partial fractions, Gauss-Legendre panels split at the
error's roots), which shares nothing with the kernels. Prints the worst
relative error of any index under each bound. ``--tuned``: instead, the
dfr2 optimum of each index from ``pidjax.tune`` (a GA of 40 x 60 and the
gradient refinement), the optimiser's own choice of controller.

    python experiments/integral_edge.py [--delays 0.01 0.1 1.0] [--tuned]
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
DFR2 = pidjax.DFR2()


def reference_errors(gains, delay, got):
    """The relative error of each index in ``got`` (name: value, one controller)."""
    num, den = closed_loop(gains, plant_polynomials("fopdt"), delay_polynomials("dfr2", delay))
    reference = rational_integrals(num, den, HORIZON, panel=2e-3, fast=(1000 * delay, delay / 8))
    return {name: abs(got[name] / reference[name] - 1.0) for name in NAMES}


def tuned_errors(delay):
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    rows = []
    for index in NAMES:
        search = (pidjax.GA(population=40, generations=60), pidjax.Refine())
        tuned = pidjax.tune(plant, index.upper(), loop=pidjax.Loop(delay_model=DFR2), search=search)
        gains = np.asarray(tuned.gains, float)
        got = pidjax.evaluate(gains, plant, loop=pidjax.Loop(DFR2, horizon=HORIZON))
        errors = reference_errors(gains, delay, {name: float(getattr(got, name)) for name in NAMES})
        rows.append((index, gains, max(errors.values()), max(errors, key=errors.get)))
    return rows


def worst_errors(delay):
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant, delay_model=DFR2), float)
    gains = zn * np.random.default_rng(1).uniform(*FACTORS, size=(DETUNINGS, 3))
    ms = np.asarray(pidjax.margins(gains, plant, loop=pidjax.Loop(DFR2)).ms)
    stable = np.asarray(pidjax.is_stable(gains, plant, loop=pidjax.Loop(DFR2)))
    got = pidjax.evaluate(gains, plant, loop=pidjax.Loop(DFR2, horizon=HORIZON))
    rows = []
    for bound in BOUNDS:
        members = np.flatnonzero(stable & (ms <= bound))
        members = members[np.argsort(-ms[members])][:LEAST_ROBUST]
        worst, where = 0.0, None
        for i in members:
            values = {name: float(getattr(got, name)[i]) for name in NAMES}
            for name, error in reference_errors(gains[i], delay, values).items():
                if error > worst:
                    worst, where = error, name
        rows.append((bound, float(ms[members].max()), len(members), worst, where))
    return rows


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--delays", type=float, nargs="+", default=[0.01, 0.1, 1.0])
    p.add_argument("--tuned", action="store_true", help="the tuned optimum of each index instead")
    args = p.parse_args()
    if args.tuned:
        print("| L | tuned for | gains | worst relative error | index |")
        print("|---|---|---|---|---|")
        for delay in args.delays:
            for index, gains, worst, name in tuned_errors(delay):
                print(f"| {delay:g} | {index.upper()} | {np.round(gains, 4).tolist()} | {worst:.1e} | {name} |")
        return
    print("| L | Ms bound | largest Ms | controllers | worst relative error | index |")
    print("|---|---|---|---|---|---|")
    for delay in args.delays:
        for bound, largest, count, worst, name in worst_errors(delay):
            print(f"| {delay:g} | {bound:g} | {largest:.1f} | {count} | {worst:.1e} | {name} |")


if __name__ == "__main__":
    main()
