"""Command line: ``pidjax demo``, ``evaluate``, ``tune``, ``sweep``, ``rules`` and ``identify``."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import warnings

import jax
import numpy as np

from pidjax.analysis.measures import CONVENTIONS


def _finite_or_none(value):
    value = float(value)
    return value if math.isfinite(value) else None


def _loop(args, dt=None, horizon=None, options=None):
    """The loop the arguments name (``dt`` and ``horizon`` where they fix them)."""
    from pidjax.analysis.settings import Loop
    from pidjax.models.delay import delay_model_of

    dt = args.dt if dt is None else dt
    horizon = args.horizon if horizon is None else horizon
    return Loop(delay_model_of(args.delay_model), args.convention, dt, horizon, options)


def _report(gains, plant, loop):
    """Indices, step measures and margins of one batch, as plain Python rows;
    an unstable loop's measures are None (JSON null, "-" in a table): its
    indices are the penalty and its step measures those of a response held
    at the divergence bound, numbers that would read as a controller's."""
    from pidjax.tuning.tune import measure

    indices, steps, margin = measure(np.asarray(gains), plant, loop)
    rows = []
    for i in range(np.shape(gains)[0]):
        row = {"delay": float(np.broadcast_to(plant.delay, np.shape(gains)[:1])[i])}
        row.update(dict(zip(("kp", "ki", "kd"), map(float, np.asarray(gains)[i]), strict=False)))
        row["stable"] = bool(np.asarray(indices.stable)[i])
        for group in (indices, steps, margin):
            for name, values in group._asdict().items():
                if name == "stable":
                    continue
                value = np.asarray(values)[i]
                if not row["stable"]:
                    row[name] = None
                else:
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
    ("critical_kp", "Kp x GM", "{:.3g}"),
    ("stable", "stable", "{}"),
)


def _table(rows, extra=(), first=None):
    columns = ([first] if first else []) + list(_COLUMNS) + list(extra)
    cells = [[head for _, head, _ in columns]]
    for row in rows:
        cells.append([("-" if row.get(key) is None else fmt.format(row[key])) for key, _, fmt in columns])
    widths = [max(len(r[i]) for r in cells) for i in range(len(columns))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=False)) for r in cells)


def _demo(args):
    from pidjax import FOPDT, paper, rules

    plant = FOPDT(1.0, 1.0, np.asarray(paper.DELAYS))
    loop = _loop(args, paper.DT, paper.HORIZON)
    gains = np.asarray(rules.ziegler_nichols_closed_loop(plant, delay_model=loop.delay_model))
    rows = _report(gains, plant, loop)
    published = paper.table2("ziegler_nichols")
    compare = args.delay_model == "dfr2" and args.convention == "paper"
    for row in rows:
        if compare:
            row["paper_itae"] = published[row["delay"]]["ITAE"]
            # An unstable row has no index to set against the paper's.
            itae = row["itae"]
            row["itae_difference_percent"] = None if itae is None else 100 * (itae / row["paper_itae"] - 1)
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


def _coefficients(text, flag):
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(
            f"{flag} must be comma-separated numbers, highest power first, such as 1,3,3,1; got {text!r}"
        ) from None
    return np.array(values)


