"""pidjax.tune and pidjax.sweep: results consistent with the evaluator, the
box, the warm start, reproducibility, no recompilation and bad input.

Small GAs keep these fast; the paper-size study is experiments/bench_ga.py
and experiments/ga_paper_cells.py.
"""

import csv
import dataclasses
import io
import json

import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import compilations

import pidjax

LOOP = pidjax.Loop(delay_model=pidjax.DFR2(), convention="paper")
GA = pidjax.GA(population=12, generations=6)
REFINE = pidjax.Refine(steps=4)
SMALL = {"loop": LOOP, "search": (GA, REFINE)}
PLANT = pidjax.FOPDT(1.0, 1.0, 0.25)


def test_tune_result_is_the_evaluators_value_inside_the_box():
    """The reported value is the index pidjax.evaluate gives the reported gains
    (1e-9 relative: the optimiser, the report and this call evaluate them in
    batches of different sizes, whose round-off differs near 1e-12), never
    above the GA's; every other index, the step measures and margins are those
    of the same gains; the gains decode from a point inside the box; the
    trace's best never increases."""
    result = pidjax.tune(PLANT, "ITAE", **SMALL)
    assert result.status == "ok" and result.index == "ITAE"
    gains = np.array(result.gains)
    indices = pidjax.evaluate(gains, PLANT, loop=LOOP)
    np.testing.assert_allclose(result.value, float(indices.itae), rtol=1e-9)
    for name in pidjax.INDEX_NAMES:
        np.testing.assert_allclose(result.indices[name], float(getattr(indices, name)), rtol=1e-9)
    assert result.value <= result.ga_value
    np.testing.assert_allclose(result.improvement, 1 - result.value / result.ga_value, rtol=1e-12)
    step = pidjax.step_metrics(gains, PLANT, loop=pidjax.Loop(pidjax.DFR2()))
    np.testing.assert_allclose(result.step_metrics["overshoot_percent"], float(step.overshoot_percent), rtol=1e-9)
    margin = pidjax.margins(gains, PLANT, loop=pidjax.Loop(pidjax.DFR2()))
    np.testing.assert_allclose(result.margins["ms"], float(margin.ms), rtol=1e-9)
    kp, ti, td = gains[0], gains[0] / gains[1], gains[2] / gains[0]
    assert np.all(np.array([kp, ti, td]) >= np.array(result.lower) * (1 - 1e-12))
    assert np.all(np.array([kp, ti, td]) <= np.array(result.upper) * (1 + 1e-12))
    assert result.trace.best.shape == (GA.generations,)
    assert np.all(np.diff(result.trace.best) <= 0)
    np.testing.assert_allclose(result.trace.best[-1], result.ga_value, rtol=0)


def test_auto_box_is_the_ultimate_point_multiples():
    """GA(bounds="auto") in the log-time encoding: Kp in [0.01, 1] Ku, Ti in
    [0.05, 50] Tu, Td in [0.001, 1] Tu, Ku and Tu of the chosen delay model."""
    result = pidjax.tune(PLANT, "ISE", **SMALL)
    ku, tu = (float(v) for v in pidjax.ultimate(PLANT, delay_model=pidjax.DFR2()))
    np.testing.assert_allclose(result.lower, [0.01 * ku, 0.05 * tu, 0.001 * tu], rtol=1e-12)
    np.testing.assert_allclose(result.upper, [ku, 50 * tu, tu], rtol=1e-12)


def test_same_seed_same_result_other_seed_differs_and_no_recompile():
    """Bit for bit with one seed; another seed differs; neither a repeat nor
    a new delay of the same shapes (a rational delay model) compiles anything."""
    first = pidjax.tune(PLANT, "ISE", seed=3, **SMALL)
    with compilations() as count:
        again = pidjax.tune(PLANT, "ISE", seed=3, **SMALL)
        assert np.array_equal(first.gains, again.gains) and first.value == again.value
        assert not np.array_equal(pidjax.tune(PLANT, "ISE", seed=4, **SMALL).gains, first.gains)
        pidjax.tune(PLANT._replace(delay=0.6), "ISE", seed=3, **SMALL)
    assert count[0] == 0


