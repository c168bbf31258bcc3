"""Cold compile times of the integral kernels, and the evaluator's warm
throughput, this tree against a git revision.

Each case runs in a fresh process (no compilation cache) and times its first
call, which is tracing and compilation and one evaluation: ``evaluate`` of
128 controllers (dfr2 at L = 0.1, dfr2 over the paper's nine delays, the
true dead time at L = 0.1) and the first ``jax.grad`` of the summed ITAE of
8 controllers (dfr2 and the true dead time at L = 0.1), and the first
``tune`` (a GA of 16 x 4 and 50 refinement steps, ITAE, L = 0.1: the GA's,
the refinement's and the report's programs), with the ``"integral"``
convention and no compiler flags; ``tune warm`` times a second tuning of the
same shapes (another seed), which compiles nothing: the run time.
``evaluate warm`` times ``evaluate`` of 10 000 controllers on the FOPDT at
L = 0.1 after a first, compiling call: the median of 5 calls (the
controllers the Ziegler-Nichols gains of the dfr2 loop, each gain scaled by
its own factor from U[0.5, 1.2], as in bench_evaluator.py). With ``--against REV``
the same cases run on that revision's ``pidjax`` too (``git archive`` into
a temporary folder), the two trees alternating case by case, which goes
first swapped every round, ``--rounds`` times: medians per tree and their
ratio.

    python experiments/bench_compile.py [--against HEAD] [--rounds 3] [--cases dfr2-grad ...]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile

from _bench import RESULTS, load_average, table, write_json

ROOT = pathlib.Path(__file__).resolve().parents[1]
NINE = "0.01,0.025,0.05,0.075,0.1,0.25,0.5,0.75,1.0"
CASES = {
    "dfr2 L=0.1": ("dfr2", "0.1", "evaluate"),
    "dfr2 9 delays": ("dfr2", NINE, "evaluate"),
    "exact L=0.1": ("exact", "0.1", "evaluate"),
    "dfr2 grad L=0.1": ("dfr2", "0.1", "grad"),
    "exact grad L=0.1": ("exact", "0.1", "grad"),
    "dfr2 tune L=0.1": ("dfr2", "0.1", "tune"),
    "exact tune L=0.1": ("exact", "0.1", "tune"),
    "dfr2 tune warm": ("dfr2", "0.1", "tune warm"),
    "exact tune warm": ("exact", "0.1", "tune warm"),
    "dfr2 evaluate warm": ("dfr2", "0.1", "evaluate warm"),
    "exact evaluate warm": ("exact", "0.1", "evaluate warm"),
}
CHILD = """
import sys, time
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
import pidjax
model, delays, kind, tree = sys.argv[1:]
assert pidjax.__file__.startswith(tree), (pidjax.__file__, tree)
delay = np.array([float(d) for d in delays.split(",")]) if "," in delays else float(delays)
plant = pidjax.FOPDT(1.0, 1.0, delay)
# A revision from before the settings objects (--against) takes the delay
# model as a keyword, and one from before the model objects by its name.
model = getattr(pidjax, {"exact": "Exact", "dfr2": "DFR2"}[model], lambda: model)()
settings = {"loop": pidjax.Loop(model)} if hasattr(pidjax, "Loop") else {"delay_model": model}
start = time.perf_counter()
if kind == "evaluate":
    gains = np.ones((128, 1, 3)) * np.array([1.0, 1.0, 0.1])
    jax.block_until_ready(pidjax.evaluate(gains, plant, **settings).itae)
elif kind == "evaluate warm":
    # The dfr2 loop's Ziegler-Nichols gains at L = 0.1, as written here.
    zn = np.array([9.76341, 50.475456, 0.47213128])
    gains = zn * np.random.default_rng(0).uniform(0.5, 1.2, size=(10_000, 3))
    jax.block_until_ready(pidjax.evaluate(gains, plant, **settings).itae)
    times = []
    for _ in range(5):
        start = time.perf_counter()
        jax.block_until_ready(pidjax.evaluate(gains, plant, **settings).itae)
        times.append(time.perf_counter() - start)
    print(sorted(times)[2])
    sys.exit()
elif kind == "grad":
    gains = jnp.ones((8, 3)) * jnp.array([1.0, 1.0, 0.1])
    jax.block_until_ready(jax.grad(lambda g: jnp.sum(pidjax.evaluate(g, plant, **settings).itae))(gains))
else:
    search = (pidjax.GA(population=16, generations=4), pidjax.Refine(steps=50))
    pidjax.tune(plant, "ITAE", search=search, **settings)
    if kind == "tune warm":
        start = time.perf_counter()
        pidjax.tune(plant, "ITAE", search=search, seed=1, **settings)
print(time.perf_counter() - start)
"""
# A first call that takes longer has hung.
TIMEOUT_S = 1200


def first_call(tree: pathlib.Path, case: str) -> float:
    """Seconds of the case's first call in a fresh process importing pidjax from ``tree``."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR")}
    env["PYTHONPATH"] = str(tree)
    out = subprocess.run(
        [sys.executable, "-c", CHILD, *CASES[case], str(tree)],
        env=env,
        cwd=tempfile.gettempdir(),
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    if out.returncode:
        raise RuntimeError(f"{case} on {tree}: {out.stderr[-2000:]}")
    return float(out.stdout.split()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--against", help="a git revision to compare with (for example HEAD)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES))
    p.add_argument("--output", type=pathlib.Path, default=RESULTS / "bench_compile.json")
    args = p.parse_args()
    if args.rounds < 1:
        p.error("--rounds must be at least 1")
    load = load_average()
    with tempfile.TemporaryDirectory() as scratch:
        trees = {"this tree": ROOT}
        if args.against:
            base = pathlib.Path(scratch)
            archive = subprocess.run(
                ["git", "-C", str(ROOT), "archive", args.against, "pidjax"], capture_output=True, check=True
            )
            subprocess.run(["tar", "-x", "-C", str(base)], input=archive.stdout, check=True)
            trees[args.against] = base
        times = {(name, case): [] for name in trees for case in args.cases}
        for round_ in range(args.rounds):
            order = list(trees.items())
            for case in args.cases:
                for name, tree in order[:: 1 - 2 * (round_ % 2)]:
                    times[name, case].append(first_call(tree, case))
    medians = {key: statistics.median(v) for key, v in times.items()}
    headers = ["case", *(f"{name} s" for name in trees)] + (["ratio"] if args.against else [])
    rows = []
    for case in args.cases:
        row = [case, *(f"{medians[name, case]:.3g}" for name in trees)]
        if args.against:
            row.append(f"{medians['this tree', case] / medians[args.against, case]:.2f}")
        rows.append(row)
    print(
        f"seconds of the first call (of a warm one for 'warm' cases), medians of {args.rounds} fresh processes "
        f"(load average at start {load})"
    )
    print(table(headers, rows))
    write_json(
        args.output,
        {
            "benchmark": "bench_compile",
            "load_average": [load, load_average()],
            "rounds": args.rounds,
            "against": args.against,
            "times_s": {f"{name} | {case}": v for (name, case), v in times.items()},
        },
    )


if __name__ == "__main__":
    main()