def _plant(args, delay=None):
    """The plant of the flags: ``--plant`` (a JSON file), ``--num`` and
    ``--den`` (a transfer function), else the FOPDT of ``--gain`` and
    ``--time-constant``; and its description."""
    from pidjax import FOPDT, TransferFunction
    from pidjax.identification.result import load_plant, plant_dict

    if getattr(args, "plant", None) is not None:
        if args.num is not None or args.den is not None or getattr(args, "delay", None) is not None:
            raise ValueError(
                "--plant takes the whole plant, its delay included, from its file: drop --num, --den, --delay"
            )
        plant = load_plant(args.plant)
        fields = ", ".join(f"{k} {v}" for k, v in plant_dict(plant).items() if k != "type")
        return plant, f"{type(plant).__name__} ({fields}) of {args.plant}"
    delay = getattr(args, "delay", None) if delay is None else delay
    if delay is None:
        raise ValueError("--delay is required: the plant's dead time in seconds (or --plant FILE for a saved plant)")
    if (args.num is None) != (args.den is None):
        raise ValueError("--num and --den go together: the numerator and denominator, highest power first")
    if args.num is not None:
        num, den = _coefficients(args.num, "--num"), _coefficients(args.den, "--den")
        return TransferFunction(num, den, delay), f"({args.num}) / ({args.den}) exp(-{delay} s)"
    return FOPDT(args.gain, args.time_constant, delay), f"{args.gain} exp(-{delay} s) / ({args.time_constant} s + 1)"


def _plant_flags(p):
    p.add_argument("--gain", type=float, default=1.0, help="plant gain K")
    p.add_argument("--time-constant", type=float, default=1.0, help="plant time constant T (s)")
    p.add_argument(
        "--num",
        help="transfer-function numerator, highest power first (e.g. 1), instead of the FOPDT; of the "
        "denominator's degree, a plant with a direct term (needs --filter-time)",
    )
    p.add_argument("--den", help="transfer-function denominator, highest power first (e.g. 1,3,3,1)")
    p.add_argument(
        "--plant",
        metavar="FILE",
        help="the plant of a JSON file (as 'pidjax identify --out' writes it), instead of the flags above and --delay",
    )


def _evaluate(args):
    try:
        gains = np.array([float(v) for v in args.gains.split(",")])
    except ValueError:
        raise ValueError(f"--gains must be three numbers Kp,Ki,Kd; got {args.gains!r}") from None
    if gains.shape != (3,):
        raise ValueError(f"--gains must be three numbers Kp,Ki,Kd; got {args.gains!r}")
    plant, _ = _plant(args)
    rows = _report(gains[None], plant, _loop(args, options=_options(args)))
    if args.json:
        print(json.dumps(rows[0], indent=2))
    else:
        print(_table(rows))


class ProgressBar:
    """A one-line bar on stderr: the GA's generations, then the refinement's steps."""

    def __init__(self, stream=None, width=30):
        self.stream = stream or sys.stderr
        self.width = width
        self.stage = None

    def __call__(self, stage, done, total):
        if stage != self.stage and self.stage is not None:
            self.stream.write("\n")
        self.stage = stage
        filled = self.width * done // max(total, 1)
        bar = "#" * filled + "." * (self.width - filled)
        self.stream.write(f"\r{stage:>10} [{bar}] {done}/{total}")
        if done >= total:
            self.stream.write("\n")
            self.stage = None
        self.stream.flush()


class ProgressLines:
    """Progress as whole lines on stderr, for a log or a pipe, where a bar's
    carriage returns would pile up: each stage at every quarter of its count."""

    def __init__(self, stream=None, parts=4):
        self.stream = stream or sys.stderr
        self.parts = parts
        self.stage, self.done, self.part = None, 0, 0

    def __call__(self, stage, done, total):
        # A sweep's next chunk counts its stage again from the start.
        if stage != self.stage or done <= self.done:
            self.stage, self.part = stage, 0
        self.done = done
        part = self.parts * done // max(total, 1)
        if part > self.part:
            self.part = part
            self.stream.write(f"pidjax: {stage} {done}/{total}\n")
            self.stream.flush()


def _progress(args):
    """A bar on a terminal (or with --progress), whole lines elsewhere,
    nothing with --no-progress."""
    if args.progress is False:
        return None
    return ProgressBar() if args.progress or sys.stderr.isatty() else ProgressLines()


