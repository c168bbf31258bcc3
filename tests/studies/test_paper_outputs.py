"""What ``pidjax paper`` writes, on small synthetic inputs: every figure
readable (labelled axes, nothing overlapping), every table captioned, the
gains beside the measures, the index of the folder, and the convention for
a time that did not happen within the horizon."""

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest
from figures import assert_readable

from pidjax import INDEX_NAMES, paper
from pidjax.studies import paper_beyond as beyond
from pidjax.studies import paper_study as study
from pidjax.studies import plots

DELAYS = np.asarray(paper.DELAYS)
IM, PEAK_MISSED = study.METHODS.index("iterative_method"), 7  # the Iterative Method's peak at L = 0.75


def _runs(value, generations=30):
    return [SimpleNamespace(ga_value=value, trace=SimpleNamespace(best=value * np.geomspace(3, 1, generations)))]


def _inputs():
    """Synthetic measures, indices, responses and GA runs of the study's
    seven methods at its nine delays; GA MSE's controller is GA ISE's, and
    the Iterative Method never peaks within the horizon at L = 0.75."""
    rng = np.random.default_rng(0)
    shape = (len(study.METHODS), DELAYS.size)
    measures = {key: rng.uniform(0.1, 2.0, shape) for key, _, _ in study.MEASURES}
    measures["peak_time_s"][IM, PEAK_MISSED] = np.nan
    indices = {name: np.exp(rng.normal(size=shape)) * DELAYS for name in INDEX_NAMES}
    mse, ise = study.METHODS.index("ga_MSE"), study.METHODS.index("ga_ISE")
    for group in (indices, measures):
        for values in group.values():
            values[mse] = values[ise]
    time = np.arange(1501) * paper.DT
    scale = (0.1 + DELAYS[None, :, None]) * rng.uniform(0.5, 2.0, (shape[0], 1, 1))
    output = 1 - np.exp(-time / scale) * np.cos(3 * time / scale)
    published = paper.table2_ga()
    per_cell = {(float(d), n.upper()): _runs(published[(float(d), n.upper())]) for d in DELAYS for n in INDEX_NAMES}
    ours = {"indices": indices, "measures": measures}
    return ours, SimpleNamespace(time=time, output=output), per_cell


def _check(trajectory):
    rows = [
        {"method": label, "delay": float(d), "index": n.upper(), "ratio_true_to_dfr": 1.0 + 0.01 * j}
        for label in study.LABELS.values()
        for j, d in enumerate(DELAYS)
        for n in INDEX_NAMES
    ]
    rows[-1]["ratio_true_to_dfr"] = None  # unstable on the true delay
    return {"trajectories": {"dfr": trajectory, "true": trajectory}, "indices": rows}


def _reoptimised():
    rows = []
    for d in DELAYS:
        for n in INDEX_NAMES:
            row = {"delay": float(d), "index": n.upper()}
            row.update({f"{g}_{model}": 1 / d for g in ("kp", "ki", "kd") for model in ("dfr", "true")})
            rows.append(row)
    rows[0]["kd_true"] = None
    return {"rows": rows}


def _bounds_study():
    rng = np.random.default_rng(1)
    cells = [(float(d), n.upper()) for d in DELAYS for n in INDEX_NAMES]
    runs = {
        arm: {cell: [SimpleNamespace(ga_value=1 + 10.0 ** rng.uniform(-6, 1)) for _ in range(3)] for cell in cells}
        for arm, _ in beyond.ARMS
    }
    return {"runs": runs, "best": dict.fromkeys(cells, 1.0)}


def _all_figures():
    ours, trajectory, per_cell = _inputs()
    figures = study.paper_figures(ours, trajectory, per_cell)
    figures.update(beyond.true_delay_figures(_check(trajectory), study.LABELS, _reoptimised()))
    figures.update(beyond.bounds_figures(_bounds_study()))
    return figures


