"""Timing, tables and result files shared by the benchmark scripts."""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import time

RESULTS = pathlib.Path(__file__).resolve().parent / "results"


def parser(description: str, name: str) -> argparse.ArgumentParser:
    """The options every benchmark takes."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="tiny smoke run (under a minute)")
    p.add_argument("--float32", action="store_true", help="leave jax_enable_x64 off")
    p.add_argument("--repeats", type=int, default=3, help="timed calls after the warm-up call (at least 3)")
    p.add_argument("--output", type=pathlib.Path, default=RESULTS / f"{name}.json", help="where the JSON goes")
    return p


def check_repeats(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if args.repeats < 3:
        p.error("--repeats must be at least 3")


def timed_once(fn):
    """``fn()`` and its wall time in seconds."""
    start = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - start


def alternated(fns, rounds: int) -> list[list[float]]:
    """Wall times of ``fns`` called in turn, ``rounds`` times: the drift of a
    shared machine's speed then hits them all alike. One list per round."""
    return [[timed_once(fn)[1] for fn in fns] for _ in range(rounds)]


def timed(fn, repeats: int) -> dict:
    """Wall times of one warm-up call and ``repeats`` further calls of ``fn``.

    ``fn`` must block until its work is done. The first call carries tracing
    and compilation, so ``compile_s`` is its excess over the steady median.
    """
    value, first = timed_once(fn)
    times = []
    for _ in range(repeats):
        value, seconds = timed_once(fn)
        times.append(seconds)
    median = statistics.median(times)
    return {
        "first_s": first,
        "median_s": median,
        "min_s": min(times),
        "times_s": times,
        "compile_s": first - median,
        "value": value,
    }


def load_average() -> list[float]:
    """1, 5 and 15 minute load averages: other work on the machine skews every timing."""
    return [round(v, 2) for v in os.getloadavg()]


def environment(load_at_start: list[float]) -> dict:
    """Versions, machine size and load, so that result files can be compared."""
    import jax
    import numpy
    import scipy

    info = {
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "jax_backend": jax.default_backend(),
        "x64": bool(jax.config.jax_enable_x64),
        "load_average_start": load_at_start,
        "load_average_end": load_average(),
    }
    try:
        import control

        info["control"] = control.__version__
    except ImportError:
        pass
    return info


def table(headers: list[str], rows: list[list]) -> str:
    """Plain-text table, right-aligned columns."""
    cells = [[str(h) for h in headers]] + [[str(c) for c in row] for row in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)) for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def fmt(value, spec: str = ".3g") -> str:
    return "-" if value is None else format(value, spec)


def write_json(path: pathlib.Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")


def write_report(args: argparse.Namespace, name: str, load: list[float], dtype: str, config: dict, **sections) -> None:
    """The JSON every benchmark writes: its name, the machine, its settings, its results."""
    settings = {"quick": args.quick, "dtype": dtype, "repeats": args.repeats, **config}
    write_json(args.output, {"benchmark": name, "environment": environment(load), "config": settings, **sections})
    print(f"\nload average at end (1, 5, 15 min): {load_average()}; wrote {args.output.name}")
