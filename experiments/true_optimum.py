"""Does the exact-delay GA find the optimum of the true integrals, and report it?

For ``exp(-L s) / (s + 1)`` with the true dead time (default L = 0.01, the
hardest of the paper's delays: the ideal derivative's jumps at t = L, 2L, ...
are where a sampled quadrature goes blind), ``pidjax.tune`` is run with its
defaults for ISE, IAE, ITAE and ITSE. Each tuned controller is then measured,
and a reference optimum found, on an independent integration of the same
continuous loop: the trapezoidal output-form scheme of ``tests/reference.py``
(no code shared with pidjax), at 10 and 20 nodes per delay and
Richardson-extrapolated. The reference optimum is the best end of compass
searches on that reference, run in lockstep, started from the tuned
controller and from the Ziegler-Nichols gains scaled by 0.5, 0.75 and 1
(log-gain steps of 0.3, 0.1, 0.03, 0.01 and 0.005). Reported per index:

* ``reported_vs_true``: the tuned ``value`` against the reference integral of
  its gains (bound: 1e-3);
* ``above_optimum``: the reference integral of the tuned gains against the
  reference optimum (bound: 0.5 %; never negative, as the tuned gains start
  one of the searches: the Ziegler-Nichols starts look for a better optimum
  elsewhere).

    python experiments/true_optimum.py [--delay 0.01] [--indices ISE IAE ITAE ITSE] [--quick]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

import pidjax

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
from reference import dead_time_integrals, extrapolated  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
INDICES = ("ISE", "IAE", "ITAE", "ITSE")
HORIZON = 15.0
NODES = (10, 20)
STEPS = (0.3, 0.1, 0.03, 0.01, 0.005)
STARTS = (0.5, 0.75, 1.0)
REPORT_BOUND = 1e-3
OPTIMUM_BOUND = 5e-3


def reference(gains, delay, index):
    """The extrapolated reference ``index`` of each row of ``gains``; inf
    where it overflows. An unstable loop needs no verdict of its own here:
    its growing error makes every index larger than a stable loop's."""
    gains = np.atleast_2d(gains)
    with np.errstate(over="ignore", invalid="ignore"):
        coarse, fine = (dead_time_integrals(gains, 1.0, 1.0, delay, HORIZON, n) for n in NODES)
        value = extrapolated(coarse, fine)[index.lower()]
    return np.where(np.isfinite(value), value, np.inf)


def compass(starts, delay, index):
    """Compass searches in log gains, one from each row of ``starts``, in
    lockstep (one batched reference call per round): every +-step move of
    one gain and of all three together; a search's step shrinks when none
    of its moves improves. Returns the gains, value and evaluations of each."""
    points = np.log(np.atleast_2d(np.asarray(starts, float)))
    best = reference(np.exp(points), delay, index)
    level = np.zeros(len(points), int)
    evaluations = np.ones(len(points), int)
    moves = np.concatenate([np.eye(3), -np.eye(3), np.ones((1, 3)), -np.ones((1, 3))])
    while np.any(level < len(STEPS)):
        active = np.flatnonzero(level < len(STEPS))
        candidates = points[active, None, :] + np.asarray(STEPS)[level[active], None, None] * moves
        values = reference(np.exp(candidates.reshape(-1, 3)), delay, index).reshape(len(active), len(moves))
        evaluations[active] += len(moves)
        for row, k in enumerate(active):
            j = int(np.argmin(values[row]))
            if values[row, j] < best[k]:
                points[k], best[k] = candidates[row, j], values[row, j]
            else:
                level[k] += 1
    return np.exp(points), best, evaluations


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--delay", type=float, default=0.01, help="one that makes 15 s whole reference steps (delay / 20)")
    p.add_argument("--indices", nargs="+", default=list(INDICES), choices=INDICES, help="which to tune")
    p.add_argument("--quick", action="store_true", help="one index, fewer generations (smoke run)")
    p.add_argument("--output", type=pathlib.Path, default=RESULTS / "true_optimum.json")
    args = p.parse_args()
    delay = args.delay
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant), float)
    rows = []
    for index in args.indices[:1] if args.quick else args.indices:
        start = time.perf_counter()
        search = (pidjax.GA(generations=30 if args.quick else 300), pidjax.Refine())
        tuned = pidjax.tune(plant, index, search=search)
        tune_s = time.perf_counter() - start
        true_value = float(reference(np.asarray(tuned.gains), delay, index)[0])
        starts = np.concatenate([np.asarray(tuned.gains)[None], zn[None] * np.asarray(STARTS)[:, None]])
        ends, values, evaluations = compass(starts, delay, index)
        gains, optimum = ends[int(np.argmin(values))], float(np.min(values))
        row = {
            "index": index,
            "tuned_gains": [float(g) for g in tuned.gains],
            "reported": float(tuned.value),
            "true": true_value,
            "reported_vs_true": float(tuned.value) / true_value - 1.0,
            "reference_optimum": optimum,
            "reference_gains": [float(g) for g in gains],
            "above_optimum": true_value / optimum - 1.0,
            "tune_s": tune_s,
            "evaluations": int(np.sum(evaluations)),
        }
        row["ok"] = abs(row["reported_vs_true"]) <= REPORT_BOUND and row["above_optimum"] <= OPTIMUM_BOUND
        rows.append(row)
        # Written after every index: each takes many minutes at the smallest delays.
        args.output.parent.mkdir(exist_ok=True)
        args.output.write_text(json.dumps({"delay": delay, "rows": rows}, indent=2))
        print(
            f"{index:5s} reported {row['reported']:.6g}  true {true_value:.6g}  "
            f"({row['reported_vs_true']:+.2e})  reference optimum {optimum:.6g}  "
            f"tuned {row['above_optimum']:+.3%} above  gains {np.round(tuned.gains, 4)} "
            f"vs {np.round(gains, 4)}  {'ok' if row['ok'] else 'FAIL'}",
            flush=True,
        )
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