def test_a_refinement_that_finds_nothing_lower_reports_the_gas_point():
    """A refinement that never moves (rate 0) evaluates the GA's best again,
    in a batch of its own: a round-off above the GA's value or below it.
    Never above: the result is at most the GA's value, its improvement never
    negative, and where it is the GA's value its gains are the GA's point
    (the evaluator gives them the GA's value, 1e-9)."""
    search = (GA, pidjax.Refine(optax.sgd(0.0), steps=2))
    table = pidjax.sweep([0.1], ["ITAE", "ISE"], 4, loop=LOOP, search=search)
    plant = PLANT._replace(delay=0.1)
    for result in table.results:
        assert result.value <= result.ga_value and result.improvement >= 0
        value = float(getattr(pidjax.evaluate(result.gains, plant, loop=LOOP), result.index.lower()))
        np.testing.assert_allclose(value, result.ga_value, rtol=1e-9)
        if result.value == result.ga_value:
            assert result.improvement == 0.0


def test_gains_are_a_read_only_array_that_unpacks():
    """Tuning.gains: float64 (3,), arithmetic as an array, unpacked as a
    triple, read-only, and the same array after a checkpoint's JSON."""
    from pidjax.scale.checkpoint import tuning_from_record, tuning_record

    trace = pidjax.GATrace(*(np.zeros(2) for _ in pidjax.GATrace._fields))
    result = pidjax.Tuning(
        gains=(2.0, 1.0, 0.5),
        index="ISE",
        value=1.0,
        ga_value=1.0,
        improvement=0.0,
        indices=None,
        step_metrics=None,
        margins=None,
        trace=trace,
    )
    assert result.gains.dtype == np.float64 and result.gains.shape == (3,)
    kp, ki, kd = result.gains
    assert (kp, ki, kd) == (2.0, 1.0, 0.5) and list(2 * result.gains) == [4.0, 2.0, 1.0]
    with pytest.raises(ValueError, match="read-only"):
        result.gains[0] = 3.0
    again = tuning_from_record(json.loads(json.dumps(tuning_record(result))))
    assert np.array_equal(again.gains, result.gains) and not again.gains.flags.writeable
    assert result.row()["kp"] == 2.0 and type(result.row()["kp"]) is float


def test_warm_start_members_enter_the_initial_population():
    """With one generation (the initial population only) and no refinement,
    the GA's value is at most that of the best classical controller
    (Ziegler-Nichols, IMC) placed in it."""
    settings = dict(SMALL, search=dataclasses.replace(GA, generations=1))
    result = pidjax.tune(PLANT, "IAE", **settings)
    starts = np.asarray(pidjax.warm_start(pidjax.FOPDT(1.0, 1.0, np.array([0.25])), pidjax.DFR2()))[0]
    values = np.asarray(pidjax.evaluate(starts, PLANT, loop=pidjax.Loop(pidjax.DFR2(), convention="paper")).iae)
    assert result.ga_value <= values.min() * (1 + 1e-9)
    zn = pidjax.rules.ziegler_nichols_closed_loop(PLANT, delay_model=pidjax.DFR2())
    np.testing.assert_allclose(starts[0], np.asarray(zn), rtol=1e-12)


def test_no_stable_candidate_is_reported_not_hidden():
    """A box of gains far above the ultimate gain holds no stable loop: no
    gains, the status says so, and the table row has empty gains."""
    ku = float(pidjax.ultimate(pidjax.FOPDT(1.0, 1.0, 1.0), delay_model=pidjax.DFR2())[0])
    box = [[20 * ku, 0.0, 0.0], [30 * ku, 1.0, 0.01]]
    result = pidjax.tune(
        pidjax.FOPDT(1.0, 1.0, 1.0),
        "ISE",
        loop=LOOP,
        search=dataclasses.replace(GA, encoding="gains", bounds=box),
    )
    assert result.gains is None and result.status == "no stable candidate"
    assert result.indices is None and result.ga_value == pidjax.UNSTABLE_PENALTY
    row = result.row()
    assert row["kp"] is None and row["status"] == "no stable candidate"
    # Not the penalty, which would read as a controller's value.
    assert row["value"] is None and row["ga_value"] is None and row["improvement_percent"] is None