FIGURES = [f"figure{n}{p}.png" for n in (3, 4) for p in "abcde"] + [
    "step_responses.png",
    "ga_convergence.png",
    "true_delay_steps.png",
    "true_delay_indices.png",
    "true_delay_gains.png",
    "bounds_study.png",
]


def test_every_figure_is_labelled_and_nothing_overlaps():
    """Every figure readable (see ``figures.assert_readable``)."""
    figures = _all_figures()
    assert sorted(figures) == sorted(FIGURES)
    for name, fig in figures.items():
        assert_readable(name, fig)


def test_figures_keep_the_real_data_in_range_and_say_what_is_missing():
    """Figure 3d draws the Iterative Method's missing peak time (no peak
    within the horizon) at the top of the axes, not at 15 s, and its legend
    says so; GA MSE's line, GA ISE's controller, says it lies on GA ISE's;
    tick labels are plain numbers, no powers of ten."""
    figures = _all_figures()
    per_delay, average = figures["figure3d.png"].axes
    assert per_delay.get_ylim()[1] < 5  # the synthetic times are below 2 s, the paper's averages below 3.5 s
    legend = [t.get_text() for t in figures["figure3d.png"].legends[0].get_texts()]
    assert plots.MISSING_LABEL in legend and any("on GA ISE's line" in t for t in legend)
    assert "8 of 9" in " ".join(t.get_text() for t in average.texts)
    for name in ("figure4d.png", "ga_convergence.png", "true_delay_indices.png", "bounds_study.png"):
        fig = figures[name]
        fig.canvas.draw()
        for ax in fig.axes:
            for label in ax.get_xticklabels() + ax.get_yticklabels():
                assert "times" not in label.get_text() and "^" not in label.get_text(), (name, label.get_text())
                assert "\u00d7" not in label.get_text(), (name, label.get_text())


def test_step_panels_fit_their_delay():
    """Each step-response panel shows half again its latest 5 % settling,
    not a fixed range: the smallest delay's panel is far shorter."""
    ours, trajectory, per_cell = _inputs()
    axes = study.paper_figures(ours, trajectory, per_cell)["step_responses.png"].axes[:9]
    ends = [ax.get_xlim()[1] for ax in axes]
    assert ends[0] < ends[-1] / 3 and all(end <= paper.HORIZON for end in ends)


def test_event_times_at_the_horizon_are_no_times():
    """A step-measure time at the horizon (the last sample) means the event
    did not happen within it: None in the tables; overshoot keeps its value."""
    np.testing.assert_array_equal(beyond.within_horizon([0.5, 14.99, paper.HORIZON]), [True, True, False])
    assert beyond._step_value("peak_time", paper.HORIZON, True) is None
    assert beyond._step_value("settling_time", 2.5, True) == 2.5
    assert beyond._step_value("overshoot_percent", paper.HORIZON, True) == paper.HORIZON
    assert beyond._step_value("rise_time", 0.5, False) is None


def _table(folder, name):
    return list(csv.DictReader((folder / f"{name}.csv").open()))


