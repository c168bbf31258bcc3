"""What the rational kernel's integration grid and the search for lobes in the split of ``|e|`` cost.

One chunk of the rational kernel (128 controllers near the dfr2
Ziegler-Nichols gains of ``exp(-0.1 s) / (s + 1)``, 1501 samples, the
integrals), compiled in four variants in one process: the fast stretch of
the grid over 100 delays (the rule before) or over 25 where the steps after
it are at most half a delay (the default), each with and without the search
for lobes between step ends of one sign. The variants are timed in turn
(``--rounds`` rounds, each the fastest of ten calls) and reported as
medians and as ratios to the default. ``--busy`` runs a second copy of the
measurement at the same time, so that both cores work, as ``evaluate``'s
threads do: the split's divisions and square roots then compete.

    python experiments/bench_split.py [--busy] [--rounds 20]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

import pidjax
from pidjax import internal
from pidjax.analysis import evaluation as _api
from pidjax.sim import rational as _rational

jax.config.update("jax_enable_x64", True)

DELAY = 0.1
MEMBERS = 128
CALLS = 10


def variants():
    """Compiled chunk functions by name, and their arguments."""
    plant = pidjax.FOPDT(1.0, 1.0, DELAY)
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant, delay_model=pidjax.DFR2()), float)
    gains = jnp.asarray(zn * np.random.default_rng(0).uniform(0.5, 1.2, size=(MEMBERS, 3)))
    args = internal.flat_batch(gains, plant, pidjax.PIDOptions())[:3]
    default_fast, split = _api.RESOLVED_FAST_DELAYS, internal.absolute_integrals
    compiled = {}
    try:
        for grid, fast in (("grid of 25 delays", default_fast), ("grid of 100 delays", _api.FAST_DELAYS)):
            _api.RESOLVED_FAST_DELAYS = fast
            cfg = internal.loop_config(plant, pidjax.Loop(pidjax.DFR2()), pidjax.PIDOptions(), False, integrals=True)[0]
            for lobes in (True, False):
                _rational.absolute_integrals = partial(split, lobes=lobes)
                fn = jax.jit(lambda g, p, o, cfg=cfg: _rational.simulate_rational(g, p, o, cfg).sums)
                compiled[f"{grid}, {'with' if lobes else 'without'} lobes"] = fn.lower(*args).compile()
    finally:
        _api.RESOLVED_FAST_DELAYS, _rational.absolute_integrals = default_fast, split
    return compiled, args


def measure(rounds: int) -> dict[str, float]:
    compiled, args = variants()
    times = {name: [] for name in compiled}
    for _ in range(rounds):
        for name, fn in compiled.items():
            best = float("inf")
            for _ in range(CALLS):
                start = time.perf_counter()
                jax.block_until_ready(fn(*args))
                best = min(best, time.perf_counter() - start)
            times[name].append(best)
    return {name: statistics.median(v) for name, v in times.items()}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=20)
    p.add_argument("--busy", action="store_true", help="a second copy of the measurement at the same time")
    args = p.parse_args()
    other = None
    if args.busy:
        other = subprocess.Popen([sys.executable, __file__, "--rounds", str(args.rounds)], stdout=subprocess.DEVNULL)
    medians = measure(args.rounds)
    if other is not None:
        other.wait()
    base = next(iter(medians.values()))
    print(f"dfr2, L = {DELAY}, {MEMBERS} controllers per call, warm, {'both cores' if args.busy else 'one core'}")
    print("| variant | ms per call (median) | ratio to the default |")
    print("|---|---|---|")
    for name, seconds in medians.items():
        print(f"| {name} | {seconds * 1e3:.3f} | {seconds / base:.2f} |")


if __name__ == "__main__":
    main()
