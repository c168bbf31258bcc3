"""Run the notebooks at full size, each in a fresh process (cold, as a new
kernel is: nothing compiled, no compilation cache), and time every cell.

Each notebook's code cells run in order; the figures a cell shows are saved
as PNG files, ``<output>/<notebook>/figure<k>.png``, to be looked at.
Prints one table row per notebook (wall time of the process, from before
``import jax`` to the last cell, and of each cell) and writes them to
``<output>/notebooks.md``.

    python experiments/run_notebooks.py [explore robust evaluate] [--output DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

from _bench import RESULTS, load_average

NOTEBOOKS = pathlib.Path(__file__).resolve().parents[1] / "notebooks"


def run_one(name: str, output: pathlib.Path) -> dict:
    """Execute notebook ``name`` in this process: its cells' wall times."""
    start = time.perf_counter()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = output / name
    folder.mkdir(parents=True, exist_ok=True)
    shown = []

    def show(*_, **__):
        for number in plt.get_fignums():
            shown.append(folder / f"figure{len(shown) + 1}.png")
            plt.figure(number).savefig(shown[-1], dpi=100)
        plt.close("all")

    plt.show = show
    cells = [c for c in json.loads((NOTEBOOKS / f"{name}.ipynb").read_text())["cells"] if c["cell_type"] == "code"]
    namespace, seconds = {}, []
    for number, cell in enumerate(cells):
        began = time.perf_counter()
        exec(compile("".join(cell["source"]), f"{name}.ipynb cell {number}", "exec"), namespace)
        seconds.append(time.perf_counter() - began)
    return {"notebook": name, "total_s": time.perf_counter() - start, "cells_s": seconds, "figures": len(shown)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("notebooks", nargs="*", default=["evaluate", "explore", "robust"])
    parser.add_argument("--output", type=pathlib.Path, default=RESULTS / "notebooks")
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    for name in args.notebooks:
        if not (NOTEBOOKS / f"{name}.ipynb").is_file():
            parser.error(f"notebooks: no notebook {name!r} in {NOTEBOOKS.name}/")
    if args.one:
        print(json.dumps(run_one(args.notebooks[0], args.output)))
        return
    rows = [
        "| notebook | wall time (s) | cells (s) | figures | load average at start |",
        "|---|---|---|---|---|",
    ]
    for name in args.notebooks:
        load = load_average()
        # Without a compilation cache, whatever the caller's environment.
        environment = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
        done = subprocess.run(
            [sys.executable, __file__, name, "--one", "--output", str(args.output)],
            stdout=subprocess.PIPE,
            text=True,
            env=environment,
        )
        if done.returncode:
            # The cell's traceback went to stderr, which is the caller's.
            sys.exit(f"{name}.ipynb failed (exit status {done.returncode})")
        result = json.loads(done.stdout.strip().splitlines()[-1])
        cells = ", ".join(f"{s:.1f}" for s in result["cells_s"])
        rows.append(f"| {name} | {result['total_s']:.1f} | {cells} | {result['figures']} | {load} |")
        print(rows[-1], flush=True)
    (args.output / "notebooks.md").write_text("\n".join(rows) + "\n")


if __name__ == "__main__":
    main()
