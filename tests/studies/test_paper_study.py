"""``pidjax paper``: the reconstructed Iterative Method and the written study."""

import csv
import json

import numpy as np
import pytest
import scipy.stats

import pidjax
from pidjax import INDEX_NAMES, internal, paper
from pidjax.internal import cli as main
from pidjax.internal import reconstruct_iterative_method


def test_iterative_method_is_reconstructed_from_its_table2_row():
    """Fitted to its five Table 2 indices per delay, the reconstructed
    controller matches them to a log residual below 0.01 (about 1 % per
    index) and is stable; on the Table 1 row it was not fitted to, its
    average stability margin is within 2 % of the paper's 37.86."""
    gains, residual = reconstruct_iterative_method()
    assert gains.shape == (9, 3) and np.all(residual < 0.01)
    plant = pidjax.FOPDT(1.0, 1.0, np.asarray(paper.DELAYS))
    values = pidjax.evaluate(gains, plant, loop=paper.LOOP)
    assert np.all(np.asarray(values.stable))
    published = paper.table2("iterative_method")
    for j, delay in enumerate(paper.DELAYS):
        ratio = float(values.ise[j]) / published[delay]["ISE"]
        assert abs(np.log(ratio)) < 0.03
    sm = np.mean(np.asarray(pidjax.margins(gains, plant, loop=pidjax.Loop(pidjax.DFR2())).critical_kp))
    np.testing.assert_allclose(sm, paper.table1()["stability_margin"]["iterative_method"], rtol=0.02)


def test_paper_command_writes_tables_figures_and_summary(tmp_path, capsys):
    """``pidjax paper --quick``: Table 1 has 5 measures x 7 methods, Table 2
    every index of every method at every delay; the Ziegler-Nichols cells are
    within 2 % of the paper's and the reconstructed Iterative Method's within
    3 %; the figures and the summary are written, every table's Markdown
    under a caption, and an index names every file of the folder. The
    Iterative Method never peaks within the 15 s horizon at L = 0.75: its
    peak time there is blank (None in the summary) and Table 1 averages the
    other eight delays, saying so."""
    assert main(["paper", "--quick", "--out", str(tmp_path), "--no-progress"]) == 0
    assert "Table 1" in capsys.readouterr().out
    table1 = list(csv.DictReader((tmp_path / "table1.csv").open()))
    table2 = list(csv.DictReader((tmp_path / "table2.csv").open()))
    assert len(table1) == 35 and len(table2) == 7 * 9 * 5
    for row in table2:
        if row["method"] == "ZN":
            assert abs(float(row["difference_percent"])) < 2
        if row["method"].startswith("IM"):
            assert abs(float(row["difference_percent"])) < 3
    names = [f"figure{n}{p}.png" for n in (3, 4) for p in "abcde"] + ["step_responses.png", "ga_convergence.png"]
    assert all((tmp_path / name).stat().st_size > 10_000 for name in names)
    spread = list(csv.DictReader((tmp_path / "convergence.csv").open()))
    assert len(spread) == 45 and all(int(r["runs"]) == 1 for r in spread)
    assert all(float(r["best_ratio_to_paper"]) == float(r["worst_ratio_to_paper"]) for r in spread)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["setting"]["generations"] == 30 and len(summary["gains"]["iterative_method"]) == 9
    assert (tmp_path / "table1.md").read_text().count("\n") == 39
    index = (tmp_path / "README.md").read_text()
    for path in tmp_path.iterdir():
        assert sum(f"`{path.name}`" in line for line in index.splitlines()) == 1, path.name
        if path.suffix == ".md" and path.name != "README.md":
            assert path.read_text().startswith("**"), path.name
    im = [r for r in summary["gains_table"] if r["method"] == "IM (reconstructed)"]
    assert [r["delay"] for r in im if r["peak_time_s"] is None] == [0.75]
    peak = next(r for r in table1 if r["measure"] == "peak time (s)" and r["method"] == "IM (reconstructed)")
    assert peak["delays_averaged"] == "8" and "(8 of 9)" in (tmp_path / "table1.md").read_text()
    _check_true_delay_tables(tmp_path)