def _announce(args, what, search):
    """A line on stderr, unless --no-progress, saying what ``search`` is
    about to do: the first progress report waits for the first slice of
    generations, compiling included (tens of seconds the first time)."""
    if args.progress is False:
        return
    stages = search if isinstance(search, tuple) else (search,)
    steps = f", then {stages[1].steps} refinement steps" if len(stages) > 1 else ""
    line = f"pidjax: {what}: GA of {stages[0].population} x {stages[0].generations}{steps}"
    print(line, file=sys.stderr, flush=True)


def _options(args):
    """The controller's options the arguments name, or None (the ideal PID)."""
    sample_time = getattr(args, "sample_time", None)
    if args.filter_time is None and args.output_limits is None and sample_time is None:
        return None
    from pidjax.models.controller import PIDOptions

    limits = None if args.output_limits is None else tuple(args.output_limits)
    options = PIDOptions(filter_time=args.filter_time, output_limits=limits, sample_time=sample_time)
    if sample_time is not None:
        # Tustin's derivative needs a filter: without one the default is the
        # backward derivative; an explicit --method is taken as given.
        derivative = args.method or ("tustin" if args.filter_time is not None else "backward")
        options = options._replace(integral_method=args.method or "tustin", derivative_method=derivative)
    return options


def _sampling_flags(p):
    p.add_argument(
        "--sample-time", type=float, help="the controller's sample time (s): a discrete PID, the plant continuous"
    )
    p.add_argument(
        "--method",
        choices=["forward", "backward", "tustin"],
        help="with --sample-time: the discretisation of the integral and the filtered derivative (default "
        "tustin; the derivative backward without --filter-time)",
    )


def _ga_settings(args):
    """The keywords of ``tune`` and ``sweep`` the arguments name."""
    from pidjax.tuning.settings import GA, Goal, Refine

    ga = GA(
        population=args.population,
        generations=args.generations,
        encoding=args.encoding,
        bounds="auto" if args.bounds is None else [args.bounds[:3], args.bounds[3:]],
        warm_start=not args.no_warm_start,
    )
    settings = {
        "loop": _loop(args, options=_options(args)),
        "goal": Goal(
            objective=args.objective,
            load_weight=args.load_weight,
            constraints=dict(args.constraint) if args.constraint else None,
            tune_setpoint_weight=args.tune_setpoint_weight,
        ),
        "search": ga if args.no_refine else (ga, Refine(steps=args.refine_steps)),
        "progress": _progress(args),
    }
    return settings


def _constraint(text):
    """``NAME=BOUND`` of ``--constraint``."""
    name, _, bound = text.partition("=")
    try:
        return name.strip(), float(bound)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=BOUND such as ms=1.4; got {text!r}") from None


def _tune(args):
    from pidjax import tune
    from pidjax.tuning.results import plain

    plant, described = _plant(args)
    settings = _ga_settings(args)
    language = _export_language(args)
    _announce(args, f"tuning {args.index} on {described}", settings["search"])
    result = tune(plant, args.index, seed=args.seed, **settings)
    if args.export:
        _export(args, result, language)
    row = result.row()
    if args.json:
        row.update(lower=list(result.lower), upper=list(result.upper), encoding=result.encoding)
        row.update(trace_best=result.trace.best.tolist())
        print(json.dumps({k: plain(v) for k, v in row.items()}, indent=2))
        return
    print(
        f"{result.index} on {described}, delay model "
        f"{args.delay_model!r}, {args.convention!r} indices; seed {args.seed}"
    )
    options = result.options
    if options is not None and options.sampled:
        # The table below is the sampled loop's: say which controller it is.
        filtered = "no derivative filter" if options.filter_time is None else f"filter {options.filter_time:g} s"
        print(
            f"controller sampled at {options.sample_time:g} s: integral {options.integral_method}, "
            f"derivative {options.derivative_method}, {filtered}"
        )
    if result.gains is None:
        print("no stable candidate: every controller the GA met was unstable; widen or move the bounds")
        return
    print(f"GA {result.ga_value:.6g} -> refined {result.value:.6g} ({100 * result.improvement:.3g} % lower)")
    names = ("Kp", "Ki", "Kd") if result.encoding == "gains" else ("Kp", "Ti", "Td")
    names += ("b",) * (len(result.lower) - 3)
    box = ", ".join(f"{n} in [{lo:.4g}, {hi:.4g}]" for n, lo, hi in zip(names, result.lower, result.upper, strict=True))
    print(f"box ({result.encoding}): {box}")
    if result.objective != "setpoint" or args.tune_setpoint_weight:
        line = f"objective {result.objective}; setpoint weight b = {result.setpoint_weight:.4g}"
        if result.load:
            load = result.load
            line += f"; load step: {result.index} {load[result.index.lower()]:.6g}, peak |y| {load['peak']:.4g}"
        print(line)
    for name, check in (result.constraints or {}).items():
        verdict = "met" if check["met"] else "NOT met"
        print(f"constraint {name}: {check['value']:.4g} against {check['bound']:.4g}, {verdict}")
    print(_table([row]))


