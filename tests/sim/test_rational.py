"""Rational delay models: the sampled response is the continuous one (scipy.signal)."""

import numpy as np
import pytest
from conftest import PAPER_DELAYS
from loops import ATOL, RTOL, closed_loop, delay_polynomials, plant_of, plant_polynomials, scipy_step

import pidjax
from pidjax.internal import delay_model_of


def stabilising_gains(plant, model, order, rng, count):
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant, delay_model=delay_model_of(model, order)))
    gains = zn * rng.uniform(0.4, 1.0, size=(count, 3))
    return np.concatenate([zn[None], gains])


@pytest.mark.parametrize("delay", PAPER_DELAYS)
def test_dfr2_matches_scipy_at_every_sample(delay):
    rng = np.random.default_rng(int(delay * 1000))
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    gains = stabilising_gains(plant, "dfr2", 4, rng, 3)
    response = pidjax.simulate(gains, plant, loop=pidjax.Loop(pidjax.DFR2()))
    for g, y in zip(gains, np.asarray(response.output), strict=True):
        reference = scipy_step(*closed_loop(g, plant_polynomials("fopdt"), delay_polynomials("dfr2", delay)))
        np.testing.assert_allclose(y, reference, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5, 6])
@pytest.mark.parametrize("delay", [0.1, 0.5])
def test_pade_matches_scipy(order, delay):
    rng = np.random.default_rng(order)
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    gains = stabilising_gains(plant, "pade", order, rng, 2)
    response = pidjax.simulate(gains, plant, loop=pidjax.Loop(pidjax.Pade(order)))
    assert bool(np.all(response.stable))
    for g, y in zip(gains, np.asarray(response.output), strict=True):
        reference = scipy_step(*closed_loop(g, plant_polynomials("fopdt"), delay_polynomials("pade", delay, order)))
        np.testing.assert_allclose(y, reference, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("kind", ["sopdt", "ipdt"])
@pytest.mark.parametrize("model,order", [("dfr2", 4), ("pade", 3)])
def test_other_plants_match_scipy(kind, model, order):
    plant = plant_of(kind, 0.2)
    gains = np.array([[1.2, 0.4, 0.3], [0.8, 0.2, 0.1]])
    response = pidjax.simulate(gains, plant, loop=pidjax.Loop(delay_model_of(model, order)))
    for g, y in zip(gains, np.asarray(response.output), strict=True):
        reference = scipy_step(
            *closed_loop(g, plant_polynomials(kind, 1.0, 1.0, 0.5), delay_polynomials(model, 0.2, order))
        )
        np.testing.assert_allclose(y, reference, rtol=RTOL, atol=ATOL)


def test_filter_and_setpoint_weights_match_scipy():
    plant = pidjax.FOPDT(2.0, 1.5, 0.3)
    options = pidjax.PIDOptions(filter_time=0.05, setpoint_weight=0.7, derivative_setpoint_weight=0.3)
    gains = np.array([[1.1, 0.9, 0.25]])
    y = np.asarray(pidjax.simulate(gains, plant, loop=pidjax.Loop(pidjax.DFR2(), options=options)).output[0])
    reference = scipy_step(
        *closed_loop(gains[0], plant_polynomials("fopdt", 2.0, 1.5), delay_polynomials("dfr2", 0.3), 0.05, 0.7, 0.3)
    )
    np.testing.assert_allclose(y, reference, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("model", [pidjax.Exact(), pidjax.DFR2(), pidjax.Pade()], ids=["exact", "dfr2", "pade"])
def test_zero_delay_is_the_delay_free_loop(model):
    plant = pidjax.FOPDT(1.0, 1.0, 0.0)
    gains = np.array([[3.0, 2.0, 0.2]])
    y = np.asarray(pidjax.simulate(gains, plant, loop=pidjax.Loop(model)).output[0])
    reference = scipy_step(*closed_loop(gains[0], plant_polynomials("fopdt"), (np.array([1.0]), np.array([1.0]))))
    np.testing.assert_allclose(y, reference, rtol=RTOL, atol=ATOL)


def test_dfr2_jumps_to_kd_over_one_plus_kd():
    """With the biproper DFR series, y(0+) = Kd / (1 + Kd) (K = T = 1; see
    docs/study/beyond.md)."""
    kd = 0.47
    y0 = pidjax.simulate(
        np.array([5.0, 20.0, kd]), pidjax.FOPDT(1.0, 1.0, 0.1), loop=pidjax.Loop(pidjax.DFR2())
    ).output[0]
    np.testing.assert_allclose(float(y0), kd / (1 + kd), rtol=1e-12)


@pytest.mark.parametrize("model,order", [("dfr2", 4), ("pade", 2), ("pade", 5)])
def test_stability_verdict_matches_closed_loop_poles(model, order):
    rng = np.random.default_rng(7)
    delay = 0.2
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    delay_model = delay_model_of(model, order)
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant, delay_model=delay_model))
    gains = zn * rng.uniform(0.0, 2.5, size=(300, 3))
    verdict = np.asarray(pidjax.evaluate(gains, plant, loop=pidjax.Loop(delay_model)).stable)
    for g, stable in zip(gains, verdict, strict=True):
        _, den = closed_loop(g, plant_polynomials("fopdt"), delay_polynomials(model, delay, order))
        assert stable == bool(np.all(np.roots(den).real < 0)), g
    assert 0.2 < verdict.mean() < 0.9
