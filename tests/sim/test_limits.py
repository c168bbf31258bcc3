"""Actuator limits: the sampled-data PID with anti-windup."""

import numpy as np
import pytest

import pidjax

PLANT = pidjax.FOPDT(1.0, 1.0, 0.2)
GAINS = np.array([3.0, 4.0, 0.2])


def test_wide_limits_converge_to_the_continuous_loop():
    """Limits never reached: as the internal step shrinks, the digital PID's
    indices approach the continuous loop's (first order in the step)."""
    options = pidjax.PIDOptions(filter_time=0.02, output_limits=(-1e9, 1e9))
    linear = pidjax.evaluate(GAINS, PLANT, loop=pidjax.Loop(options=pidjax.PIDOptions(filter_time=0.02), substeps=40))
    errors = []
    for substeps in (10, 20, 40):
        digital = pidjax.evaluate(GAINS, PLANT, loop=pidjax.Loop(options=options, substeps=substeps))
        errors.append(abs(float(digital.itae) / float(linear.itae) - 1))
    assert errors[2] < errors[1] < errors[0]
    assert errors[2] < 5e-3


@pytest.mark.parametrize("antiwindup", ["clamping", "back-calculation"])
def test_control_stays_within_limits(antiwindup):
    options = pidjax.PIDOptions(output_limits=(-1.5, 1.5), antiwindup=antiwindup)
    trajectory = pidjax.simulate(GAINS, PLANT, loop=pidjax.Loop(options=options))
    u = np.asarray(trajectory.control)
    assert u.max() <= 1.5 + 1e-12 and u.min() >= -1.5 - 1e-12
    assert u.max() == pytest.approx(1.5)
    assert abs(float(trajectory.output[-1]) - 1.0) < 1e-3


def test_anti_windup_reduces_overshoot():
    """Back-calculation with a very long tracking time is no anti-windup at all."""
    strong = np.array([2.0, 6.0, 0.0])

    def overshoot(antiwindup, tracking_time=None):
        options = pidjax.PIDOptions(output_limits=(-1.2, 1.2), antiwindup=antiwindup, tracking_time=tracking_time)
        return float(pidjax.step_metrics(strong, PLANT, loop=pidjax.Loop(options=options)).overshoot_percent)

    none = overshoot("back-calculation", 1e9)
    assert overshoot("clamping") < 0.7 * none
    assert overshoot("back-calculation") < 0.7 * none


@pytest.mark.parametrize("model", [pidjax.DFR2(), pidjax.Pade()], ids=["dfr2", "pade"])
def test_limits_with_rational_delay(model):
    options = pidjax.PIDOptions(filter_time=0.02, output_limits=(-1e9, 1e9))
    digital = pidjax.evaluate(GAINS, PLANT, loop=pidjax.Loop(model, options=options, substeps=40))
    linear = pidjax.evaluate(GAINS, PLANT, loop=pidjax.Loop(model, options=pidjax.PIDOptions(filter_time=0.02)))
    assert float(digital.itae) == pytest.approx(float(linear.itae), rel=5e-3)
