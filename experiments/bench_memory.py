"""Peak memory of a sweep against its number of runs, chunked and not.

Each sweep runs in a fresh process (the peak resident set size of a
process only grows), delays x the five indices x seeds, with
``chunk=--chunk`` runs per compiled call and with the whole sweep in one
call; the largest is the 1 000-delay x 5-index x 4-seed sweep (20 000
runs). The GA is small (``--population``, ``--generations``, no
refinement): the memory of a run is its population, its trace and its
report, not its generations.

    python experiments/bench_memory.py [--delays 25 100 400 1000] [--seeds 4] [--chunk 1024]
        [--population 20] [--generations 5] [--delay-model dfr2] [--chunked-only]
"""

import argparse
import json
import subprocess
import sys
import textwrap

CHILD = """
import json, resource, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import pidjax
from pidjax.internal import delay_model_of

delays, seeds, chunk, population, generations, model = json.loads(sys.argv[1])
start = time.perf_counter()
table = pidjax.sweep(
    np.linspace(0.05, 1.0, delays), pidjax.INDEX_NAMES, seeds, chunk=chunk,
    loop=pidjax.Loop(delay_model=delay_model_of(model)),
    search=pidjax.GA(population=population, generations=generations),
)
seconds = time.perf_counter() - start
assert len(table) == delays * 5 * seeds and all(r.gains is not None for r in table.results)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"runs": len(table), "peak_mib": peak, "seconds": seconds}))
"""


def measure(delays, seeds, chunk, population, generations, model):
    arguments = json.dumps([delays, seeds, chunk, population, generations, model])
    child = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(CHILD), arguments], capture_output=True, text=True, check=True
    )
    return json.loads(child.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--delays", type=int, nargs="+", default=[25, 100, 400, 1000])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--chunk", type=int, default=1024)
    parser.add_argument("--population", type=int, default=20)
    parser.add_argument("--generations", type=int, default=5)
    parser.add_argument("--delay-model", default="dfr2")
    parser.add_argument(
        "--chunked-only", action="store_true", help="skip the one-call sweeps (too large at a large population)"
    )
    args = parser.parse_args()
    print(f"{args.delay_model} model, population {args.population}, {args.generations} generations, no refinement")
    print("| delays | runs | chunked: peak MiB | s | one call: peak MiB | s |")
    print("|---|---|---|---|---|---|")
    for delays in args.delays:
        sizes = (args.population, args.generations, args.delay_model)
        chunked = measure(delays, args.seeds, args.chunk, *sizes)
        row = f"| {delays} | {chunked['runs']} | {chunked['peak_mib']:.0f} | {chunked['seconds']:.1f} | "
        if args.chunked_only:
            print(row + "- | - |")
            continue
        whole = measure(delays, args.seeds, delays * 5 * args.seeds, *sizes)
        print(row + f"{whole['peak_mib']:.0f} | {whole['seconds']:.1f} |")


if __name__ == "__main__":
    main()
