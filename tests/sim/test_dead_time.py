"""True dead time: convergence in the internal step and agreement with an
independent output-form integration (tests/reference.py)."""

import math

import numpy as np
import pytest
from conftest import PAPER_DELAYS
from indices import integral_indices
from loops import DT, N
from reference import INDEX_RTOL, dead_time_reference, reference_nodes

import pidjax


def test_paper_delays_are_whole_reference_steps():
    for delay in PAPER_DELAYS:
        h = DT / reference_nodes(delay)
        assert abs(round(delay / h) * h - delay) < 1e-12


@pytest.mark.parametrize("delay", PAPER_DELAYS)
def test_indices_agree_with_reference(delay):
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant))
    rng = np.random.default_rng(int(1000 * delay))
    gains = np.concatenate([zn[None], zn * rng.uniform(0.4, 1.0, size=(3, 3))])
    # The trapezoid of the samples (the reference's samples); the integrals
    # of the continuous error are tested in test_integrals.py.
    ours = pidjax.evaluate(gains, plant, loop=pidjax.Loop(convention="sampled"))
    assert bool(np.all(ours.stable))
    y = dead_time_reference(gains, 1.0, 1.0, delay, DT, N, reference_nodes(delay))
    expected = integral_indices(1.0 - y, DT)
    for name in pidjax.INDEX_NAMES:
        np.testing.assert_allclose(np.asarray(getattr(ours, name)), expected[name], rtol=INDEX_RTOL, err_msg=name)


@pytest.mark.parametrize(
    "delay", [pytest.param(0.01, marks=pytest.mark.slow), 0.1, pytest.param(0.5, marks=pytest.mark.slow)]
)
def test_second_order_convergence(delay):
    """Halving the internal step quarters the error against the reference."""
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    gains = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant))
    reference = dead_time_reference(gains[None], 1.0, 1.0, delay, DT, N, 2 * reference_nodes(delay))[0]
    base = max(1, math.ceil(10 * DT / delay))
    errors = []
    for factor in (1, 2, 4):
        y = np.asarray(pidjax.simulate(gains, plant, loop=pidjax.Loop(substeps=base * factor)).output)
        errors.append(np.max(np.abs(y - reference)))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all(ratios > 3.0), ratios


@pytest.mark.parametrize("delay", [0.0437, 0.337])
def test_fractional_delay_converges(delay):
    """A delay that is no whole number of internal steps: the jumps of an ideal
    derivative fall inside a step, and the default step, made finer for that,
    is within the 0.5 % requirement of the converged value."""
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    gains = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant))
    default = pidjax.evaluate(gains, plant, loop=pidjax.Loop(convention="sampled"))
    converged = pidjax.evaluate(gains, plant, loop=pidjax.Loop(convention="sampled", substeps=128))
    for name in pidjax.INDEX_NAMES:
        np.testing.assert_allclose(float(getattr(default, name)), float(getattr(converged, name)), rtol=INDEX_RTOL)


def test_exact_and_rational_differ_at_the_start():
    """A true dead time keeps y = 0 until t = L; the DFR series jumps at once."""
    plant = pidjax.FOPDT(1.0, 1.0, 0.1)
    gains = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant))
    exact = np.asarray(pidjax.simulate(gains, plant).output)
    dfr = np.asarray(pidjax.simulate(gains, plant, loop=pidjax.Loop(pidjax.DFR2())).output)
    assert np.all(exact[:10] == 0.0)
    assert dfr[0] > 0.3


def test_ideal_derivative_echo_limit():
    """With an ideal derivative, Kd K / T >= 1 makes the true-delay loop unstable."""
    plant = pidjax.FOPDT(1.0, 1.0, 0.1)
    result = pidjax.evaluate(np.array([[1.0, 0.5, 0.9], [1.0, 0.5, 1.1]]), plant)
    assert list(np.asarray(result.stable)) == [True, False]
    assert float(result.ise[1]) == pidjax.UNSTABLE_PENALTY


def test_mixed_zero_and_positive_delays():
    plant = pidjax.FOPDT(1.0, 1.0, np.array([0.0, 0.1]))
    gains = np.array([2.0, 1.0, 0.1])
    both = pidjax.evaluate(gains, plant)
    alone = [pidjax.evaluate(gains, pidjax.FOPDT(1.0, 1.0, d)).ise for d in (0.0, 0.1)]
    np.testing.assert_allclose(np.asarray(both.ise), np.asarray(alone).ravel(), rtol=1e-12)