def _check_true_delay_tables(folder):
    """The seven controllers on the true dead time: the DFR's jump at t = 0+
    is Kd / (1 + Kd) for this plant (1e-9), a true dead time's output starts
    at 0; the indices computed from the simulated responses are those of
    pidjax.evaluate (1e-9 relative, on three rows); each ranking lists the
    methods in the order of the index table, and its Kendall tau is
    scipy's."""
    measures = list(csv.DictReader((folder / "true_delay_measures.csv").open()))
    indices = list(csv.DictReader((folder / "true_delay_indices.csv").open()))
    ranking = list(csv.DictReader((folder / "true_delay_ranking.csv").open()))
    assert len(measures) == 63 and len(indices) == 63 * 5 and len(ranking) == 45
    for row in measures:
        kd = float(row["kd"])
        np.testing.assert_allclose(float(row["y0_dfr"]), kd / (1 + kd), rtol=1e-9)
    picked = [indices[k] for k in (0, 101, 303)]
    gains = np.array(
        [
            [float(m[g]) for g in ("kp", "ki", "kd")]
            for r in picked
            for m in measures
            if (m["method"], m["delay"]) == (r["method"], r["delay"])
        ]
    )
    plant = pidjax.FOPDT(1.0, 1.0, np.array([float(r["delay"]) for r in picked]))
    values = pidjax.evaluate(gains, plant, loop=internal.TRUE_LOOP)
    for k, row in enumerate(picked):
        np.testing.assert_allclose(float(row["true"]), float(getattr(values, row["index"].lower())[k]), rtol=1e-9)
    value = {(r["method"], r["delay"], r["index"], m): r[m] for r in indices for m in ("dfr", "true")}
    for row in ranking:
        for model in ("dfr", "true"):
            order = row[f"order_{model}"].split(" < ")
            numbers = [float(value[(method, row["delay"], row["index"], model)]) for method in order]
            assert numbers == sorted(numbers)
        dfr, true = row["order_dfr"].split(" < "), row["order_true"].split(" < ")
        tau = scipy.stats.kendalltau([dfr.index(m) for m in dfr], [true.index(m) for m in dfr]).statistic
        np.testing.assert_allclose(float(row["kendall_tau"]), tau, rtol=1e-12)


SMALL_GA = pidjax.GA(population=6, generations=3)


def test_bounds_study_counts_runs_against_the_best_any_arm_found():
    """Conclusion 3 at a tiny size: three arms per cell; every run is counted
    against the best value any arm's run found (so the best arm's best ratio
    is 1 and none is below), the paper-box arm searches the ZN/IM box, and
    the totals add the cells up."""
    delays = np.asarray(paper.DELAYS)
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(pidjax.FOPDT(1.0, 1.0, delays), delay_model=pidjax.DFR2()))
    box = internal.paper_style_bounds(zn, zn * [0.8, 0.5, 0.7])
    np.testing.assert_allclose(box[:, 0], zn * [0.4, 0.25, 0.35])
    np.testing.assert_allclose(box[:, 1], zn * 2)
    default = pidjax.sweep(paper.DELAYS, INDEX_NAMES, 2, loop=paper.LOOP, search=SMALL_GA)
    cells = {}
    for result in default.results:
        cells.setdefault((result.delay, result.index), []).append(result)
    study = internal.bounds_study(cells, box, 2, SMALL_GA.generations, population=SMALL_GA.population)
    rows = study["rows"]
    assert len(rows) == 45 * 3
    for j, delay in enumerate(paper.DELAYS):
        for run in study["runs"]["paper box"][(delay, "ITAE")]:
            assert np.all(box[j, 0] <= run.gains) and np.all(np.array(run.gains) <= box[j, 1])
        for name in INDEX_NAMES:
            mine = [r for r in rows if (r["delay"], r["index"]) == (delay, name.upper())]
            assert min(r["best_ratio_to_best"] for r in mine) == 1.0
            assert all(r["best_ratio_to_best"] >= 1.0 and 0 <= r["reach_best"] <= r["runs"] == 2 for r in mine)
    for total in study["totals"]:
        mine = [r for r in rows if r["arm"] == total["arm"]]
        assert total["runs"] == 90
        np.testing.assert_allclose(total["reach_best_percent"], 100 * sum(r["reach_best"] for r in mine) / 90)


@pytest.mark.slow
def test_true_delay_reoptimised_is_the_true_optimum_of_its_cells():
    """The GA re-run on the true dead time (tiny size): each cell's reported
    optimum is the exact-model index of its gains (1e-9 relative), and the
    excess of the DFR optimum is computed from the two values."""
    delays = np.asarray(paper.DELAYS)
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(pidjax.FOPDT(1.0, 1.0, delays), delay_model=pidjax.DFR2()))
    gains = {f"ga_{n.upper()}": zn * 0.6 for n in INDEX_NAMES}
    labels = {m: m.replace("ga_", "GA ") for m in gains}
    check = internal.true_delay_check(gains, labels)
    result = internal.true_delay_reoptimised(check, 1, SMALL_GA.generations, population=SMALL_GA.population)
    rows = result["rows"]
    assert len(rows) == 45
    found = np.array([[r["kp_true"], r["ki_true"], r["kd_true"]] for r in rows])
    plant = pidjax.FOPDT(1.0, 1.0, np.array([r["delay"] for r in rows]))
    values = pidjax.evaluate(found, plant, loop=internal.TRUE_LOOP)
    for k, row in enumerate(rows):
        np.testing.assert_allclose(row["true_optimum"], float(getattr(values, row["index"].lower())[k]), rtol=1e-9)
        excess = 100 * (row["dfr_optimum_on_true"] / row["true_optimum"] - 1)
        np.testing.assert_allclose(row["dfr_optimum_excess_percent"], excess, rtol=1e-12)