def test_sweep_rows_match_independent_tunes_and_tables_round_trip():
    """Rows in delay, index, seed order; each equals tune of its cell alone
    (1e-9 relative: the runs are independent, only the batch differs); CSV,
    JSON and Markdown hold every row and column."""
    table = pidjax.sweep([0.1, 0.25], ["ise", "ITAE"], 2, **SMALL)
    cells = [(r["delay"], r["index"], r["seed"]) for r in table.rows]
    assert cells == [(d, n, s) for d in (0.1, 0.25) for n in ("ISE", "ITAE") for s in (0, 1)]
    alone = pidjax.tune(PLANT, "ITAE", seed=1, **SMALL)
    row = table.rows[7]
    np.testing.assert_allclose([row["kp"], row["ki"], row["kd"]], alone.gains, rtol=1e-9)
    np.testing.assert_allclose(row["value"], alone.value, rtol=1e-9)
    parsed = list(csv.DictReader(io.StringIO(table.to_csv())))
    assert len(parsed) == 8 and list(parsed[0]) == list(pidjax.SweepTable.columns)
    np.testing.assert_allclose(float(parsed[3]["itae"]), table.rows[3]["itae"], rtol=1e-15)
    loaded = json.loads(table.to_json())
    assert len(loaded) == 8 and loaded[6]["index"] == "ITAE"
    assert table.to_markdown().count("\n") == 10


def _ga(**changes):
    return {"search": (dataclasses.replace(GA, **changes), REFINE)}


# What tune itself checks (test id, its keywords, the message): a settings
# object checks its own fields when it is made (see test_settings.py); a box
# that is well formed may still be empty or reach below 0 in log-time.
BAD = [
    ("index", lambda: {"index": "IAEX"}, "index"),
    ("lower <= upper", lambda: _ga(bounds=[[1, 1, 1], [0, 2, 2]]), "lower <= upper"),
    ("log-time", lambda: _ga(bounds=[[0, 0.1, 0.1], [1, 1, 1]]), "log-time"),
    ("seed", lambda: {"seed": -1}, "seed"),
]


@pytest.mark.parametrize(("build", "message"), [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_raises_before_compiling(build, message):
    with compilations() as count, pytest.raises(ValueError, match=message):
        kwargs = build()
        settings = dict(SMALL, **{k: v for k, v in kwargs.items() if k != "index"})
        pidjax.tune(PLANT, kwargs.get("index", "ISE"), **settings)
    assert count[0] == 0


def test_bad_plants_and_sweep_arguments():
    with pytest.raises(ValueError, match="one plant"):
        pidjax.tune(pidjax.FOPDT(1.0, 1.0, jnp.array([0.1, 0.2])), **SMALL)
    with pytest.raises(ValueError, match="positive"):
        pidjax.tune(pidjax.FOPDT(1.0, 1.0, 0.0), **SMALL)
    with pytest.raises(ValueError, match="delays"):
        pidjax.sweep([0.1, -0.2], **SMALL)
    with pytest.raises(ValueError, match="seeds"):
        pidjax.sweep([0.1], seeds=0, **SMALL)
    with pytest.raises(ValueError, match="index"):
        pidjax.sweep([0.1], ["ISE", "XYZ"], **SMALL)
    with pytest.raises(ValueError, match=r"\(2, 2, 3\), one per delay"):
        pidjax.sweep([0.1, 0.25], **{**SMALL, **_ga(encoding="gains", bounds=np.ones((3, 2, 3)))})


def test_tune_with_the_exact_dead_time():
    """The default model, a true dead time: the value is the evaluator's ISE of
    the gains (1e-9 relative, see above), the refinement's gradient goes through the
    exact kernel, and a repeat with the same delay compiles nothing."""
    plant = pidjax.FOPDT(1.0, 1.0, 0.1)
    settings = {k: v for k, v in SMALL.items() if k != "loop"}
    result = pidjax.tune(plant, "ISE", **settings)
    np.testing.assert_allclose(result.value, float(pidjax.evaluate(np.array(result.gains), plant).ise), rtol=1e-9)
    assert result.value <= result.ga_value
    with compilations() as count:
        assert np.array_equal(pidjax.tune(plant, "ISE", **settings).gains, result.gains)
    assert count[0] == 0
