"""The paper's Table 2, Ziegler-Nichols column, recomputed in paper mode."""

import numpy as np
import pytest

import pidjax

# The reproduction's target: every cell within 2 % of the paper's (the
# recomputation is within 1.5 %, docs/study/paper.md).
TOLERANCE = 0.02


@pytest.fixture(scope="module")
def zn_indices():
    plant = pidjax.FOPDT(1.0, 1.0, np.asarray(pidjax.paper.DELAYS))
    gains = pidjax.rules.ziegler_nichols_closed_loop(plant, delay_model=pidjax.DFR2())
    return pidjax.evaluate(gains, plant, loop=pidjax.paper.LOOP)


def test_every_cell_within_two_percent(zn_indices):
    published = pidjax.paper.table2("ziegler_nichols")
    for i, delay in enumerate(pidjax.paper.DELAYS):
        for column in pidjax.paper.INDEX_COLUMNS:
            ours = float(getattr(zn_indices, column.lower())[i])
            theirs = published[delay][column]
            assert abs(ours / theirs - 1) <= TOLERANCE, (delay, column, ours, theirs)


def test_paper_stability_margin_average():
    """SM = Kp x GM of the ZN controllers averages within 2 % of the paper's
    36.25 (docs/study/paper.md, Table 1)."""
    plant = pidjax.FOPDT(1.0, 1.0, np.asarray(pidjax.paper.DELAYS))
    gains = pidjax.rules.ziegler_nichols_closed_loop(plant, delay_model=pidjax.DFR2())
    sm = np.asarray(pidjax.margins(gains, plant, loop=pidjax.Loop(pidjax.DFR2())).critical_kp)
    assert abs(sm.mean() - pidjax.paper.table1()["stability_margin"]["ziegler_nichols"]) / 36.25 < 0.02


def test_conventions_relate_by_dt():
    plant = pidjax.FOPDT(1.0, 1.0, 0.1)
    gains = np.array([9.0, 45.0, 0.45])
    paper = pidjax.evaluate(gains, plant, loop=pidjax.Loop(pidjax.DFR2(), convention="paper"))
    sampled = pidjax.evaluate(gains, plant, loop=pidjax.Loop(pidjax.DFR2(), convention="sampled"))
    y = np.asarray(pidjax.simulate(gains, plant, loop=pidjax.Loop(pidjax.DFR2())).output)
    e = 1 - y
    t = np.arange(e.size) * 0.01
    np.testing.assert_allclose(float(paper.ise), np.sum(e**2), rtol=1e-12)
    np.testing.assert_allclose(float(paper.mse), np.sum(e**2) / e.size, rtol=1e-12)
    np.testing.assert_allclose(float(sampled.itae), np.trapezoid(t * np.abs(e), t), rtol=1e-12)
    np.testing.assert_allclose(float(sampled.mse), np.trapezoid(e**2, t) / 15.0, rtol=1e-12)
