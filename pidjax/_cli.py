"""Command line: ``pidjax demo`` and ``pidjax evaluate``."""

from __future__ import annotations

import argparse
import json
import math
import sys

import jax
import numpy as np


def _finite_or_none(value):
    value = float(value)
    return value if math.isfinite(value) else None


def _report(gains, plant, delay_model, convention, dt, horizon):
    """Indices, step measures and margins of one batch, as plain Python rows."""
    from . import evaluate, margins, step_metrics

    common = {"delay_model": delay_model, "dt": dt, "horizon": horizon}
    indices = evaluate(gains, plant, convention=convention, **common)
    steps = step_metrics(gains, plant, **common)
    margin = margins(gains, plant, delay_model=delay_model)
    rows = []
    for i in range(np.shape(gains)[0]):
        row = {"delay": float(np.broadcast_to(plant.delay, np.shape(gains)[:1])[i])}
        row.update(dict(zip(("kp", "ki", "kd"), map(float, np.asarray(gains)[i]), strict=False)))
        for group in (indices, steps, margin):
            for name, values in group._asdict().items():
                value = np.asarray(values)[i]
                row[name] = bool(value) if value.dtype == bool else _finite_or_none(value)
        rows.append(row)
    return rows


_COLUMNS = (
    ("delay", "L", "{:.3g}"),
    ("kp", "Kp", "{:.4g}"),
    ("ki", "Ki", "{:.4g}"),
    ("kd", "Kd", "{:.4g}"),
    ("mse", "MSE", "{:.6g}"),
    ("iae", "IAE", "{:.6g}"),
    ("ise", "ISE", "{:.6g}"),
    ("itae", "ITAE", "{:.6g}"),
    ("itse", "ITSE", "{:.6g}"),
    ("overshoot_percent", "OS %", "{:.1f}"),
    ("settling_time", "Ts5%", "{:.3f}"),
    ("rise_time", "Tr0-95", "{:.3f}"),
    ("peak_time", "Tp", "{:.3f}"),
    ("gain_margin", "GM", "{:.3g}"),
    ("phase_margin", "PM deg", "{:.1f}"),
    ("ms", "Ms", "{:.3f}"),
    ("stability_margin", "SM", "{:.3g}"),
    ("stable", "stable", "{}"),
)


def _table(rows, extra=()):
    columns = list(_COLUMNS) + list(extra)
    cells = [[head for _, head, _ in columns]]
    for row in rows:
        cells.append([("-" if row.get(key) is None else fmt.format(row[key])) for key, _, fmt in columns])
    widths = [max(len(r[i]) for r in cells) for i in range(len(columns))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=False)) for r in cells)


def _demo(args):
    from . import FOPDT, paper, rules

    plant = FOPDT(1.0, 1.0, np.asarray(paper.DELAYS))
    gains = np.asarray(rules.ziegler_nichols_closed_loop(plant, delay_model=args.delay_model))
    rows = _report(gains, plant, args.delay_model, args.convention, paper.DT, paper.HORIZON)
    published = paper.table2("ziegler_nichols")
    compare = args.delay_model == "dfr2" and args.convention == "paper"
    for row in rows:
        if compare:
            row["paper_itae"] = published[row["delay"]]["ITAE"]
            row["itae_difference_percent"] = 100 * (row["itae"] / row["paper_itae"] - 1)
    if args.json:
        print(json.dumps({"delay_model": args.delay_model, "convention": args.convention, "rows": rows}, indent=2))
        return
    print(
        f"Ziegler-Nichols PID on exp(-L s)/(s + 1), delay model {args.delay_model!r}, "
        f"{args.convention!r} indices, dt = {paper.DT} s, horizon = {paper.HORIZON} s"
    )
    extra = (
        [("paper_itae", "paper ITAE", "{:.6g}"), ("itae_difference_percent", "diff %", "{:+.2f}")] if compare else []
    )
    print(_table(rows, extra))


def _evaluate(args):
    from . import FOPDT

    try:
        gains = np.array([float(v) for v in args.gains.split(",")])
    except ValueError:
        raise ValueError(f"--gains must be three numbers Kp,Ki,Kd; got {args.gains!r}") from None
    if gains.shape != (3,):
        raise ValueError(f"--gains must be three numbers Kp,Ki,Kd; got {args.gains!r}")
    plant = FOPDT(args.gain, args.time_constant, args.delay)
    rows = _report(gains[None], plant, args.delay_model, args.convention, args.dt, args.horizon)
    if args.json:
        print(json.dumps(rows[0], indent=2))
    else:
        print(_table(rows))


def _parser():
    parser = argparse.ArgumentParser(prog="pidjax", description="PID evaluation for plants with dead time.")
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p, delay_model, convention):
        p.add_argument("--delay-model", default=delay_model, choices=["exact", "dfr2", "pade"])
        p.add_argument("--convention", default=convention, choices=["paper", "integral"])
        p.add_argument("--json", action="store_true", help="print JSON instead of a table")

    demo = sub.add_parser("demo", help="the paper's Ziegler-Nichols controllers at its nine delays")
    common(demo, "dfr2", "paper")
    demo.set_defaults(run=_demo)

    ev = sub.add_parser("evaluate", help="indices, step measures and margins of one PID")
    ev.add_argument("--delay", type=float, required=True, help="dead time L (s)")
    ev.add_argument("--gains", required=True, help="Kp,Ki,Kd")
    ev.add_argument("--gain", type=float, default=1.0, help="plant gain K")
    ev.add_argument("--time-constant", type=float, default=1.0, help="plant time constant T (s)")
    ev.add_argument("--dt", type=float, default=0.01)
    ev.add_argument("--horizon", type=float, default=15.0)
    common(ev, "exact", "integral")
    ev.set_defaults(run=_evaluate)
    return parser


def main(argv=None):
    jax.config.update("jax_enable_x64", True)
    args = _parser().parse_args(argv)
    try:
        args.run(args)
    except ValueError as error:
        print(f"pidjax: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
