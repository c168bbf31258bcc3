"""Step measures against python-control's step_info on the same samples."""

import control
import numpy as np
import pytest

import pidjax


@pytest.mark.parametrize("model", [pidjax.DFR2(), pidjax.Exact()], ids=["dfr2", "exact"])
def test_step_info_agrees(model):
    rng = np.random.default_rng(3)
    plant = pidjax.FOPDT(1.0, 1.0, 0.25)
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant, delay_model=pidjax.DFR2()))
    gains = zn * rng.uniform(0.3, 1.0, size=(6, 3))
    trajectory = pidjax.simulate(gains, plant, loop=pidjax.Loop(model))
    ours = pidjax.step_metrics(gains, plant, loop=pidjax.Loop(model))
    ours_10_90 = pidjax.step_metrics(gains, plant, loop=pidjax.Loop(model), rise_limits=(0.1, 0.9), settling_band=0.02)
    t = np.asarray(trajectory.time)
    for i, y in enumerate(np.asarray(trajectory.output)):
        info = control.step_info(y, t, yfinal=1.0, SettlingTimeThreshold=0.05, RiseTimeLimits=(0.0, 0.95))
        info_2 = control.step_info(y, t, yfinal=1.0, SettlingTimeThreshold=0.02, RiseTimeLimits=(0.1, 0.9))
        assert float(ours.rise_time[i]) == pytest.approx(info["RiseTime"], abs=1e-12)
        assert float(ours.settling_time[i]) == pytest.approx(info["SettlingTime"], abs=1e-12)
        assert float(ours.overshoot_percent[i]) == pytest.approx(info["Overshoot"], rel=1e-12, abs=1e-12)
        assert float(ours.peak_time[i]) == pytest.approx(info["PeakTime"], abs=1e-12)
        assert float(ours.peak_value[i]) == pytest.approx(info["Peak"], rel=1e-12)
        assert float(ours_10_90.rise_time[i]) == pytest.approx(info_2["RiseTime"], abs=1e-12)
        assert float(ours.rise_time_10_90[i]) == pytest.approx(info_2["RiseTime"], abs=1e-12)
        assert float(ours_10_90.settling_time[i]) == pytest.approx(info_2["SettlingTime"], abs=1e-12)
    assert np.all(np.asarray(ours.steady_state_error) == 0.0)


def test_final_value_without_integral_action():
    """P control of K/(Ts+1): y_final = K Kp / (1 + K Kp), checked against the response."""
    plant = pidjax.FOPDT(2.0, 1.0, 0.1)
    gains = np.array([0.8, 0.0, 0.0])
    metrics = pidjax.step_metrics(gains, plant, loop=pidjax.Loop(horizon=30.0))
    expected = 2.0 * 0.8 / (1 + 2.0 * 0.8)
    assert float(metrics.final_value) == pytest.approx(expected, rel=1e-12)
    y = pidjax.simulate(gains, plant, loop=pidjax.Loop(horizon=30.0)).output
    assert float(y[-1]) == pytest.approx(expected, rel=1e-9)
    assert float(metrics.steady_state_error) == pytest.approx(1 - expected, rel=1e-12)


def test_never_rises_or_settles_is_reported():
    plant = pidjax.FOPDT(1.0, 50.0, 0.1)
    slow = pidjax.step_metrics(np.array([0.05, 0.001, 0.0]), plant)
    assert not bool(slow.has_risen) and not bool(slow.has_settled)
    assert float(slow.rise_time) == pytest.approx(15.0)
    assert float(slow.settling_time) == pytest.approx(15.0)


def test_step_measures_from_response_function():
    t = np.linspace(0, 1, 101)
    y = 1 - np.exp(-5 * t)
    m = pidjax.step_metrics_from_response(t, y, 1.0)
    info = control.step_info(y, t, yfinal=1.0, SettlingTimeThreshold=0.05, RiseTimeLimits=(0.0, 0.95))
    assert float(m.rise_time) == pytest.approx(info["RiseTime"])
    assert float(m.settling_time) == pytest.approx(info["SettlingTime"])
    assert float(m.overshoot_percent) == 0.0