def _export_language(args):
    """``--export FILE``'s language, checked before anything runs."""
    if not args.export:
        return None
    if args.sample_time is None:
        raise ValueError("--export needs --sample-time: the code runs the controller at its sample time")
    suffix = os.path.splitext(args.export)[1].lower()
    languages = {".h": "c", ".c": "c", ".py": "python"}
    if suffix not in languages:
        raise ValueError(f"--export takes a file ending in .h or .c (C) or .py (Python); got {args.export!r}")
    return languages[suffix]


def _export(args, result, language):
    """``--export FILE``: the tuned controller, as tuned, as C or Python code."""
    from pidjax.models.export import export

    if result.gains is None:
        raise ValueError("no stable candidate: nothing to export")
    export(result.discretize(), language, args.export)
    print(f"controller written to {args.export}", file=sys.stderr)


def _rules(args):
    from pidjax import rules, tune

    plant, described = _plant(args)
    rows = []
    for name, rule in rules.RULES.items():
        try:
            gains = np.asarray(rule(plant))[None]
        except ValueError as error:
            rows.append({"rule": name, "error": str(error)})
            continue
        rows.append({"rule": name, **_report(gains, plant, _loop(args, options=rules.options(name, plant)))[0]})
    if args.with_ga:
        from pidjax.models.controller import PIDOptions

        settings = _ga_settings(args)
        _announce(args, f"tuning {args.index} on {described}", settings["search"])
        result = tune(plant, args.index, **settings)
        label = f"ga_{args.index.lower()}"
        if result.gains is None:
            rows.append({"rule": label, "error": "no stable candidate"})
        else:
            options = (settings["loop"].options or PIDOptions())._replace(setpoint_weight=result.setpoint_weight)
            gains = np.array(result.gains)[None]
            rows.append({"rule": label, **_report(gains, plant, _loop(args, options=options))[0]})
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"Rules on {described}, delay model {args.delay_model!r}, {args.convention!r} indices")
    print(_table([r for r in rows if "error" not in r], first=("rule", "rule", "{}")))
    for row in rows:
        if "error" in row:
            print(f"{row['rule']}: {row['error']}")


