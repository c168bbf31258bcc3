"""The command line."""

import json

import pytest

from pidjax.internal import cli as main


def test_evaluate_json(capsys):
    assert main(["evaluate", "--delay", "0.1", "--gains", "8.2,21.5,0.33", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["stable"] is True
    for key in ("mse", "iae", "ise", "itae", "itse", "overshoot_percent", "settling_time", "gain_margin", "ms"):
        assert isinstance(row[key], float)


def test_unstable_loop_shows_no_measures(capsys):
    """An unstable loop's indices (the penalty), step measures and margins
    are absent: "-" in the table beside stable False, null in JSON."""
    argv = ["evaluate", "--gains", "100,1,1", "--delay", "0.1"]
    assert main(argv) == 0
    head, row = capsys.readouterr().out.splitlines()
    assert head.split()[-1] == "stable" and head.count("ITAE") == 1
    # L, the gains, 13 measures from MSE to Kp x GM, the verdict.
    assert row.split() == ["0.1", "100", "1", "1", *["-"] * 13, "False"]
    assert main([*argv, "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row.pop("stable") is False
    assert [row.pop(k) for k in ("delay", "kp", "ki", "kd")] == [0.1, 100.0, 1.0, 1.0]
    assert set(row.values()) == {None} and {"itae", "overshoot_percent", "ms", "critical_kp"} <= set(row)


def test_evaluate_paper_mode_table(capsys):
    assert (
        main(
            ["evaluate", "--delay", "0.1", "--gains", "8.2,21.5,0.33", "--delay-model", "dfr2", "--convention", "paper"]
        )
        == 0
    )
    assert "ITAE" in capsys.readouterr().out


def test_demo_reproduces_table2(capsys):
    assert main(["demo", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert len(rows) == 9
    assert all(abs(r["itae_difference_percent"]) < 2 for r in rows)


@pytest.mark.parametrize(
    "argv", [["evaluate", "--delay", "-1", "--gains", "1,1,1"], ["evaluate", "--delay", "0.1", "--gains", "1,1"]]
)
def test_bad_input_exits_with_message(argv, capsys):
    assert main(argv) == 2
    assert "pidjax: error:" in capsys.readouterr().err


def test_nan_delay_is_one_line_naming_the_field(capsys):
    """A NaN delay is refused in one line, once, not once per member of the
    broadcast batch."""
    assert main(["evaluate", "--delay", "nan", "--gains", "1,1,1"]) == 2
    assert capsys.readouterr().err.strip() == "pidjax: error: FOPDT.delay must be finite; got nan"


GA_ARGS = ["--delay-model", "dfr2", "--convention", "paper", "--population", "12", "--generations", "6"]
GA_ARGS += ["--refine-steps", "4", "--no-progress"]


def test_tune_json(capsys):
    assert main(["tune", "--delay", "0.25", "--index", "itae", *GA_ARGS, "--json"]) == 0
    out, err = capsys.readouterr()
    assert err == ""  # --no-progress
    row = json.loads(out)
    assert row["index"] == "ITAE" and row["status"] == "ok"
    # The report evaluates the gains in another batch than the optimiser: round-off apart.
    assert row["value"] <= row["ga_value"] and row["itae"] == pytest.approx(row["value"], rel=1e-9)
    assert len(row["trace_best"]) == 6


def test_sweep_writes_tables(tmp_path, capsys):
    argv = ["sweep", "--delays", "0.1", "0.25", "--indices", "ise", "--seeds", "1", *GA_ARGS, "--out", str(tmp_path)]
    assert main(argv) == 0
    assert capsys.readouterr().out.count("\n") == 4
    assert len(json.loads((tmp_path / "sweep.json").read_text())) == 2
    assert (tmp_path / "sweep.csv").read_text().count("\n") == 3
    assert (tmp_path / "sweep.md").exists()
    # In chunks of one run, checkpointed: the same table, one file a chunk.
    folder = tmp_path / "checkpoint"
    argv[-1] = str(tmp_path / "chunked")
    assert main([*argv, "--chunk", "1", "--checkpoint", str(folder)]) == 0
    chunked = json.loads((tmp_path / "chunked" / "sweep.json").read_text())
    whole = json.loads((tmp_path / "sweep.json").read_text())
    # Batches of another size round the sums differently (about 1e-14).
    for column in ("kp", "ki", "kd", "value"):
        assert [r[column] for r in chunked] == pytest.approx([r[column] for r in whole], rel=1e-9)
    assert sorted(p.name for p in folder.iterdir()) == ["chunk_00000.json", "chunk_00001.json", "manifest.json"]


def test_progress_bar_reaches_the_end(capsys):
    from pidjax.internal import ProgressBar

    bar = ProgressBar(width=10)
    for done in range(1, 4):
        bar("GA", done, 3)
    err = capsys.readouterr().err
    assert err.endswith("[##########] 3/3\n")


def test_tune_reports_progress_lines_off_a_terminal(capsys):
    """Off a terminal (stderr captured) tune says what it starts, then
    reports each stage in whole lines, the last at its end."""
    assert main(["tune", "--delay", "0.25", "--index", "itae", *GA_ARGS[:-1], "--json"]) == 0
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "pidjax: tuning ITAE on 1.0 exp(-0.25 s) / (1.0 s + 1): GA of 12 x 6, then 4 refinement steps"
    assert "pidjax: GA 6/6" in lines and lines[-1] == "pidjax: refinement 4/4"
    assert all(line.startswith("pidjax: ") and "\r" not in line for line in lines)


def test_progress_lines_mark_each_quarter_of_each_stage(capsys):
    from pidjax.internal import ProgressLines

    lines = ProgressLines()
    for stage, total in (("GA", 8), ("GA", 8), ("refinement", 3)):
        for done in range(1, total + 1):
            lines(stage, done, total)
    quarters = [f"pidjax: GA {done}/8" for done in (2, 4, 6, 8)]
    expected = quarters * 2 + [f"pidjax: refinement {done}/3" for done in (1, 2, 3)]
    assert capsys.readouterr().err.splitlines() == expected


def test_paper_table1_keeps_whole_labels():
    from pidjax._cli import _table1_text

    labels = ("rise time, 0-95 % (s)", "stability margin SM = Kp x GM")
    table1 = [
        {"measure": label, "method": method, "pidjax": 1.234, "paper": 12.5}
        for label in labels
        for method in ("ZN", "IM (reconstructed)")
    ]
    head, *rows = _table1_text(table1).splitlines()
    assert head.split() == ["measure", "ZN", "IM", "(reconstructed)"]
    for label, row in zip(labels, rows, strict=True):
        assert row.strip().startswith(label) and row.split(label)[1].split() == ["1.23", "/", "12.5"] * 2
    assert len({len(line) for line in (head, *rows)}) == 1


def test_tune_bad_input_exits_with_message(capsys):
    assert main(["tune", "--delay", "0.1", *GA_ARGS[:-3], "--refine-steps", "0"]) == 2
    assert "Refine.steps" in capsys.readouterr().err


def test_rules_json_lists_every_rule_and_the_ga_last(capsys):
    from pidjax import rules

    assert main(["rules", "--delay", "0.25", "--with-ga", "--index", "itae", *GA_ARGS, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["rule"] for r in rows] == [*rules.RULES, "ga_itae"]
    assert all(r["stable"] for r in rows)
    # The GA starts from the Ziegler-Nichols and IMC controllers, among others.
    seeds = [r["itae"] for r in rows if r["rule"] in ("ziegler_nichols_closed_loop", "imc")]
    assert rows[-1]["itae"] <= min(seeds)


def test_rules_print_a_library_warning_as_one_note(capsys):
    """Six Zhuang-Atherton rules outside their fitted range warn alike: one
    note on stderr, without the warning's class or source line."""
    assert main(["rules", "--delay", "0.05", "--json"]) == 0
    err = capsys.readouterr().err
    assert err == "pidjax: note: zhuang_atherton: L / T = [0.05] is outside 0.1 to 2, where the rule was fitted\n"


def test_rules_report_a_rule_outside_its_domain(capsys):
    assert main(["rules", "--delay", "0", "--delay-model", "dfr2"]) == 0
    out = capsys.readouterr().out
    assert "cohen_coon: needs a delay L > 0" in out


def test_constraint_arguments_are_checked_before_compiling(capsys):
    with pytest.raises(SystemExit):
        main(["tune", "--delay", "0.25", "--constraint", "ms"])
    assert main(["tune", "--delay", "0.25", "--constraint", "margin=2", *GA_ARGS]) == 2
    assert "unknown constraint 'margin'" in capsys.readouterr().err


def test_load_objective_arguments(capsys):
    """--objective, --load-weight, --tune-setpoint-weight and the options
    reach tune: misuse is reported before compiling, and a small combined
    run reports b's range beside the gains' box, the tuned setpoint weight
    and the load step's index."""
    assert main(["tune", "--delay", "0.25", "--objective", "load", "--tune-setpoint-weight", *GA_ARGS]) == 2
    assert "Goal.tune_setpoint_weight=True needs objective" in capsys.readouterr().err
    assert main(["tune", "--delay", "0.25", "--output-limits", "1", "-1", *GA_ARGS]) == 2
    assert "u_min < u_max" in capsys.readouterr().err
    assert main(["tune", "--delay", "0.25", "--objective", "combined", "--load-weight", "0", *GA_ARGS]) == 2
    assert "Goal.load_weight must be a number in (0, 1000]" in capsys.readouterr().err
    args = ["--objective", "combined", "--load-weight", "2", "--tune-setpoint-weight", "--filter-time", "0.02"]
    assert main(["tune", "--delay", "0.25", *args, *GA_ARGS]) == 0
    out = capsys.readouterr().out
    assert "b in [0, 1]" in out and "objective combined; setpoint weight b = " in out and "load step: ITAE" in out


def test_evaluate_a_transfer_function(capsys):
    """``--num`` and ``--den`` give the loop of pidjax.TransferFunction (1e-12)."""
    import numpy as np

    import pidjax

    argv = ["evaluate", "--num", "1", "--den", "1,3,3,1", "--delay", "0.5", "--gains", "1,0.5,0.8", "--json"]
    assert main(argv) == 0
    row = json.loads(capsys.readouterr().out)
    expected = pidjax.evaluate(np.array([1.0, 0.5, 0.8]), pidjax.TransferFunction([1.0], [1.0, 3.0, 3.0, 1.0], 0.5))
    np.testing.assert_allclose(row["itae"], float(expected.itae), rtol=1e-12)
    assert main(["evaluate", "--num", "1", "--delay", "0.5", "--gains", "1,0.5,0.8"]) == 2
    assert "--num and --den go together" in capsys.readouterr().err


def test_evaluate_a_proper_plant_with_limits(capsys):
    """``--filter-time`` and ``--output-limits`` on a plant with a direct
    term: the library's sampled-data loop (1e-12)."""
    import numpy as np

    import pidjax

    argv = ["evaluate", "--num", "0.2,0.5,1,1", "--den", "1,3,3,1", "--delay", "0.5", "--gains", "1,0.5,0.1"]
    assert main([*argv, "--filter-time", "0.05", "--output-limits", "-1", "2", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    options = pidjax.PIDOptions(filter_time=0.05, output_limits=(-1.0, 2.0))
    plant = pidjax.TransferFunction([0.2, 0.5, 1.0, 1.0], [1.0, 3.0, 3.0, 1.0], 0.5)
    expected = pidjax.evaluate(np.array([1.0, 0.5, 0.1]), plant, loop=pidjax.Loop(options=options))
    np.testing.assert_allclose(row["iae"], float(expected.iae), rtol=1e-12)


def _step_csv(path, rng_seed=0):
    """A noisy step test of ``2 e^{-1.2 s} / (3 s + 1)`` from t = 1000 s,
    the input from 3 to 3.5, as a CSV with named columns."""
    import numpy as np

    rng = np.random.default_rng(rng_seed)
    t = 1000.0 + 0.05 * np.arange(800)
    u = 3.0 + 0.5 * (t >= 1002.0)
    tau = np.maximum(t - 1002.0 - 1.2, 0.0)
    y = 7.0 + 1.0 * -np.expm1(-tau / 3.0) + 0.01 * rng.standard_normal(t.size)
    lines = ["time,valve,level"] + [f"{a:.3f},{b},{c:.6f}" for a, b, c in zip(t, u, y, strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_identify_then_tune_the_saved_plant(tmp_path, capsys):
    """The two commands from a CSV to tuned gains: ``identify --out`` writes
    the plant (and the plot), ``tune --plant`` tunes it."""
    data = _step_csv(tmp_path / "step.csv")
    columns = ["--time-column", "time", "--input-column", "valve", "--output-column", "level"]
    plant, plot = tmp_path / "plant.json", tmp_path / "fit.png"
    assert main(["identify", str(data), *columns, "--out", str(plant), "--plot", str(plot), "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)
    assert fit["plant"]["type"] == "FOPDT"
    for name, truth in (("gain", 2.0), ("time_constant", 3.0), ("delay", 1.2)):
        assert abs(fit["parameters"][name] - truth) <= 4 * fit["standard_errors"][name]
    assert plot.stat().st_size > 0 and json.loads(plant.read_text())["plant"] == fit["plant"]
    argv = ["tune", "--plant", str(plant), "--population", "10", "--generations", "3", "--no-refine", "--json"]
    header = tmp_path / "pid.h"
    sampled = ["--sample-time", "0.2", "--filter-time", "0.2", "--export", str(header), "--dt", "0.05"]
    assert main([*argv, *sampled, "--no-progress"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["delay"] == pytest.approx(fit["plant"]["delay"]) and row["stable"] is True
    gains = ", ".join(f"K{k} = {row[f'k{k}']!r}" for k in "pid")
    assert "static inline double pid_update(pid_state *s, double r, double y)" in header.read_text()
    # Without --json the output says which sampled controller it tuned.
    assert main([*argv[:-1], *sampled[:4], "--no-progress"]) == 0
    assert "controller sampled at 0.2 s: integral tustin, derivative tustin, filter 0.2 s" in capsys.readouterr().out
    # Sampled without a filter: Tustin's integral, the backward derivative.
    assert main(["evaluate", "--plant", str(plant), "--gains", "0.8,0.3,0.1", "--sample-time", "0.2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["stable"] is True
    assert gains in header.read_text() and "sample time 0.2 s" in header.read_text()


def test_identify_a_template_in_text(tmp_path, capsys):
    data = _step_csv(tmp_path / "step.csv")
    columns = ["--time-column", "time", "--input-column", "valve", "--output-column", "level"]
    assert main(["identify", str(data), *columns, "--num", "b0", "--den", "a1,1"]) == 0
    out = capsys.readouterr().out
    assert "template: (b0) / (a1 s + 1) e^{-delay s}" in out
    assert abs(float(__import__("re").search(r"b0 = (\S+)", out)[1]) - 2.0) < 0.05


@pytest.mark.parametrize(
    "argv,message",
    [
        (["identify", "{data}"], "has no column 't' \\(its columns: time, valve, level\\); name it with --time-column"),
        (["identify", "{missing}"], "cannot read"),
        (["tune", "--plant", "{data}"], "is not JSON"),
        (["tune", "--plant", "{plant}", "--delay", "0.5"], "--plant takes the whole plant"),
        (["tune", "--index", "IAE"], "--delay is required"),
        # Before the tuning runs.
        (["tune", "--plant", "{plant}", "--export", "pid.txt", "--sample-time", "0.1"], "--export takes a file ending"),
        (["tune", "--plant", "{plant}", "--export", "pid.h"], "--export needs --sample-time"),
    ],
)
def test_identify_and_plant_file_errors(argv, message, tmp_path, capsys):
    data = _step_csv(tmp_path / "step.csv")
    plant = tmp_path / "plant.json"
    plant.write_text(json.dumps({"plant": {"type": "FOPDT", "gain": 1.0, "time_constant": 1.0, "delay": 0.5}}))
    names = {"data": data, "missing": tmp_path / "none.csv", "plant": plant}
    assert main([a.format(**names) for a in argv]) == 2
    err = capsys.readouterr().err
    assert "pidjax: error:" in err and len(err.strip().splitlines()) == 1
    assert __import__("re").search(message, err), err