def test_tables_have_captions_gains_the_horizon_convention_and_an_index(tmp_path):
    """Tables 1 and 2, the gains and the convergence table open with a
    caption; Table 1 averages the Iterative Method's peak time over the 8
    delays where it peaked within the horizon and says so (``(8 of 9)``,
    ``delays_averaged``), the gains table leaves that cell blank (None in
    the summary); the convergence caption states its tolerance, under which
    a run 0.05 % above the paper's value counts; the index lists every file
    with a line saying what it is, and knows the files of the options."""
    ours, _, per_cell = _inputs()
    for runs in per_cell.values():
        runs[0].ga_value *= 1.0005
    rng = np.random.default_rng(2)
    gains = {m: rng.uniform(0.1, 5.0, (DELAYS.size, 3)) for m in study.METHODS}
    summary, files = study._paper_tables(str(tmp_path), ours, gains, per_cell, np.zeros(DELAYS.size), 1, 30)
    for name in ("table1", "table2", "gains", "convergence"):
        caption, blank, header = (tmp_path / f"{name}.md").read_text().splitlines()[:3]
        assert caption.startswith("**") and blank == "" and header.startswith("| ")
    assert "horizon" in (tmp_path / "table1.md").read_text().splitlines()[0]
    assert "plain sums" in (tmp_path / "table2.md").read_text().splitlines()[0]
    assert "0.1 %" in (tmp_path / "convergence.md").read_text().splitlines()[0]
    assert all(r["runs_at_or_below_paper"] == "1" for r in _table(tmp_path, "convergence"))

    table1 = [r for r in _table(tmp_path, "table1") if r["measure"] == "peak time (s)"]
    mean = np.mean(np.delete(ours["measures"]["peak_time_s"][IM], PEAK_MISSED))
    im = next(r for r in table1 if r["method"] == study.LABELS["iterative_method"])
    assert im["delays_averaged"] == "8" and float(im["pidjax"]) == pytest.approx(mean, rel=1e-12)
    assert all(r["delays_averaged"] == "9" for r in table1 if r is not im)
    assert f"| {mean:.6g} (8 of 9) |" in (tmp_path / "table1.md").read_text()

    controllers = _table(tmp_path, "gains")
    assert len(controllers) == 63
    for row in controllers:
        k, j = study.METHODS.index(_method(row["method"])), paper.DELAYS.index(float(row["delay"]))
        np.testing.assert_allclose([float(row[g]) for g in ("kp", "ki", "kd")], gains[study.METHODS[k]][j])
        assert (row["peak_time_s"] == "") == ((k, j) == (IM, PEAK_MISSED))
    assert study._plain(summary)["gains_table"][IM * DELAYS.size + PEAK_MISSED]["peak_time_s"] is None

    assert set(FIGURES) | set(beyond.CAPTIONS) <= set(study.FILES)  # what the options write too
    (tmp_path / "summary.json").write_text(json.dumps({}))
    study._write_index(str(tmp_path), files + ["summary.json"], 1, 30)
    index = (tmp_path / "README.md").read_text()
    for path in tmp_path.iterdir():
        lines = [line for line in index.splitlines() if f"`{path.name}`" in line]
        assert len(lines) == 1 and len(lines[0].split(": ", 1)[1]) > 10, path.name


def _method(label):
    return next(m for m, shown in study.LABELS.items() if shown == label)


def test_ranking_note_names_the_cells_where_integrals_and_sums_disagree():
    """Two controllers ordered one way by Table 2's sums and the other by
    the DFR integrals are a cell of the note; a near tie (GA MSE and GA
    ISE, 1e-8 apart) is not."""
    ours, _, _ = _inputs()
    rows = [
        {
            "method": study.LABELS[m],
            "delay": float(d),
            "index": n.upper(),
            "dfr": float(ours["indices"][n][k, j]) / 100,
        }
        for k, m in enumerate(study.METHODS)
        for j, d in enumerate(DELAYS)
        for n in INDEX_NAMES
    ]
    mse = study.METHODS.index("ga_MSE")
    for name in INDEX_NAMES:
        ours["indices"][name][mse] *= 1 - 1e-8
    for row in rows:
        if row["method"] == study.LABELS["ga_MSE"]:
            row["dfr"] *= 1 + 1e-8
    assert study._orders_differing(ours, rows) == []
    zn, ga = study.METHODS.index("ziegler_nichols"), study.METHODS.index("ga_IAE")
    first, second = sorted((zn, ga), key=lambda k: ours["indices"]["iae"][k, 1])
    swap = {study.LABELS[study.METHODS[first]]: 1.0, study.LABELS[study.METHODS[second]]: 0.5}
    for row in rows:
        if (row["delay"], row["index"]) == (0.025, "IAE") and row["method"] in swap:
            row["dfr"] = swap[row["method"]]
    assert study._orders_differing(ours, rows) == ["IAE at L = 0.025"]
    assert "IAE at L = 0.025" in study._ranking_note(["IAE at L = 0.025"])