def _table1_text(table1):
    """The paper study's Table 1 rows as console lines: a measure a line, its
    label whole, a column per method of cells "pidjax / paper"."""
    from pidjax.studies.paper_study import table1_mean

    methods = list(dict.fromkeys(r["method"] for r in table1))
    cells = [["measure", *methods]]
    for measure in dict.fromkeys(r["measure"] for r in table1):
        values = [f"{table1_mean(r, 3)} / {r['paper']:.3g}" for r in table1 if r["measure"] == measure]
        cells.append([measure, *values])
    widths = [max(len(row[i]) for row in cells) for i in range(len(cells[0]))]
    lines = [
        [row[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(row[1:], widths[1:], strict=True)] for row in cells
    ]
    return "\n".join("  " + "  ".join(line) for line in lines)


def _paper(args):
    from pidjax.studies.paper_study import run_paper_study

    bar = _progress(args)
    settings = {"seeds": args.seeds, "generations": 30 if args.quick else 300, "progress": bar}
    extra = {"true_delay": args.true_delay, "bounds_study": args.bounds_study}
    summary = run_paper_study(args.out, figures=not args.no_figures, **extra, **settings)
    if args.json:
        print(json.dumps({k: summary[k] for k in ("setting", "table1", "iterative_method_fit_residual", "seconds")}))
        return
    print(f"The paper's study in paper mode, {args.seeds} seed(s): {summary['seconds']:.1f} s; wrote {args.out}/")
    print("Table 1, averages over the nine delays (pidjax / paper):")
    print(_table1_text(summary["table1"]))
    residual = summary["iterative_method_fit_residual"]
    low, high = min(residual), max(residual)
    print(f"Iterative Method, reconstructed from its Table 2 indices: log residual {low:.3g} to {high:.3g}")
    found = summary["true_delay"]["findings"]
    lost = found["unstable_on_true_delay"]
    print("On the true dead time instead of the DFR approximant:")
    print(f"  unstable: {', '.join(lost) if lost else 'none'}")
    print(f"  the DFR's jump y(0+) of the GA controllers: up to {found['largest_y0_dfr']:.3g} (a dead time has none)")
    changed, cells = found["cells_whose_best_method_changes"], found["cells"]
    print(f"  best method changes in {changed} of {cells} (delay, index) cells")
    for row in summary.get("bounds_study", {}).get("totals", []):
        print(
            f"  {row['arm']}: {row['reach_best_percent']:.0f} % of {row['runs']} runs reach the best found, "
            f"{row['cells_never_reaching_best']} cells never"
        )


def _sweep(args):
    from pidjax import paper, sweep

    delays = args.delays if args.delays else list(paper.DELAYS)
    settings = _ga_settings(args)
    grid = f"{len(delays)} delays x {len(args.indices)} indices x {args.seeds} seeds"
    _announce(args, f"sweeping {grid}", settings["search"])
    table = sweep(
        delays,
        args.indices,
        args.seeds,
        plant=_plant(args, 0.0)[0],
        chunk=args.chunk,
        checkpoint=args.checkpoint,
        **settings,
    )
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        table.to_csv(os.path.join(args.out, "sweep.csv"))
        table.to_markdown(os.path.join(args.out, "sweep.md"))
        table.to_json(os.path.join(args.out, "sweep.json"), indent=2)
    if args.json:
        print(table.to_json(indent=2))
    else:
        print(table.to_markdown(digits=5), end="")
    if args.out:
        print(f"wrote sweep.csv, sweep.md and sweep.json to {args.out}", file=sys.stderr)


def _loop_flags(p, delay_model, convention):
    """The loop's flags and --json, on every command that simulates."""
    p.add_argument("--delay-model", default=delay_model, choices=["exact", "dfr2", "pade"])
    p.add_argument("--convention", default=convention, choices=list(CONVENTIONS))
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def _tuning_flags(p):
    """The plant's, the search's, the goal's and the loop's flags of tune, sweep and rules."""
    _plant_flags(p)
    p.add_argument("--population", type=int, default=100)
    p.add_argument("--generations", type=int, default=300, help="evaluated populations, the first included")
    p.add_argument("--encoding", default="log-time", choices=["log-time", "gains"])
    p.add_argument(
        "--bounds",
        type=float,
        nargs=6,
        metavar="X",
        help="lower then upper box in the encoding's units (default: auto, from Ku and Tu)",
    )
    p.add_argument(
        "--constraint",
        type=_constraint,
        action="append",
        metavar="NAME=BOUND",
        help="ms=1.4, gain_margin=2, phase_margin=45, overshoot=5 or control=3 (max |u|); repeatable",
    )
    p.add_argument(
        "--objective",
        default="setpoint",
        choices=["setpoint", "load", "combined"],
        help="the response whose index is minimised: the setpoint step, a unit load step at the plant input, "
        "or the setpoint index plus --load-weight times the load index",
    )
    p.add_argument("--load-weight", type=float, default=1.0, help="the load index's weight in 'combined'")
    p.add_argument("--tune-setpoint-weight", action="store_true", help="tune the setpoint weight b in [0, 1] jointly")
    p.add_argument("--filter-time", type=float, help="derivative filter time constant (default: ideal)")
    p.add_argument("--output-limits", type=float, nargs=2, metavar=("U_MIN", "U_MAX"), help="actuator limits")
    _sampling_flags(p)
    p.add_argument("--no-warm-start", action="store_true", help="uniform initial population only")
    p.add_argument("--no-refine", action="store_true", help="skip the gradient refinement")
    p.add_argument("--refine-steps", type=int, default=200)
    p.add_argument("--dt", type=float, default=0.01)
    p.add_argument("--horizon", type=float, default=15.0)
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="a progress bar (default: on a terminal; elsewhere progress lines)",
    )


def _paper_command(sub):
    """``pidjax paper``."""
    pa = sub.add_parser("paper", help="the paper's study: Tables 1-2 and Figures 3-4 beside the published numbers")
    pa.add_argument("--out", default="paper-results", help="output folder (default ./paper-results)")
    pa.add_argument("--seeds", type=int, default=1, help="GA runs per cell; the best is reported")
    pa.add_argument("--quick", action="store_true", help="30 GA generations, for a smoke run")
    pa.add_argument("--no-figures", action="store_true")
    pa.add_argument(
        "--true-delay",
        action="store_true",
        help="also re-run the GA study on the true dead time (about 28 minutes more with one seed on 2 cores)",
    )
    pa.add_argument(
        "--bounds-study",
        action="store_true",
        help="also run the GA in paper-style boxes and automatic ones, --seeds runs per cell (use --seeds 20)",
    )
    pa.add_argument("--json", action="store_true", help="print the summary's tables as JSON")
    pa.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="a progress bar (default: on a terminal; elsewhere progress lines)",
    )
    pa.set_defaults(run=_paper)


def _read_columns(path, names):
    """The named columns of a CSV file with a header row, as float arrays."""
    import csv

    try:
        with open(path, newline="") as handle:
            rows = list(csv.reader(handle))
    except OSError as error:
        raise ValueError(f"cannot read {path!r}: {error.strerror}") from None
    if len(rows) < 2:
        raise ValueError(f"{path!r} must have a header row and then one row per sample")
    header = [h.strip() for h in rows[0]]
    columns = {}
    for flag, name in names.items():
        if name not in header:
            raise ValueError(f"{path!r} has no column {name!r} (its columns: {', '.join(header)}); name it with {flag}")
        index = header.index(name)
        values = []
        for line, row in enumerate(rows[1:], start=2):
            text = row[index].strip() if index < len(row) else ""
            try:
                values.append(float(text) if text else math.nan)
            except ValueError:
                raise ValueError(f"{path!r} line {line}: column {name!r} holds {text!r}, not a number") from None
        columns[name] = np.array(values)
    return [columns[name] for name in names.values()]


def _identify(args):
    from pidjax.identification.fit import identify
    from pidjax.identification.structures import Template

    t, u, y = _read_columns(
        args.data,
        {"--time-column": args.time_column, "--input-column": args.input_column, "--output-column": args.output_column},
    )
    if (args.num is None) != (args.den is None):
        raise ValueError("--num and --den go together: a template's numerator and denominator, highest power first")
    if args.num is not None and args.model is not None:
        raise ValueError("--model and --num/--den exclude each other: a family by name, or a template")
    if args.num is not None:

        def entries(text):
            values = []
            for item in text.split(","):
                item = item.strip()
                try:
                    values.append(float(item))
                except ValueError:
                    values.append(item)
            return values

        model = Template(entries(args.num), entries(args.den))
    else:
        model = args.model or "fopdt"
    fit = identify(t, u, y, model, max_delay=args.max_delay)
    try:
        if args.out:
            fit.save(args.out)
        if args.plot:
            import matplotlib

            matplotlib.use("Agg")
            fit.plot().savefig(args.plot, dpi=120, bbox_inches="tight")
    except OSError as error:
        raise ValueError(f"cannot write {error.filename!r}: {error.strerror}") from None
    if args.json:
        print(json.dumps(fit.to_dict(), indent=2))
        return
    print(fit)
    if args.out:
        print(f"plant written to {args.out}: pidjax tune --plant {args.out}")


def _identify_command(sub):
    """``pidjax identify``."""
    ident = sub.add_parser("identify", help="fit a plant with a dead time to a CSV record of a step (or any) test")
    ident.add_argument("data", help="CSV file with a header row: time, input and output columns")
    ident.add_argument(
        "--model",
        choices=["fopdt", "sopdt", "ipdt", "ifopdt"],
        help="fopdt (the default), sopdt (real or complex poles), ipdt, or ifopdt (FOPDT with an integrator)",
    )
    ident.add_argument("--num", help="a template's numerator instead of --model: numbers fixed, names fitted (b0)")
    ident.add_argument("--den", help="... and its denominator, highest power first (1,a2,a1,a0)")
    ident.add_argument("--time-column", default="t", help="the time column's header (default t)")
    ident.add_argument("--input-column", default="u", help="the input column's header (default u)")
    ident.add_argument("--output-column", default="y", help="the output column's header (default y)")
    ident.add_argument("--max-delay", type=float, help="the largest delay considered (s)")
    ident.add_argument("--out", metavar="FILE", help="write the fit as JSON, for 'pidjax tune --plant FILE'")
    ident.add_argument("--plot", metavar="FILE", help="save the plot of the data against the model (PNG, PDF, SVG)")
    ident.add_argument("--json", action="store_true", help="print the fit as JSON")
    ident.set_defaults(run=_identify)


def _cache(args):
    from pidjax.cache import cache_directory, cache_size, clear_cache

    directory = cache_directory()
    if args.clear:
        programs, size = clear_cache(directory)
        print(f"removed {programs} compiled programs ({size / 2**20:.1f} MiB) from {directory}")
        return
    programs, size = cache_size(directory)
    state = "off (--no-cache or PIDJAX_NO_CACHE)" if args.no_cache else "on"
    print(f"compilation cache {state}: {directory}, {programs} programs, {size / 2**20:.1f} MiB")


def _parser():
    parser = argparse.ArgumentParser(prog="pidjax", description="PID evaluation for plants with dead time.")
    parser.add_argument(
        "--no-cache",
        action="store_true",
        default=os.environ.get("PIDJAX_NO_CACHE", "").lower() not in ("", "0", "false", "no"),
        help="compile every program afresh: no on-disk compilation cache (also PIDJAX_NO_CACHE=1)",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="the paper's Ziegler-Nichols controllers at its nine delays")
    _loop_flags(demo, "dfr2", "paper")
    demo.set_defaults(run=_demo)

    ev = sub.add_parser("evaluate", help="indices, step measures and margins of one PID")
    ev.add_argument("--delay", type=float, help="dead time L (s); required unless --plant")
    ev.add_argument("--gains", required=True, help="Kp,Ki,Kd")
    _plant_flags(ev)
    ev.add_argument("--filter-time", type=float, help="derivative filter time constant (default: ideal)")
    ev.add_argument("--output-limits", type=float, nargs=2, metavar=("U_MIN", "U_MAX"), help="actuator limits")
    _sampling_flags(ev)
    ev.add_argument("--dt", type=float, default=0.01)
    ev.add_argument("--horizon", type=float, default=15.0)
    _loop_flags(ev, "exact", "integral")
    ev.set_defaults(run=_evaluate)

    tn = sub.add_parser("tune", help="tune a PID for one plant (an FOPDT or --num/--den) with the GA and refinement")
    tn.add_argument("--delay", type=float, help="dead time L (s); required unless --plant")
    tn.add_argument("--index", default="ITAE", type=str.upper, choices=["MSE", "IAE", "ISE", "ITAE", "ITSE"])
    tn.add_argument("--seed", type=int, default=0)
    tn.add_argument(
        "--export", metavar="FILE", help="with --sample-time: write the tuned controller as C (.h, .c) or Python (.py)"
    )
    _tuning_flags(tn)
    _loop_flags(tn, "exact", "integral")
    tn.set_defaults(run=_tune)

    sw = sub.add_parser("sweep", help="tune every delay x index x seed in one compiled GA")
    sw.add_argument("--delays", type=float, nargs="+", help="dead times (s); default the paper's nine")
    sw.add_argument(
        "--indices", nargs="+", type=str.upper, default=["MSE", "IAE", "ISE", "ITAE", "ITSE"], metavar="INDEX"
    )
    sw.add_argument("--seeds", type=int, default=1, help="seeds 0 to N - 1 for every cell")
    sw.add_argument("--out", help="folder for sweep.csv, sweep.md and sweep.json")
    sw.add_argument("--chunk", type=int, help="runs per compiled call, at most (default 1024: bounds the memory)")
    sw.add_argument(
        "--checkpoint", metavar="DIR", help="write each finished chunk to DIR; run again to resume after a kill"
    )
    _tuning_flags(sw)
    _loop_flags(sw, "exact", "integral")
    sw.set_defaults(run=_sweep)

    ru = sub.add_parser("rules", help="every classical rule's controller, indices, step measures and margins")
    ru.add_argument("--delay", type=float, help="dead time L (s); required unless --plant")
    ru.add_argument("--with-ga", action="store_true", help="add the GA's controller (pidjax.tune) as the last row")
    ru.add_argument("--index", default="ITAE", type=str.upper, choices=["MSE", "IAE", "ISE", "ITAE", "ITSE"])
    _tuning_flags(ru)
    _loop_flags(ru, "exact", "integral")
    ru.set_defaults(run=_rules)

    _paper_command(sub)
    _identify_command(sub)

    ca = sub.add_parser("cache", help="where the compiled programs are kept, and how many; --clear removes them")
    ca.add_argument("--clear", action="store_true", help="remove every kept program")
    ca.set_defaults(run=_cache)
    return parser


class _Notes:
    """The warnings raised while a command runs (the library's own, such as
    a rule outside its fitted range, and any of JAX's or numpy's) as notes,
    one line each on stderr: what they say, not the source line that raised
    them; each once, however many rules or runs raise it."""

    def __init__(self):
        self.seen = set()

    def __call__(self, message, category, filename, lineno, file=None, line=None):
        text = str(message)
        if text not in self.seen:
            self.seen.add(text)
            print(f"pidjax: note: {text}", file=sys.stderr)


def main(argv=None):
    jax.config.update("jax_enable_x64", True)
    args = _parser().parse_args(argv)
    if args.command != "cache":
        from pidjax.cache import disable_compilation_cache, enable_compilation_cache

        if args.no_cache:
            disable_compilation_cache()
        else:
            # A second run with the same shapes loads its programs (most of
            # a first call's time) from disk.
            try:
                enable_compilation_cache()
            except (OSError, RuntimeError) as error:
                print(f"pidjax: compiling without the on-disk cache ({error})", file=sys.stderr)
    with warnings.catch_warnings():
        warnings.showwarning = _Notes()
        try:
            args.run(args)
        except ValueError as error:
            print(f"pidjax: error: {error}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
