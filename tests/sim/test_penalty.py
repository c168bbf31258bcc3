"""Unstable, diverging and absurd loops give finite, documented values."""

import numpy as np
import pytest

import pidjax


def absurd_gains(rng, count):
    """Magnitudes log-uniform over twelve decades, random signs, some zeros."""
    magnitude = 10.0 ** rng.uniform(-6, 6, size=(count, 3))
    sign = rng.choice([-1.0, 1.0], size=(count, 3))
    gains = magnitude * sign
    gains[rng.uniform(size=(count, 3)) < 0.1] = 0.0
    return gains


@pytest.mark.parametrize(
    "model,plant",
    [
        pytest.param(pidjax.Exact(), pidjax.FOPDT(1.0, 1.0, 0.1), id="exact-fopdt"),
        pytest.param(pidjax.DFR2(), pidjax.FOPDT(1.0, 1.0, 0.1), marks=pytest.mark.slow, id="dfr2-fopdt"),
        pytest.param(pidjax.Pade(), pidjax.SOPDT(2.0, 1.0, 0.3, 0.2), id="pade-sopdt"),
        pytest.param(pidjax.Exact(), pidjax.IPDT(0.5, 0.3), id="exact-ipdt"),
    ],
)
def test_thousands_of_absurd_gains_stay_finite(model, plant):
    rng = np.random.default_rng(11)
    gains = absurd_gains(rng, 3000)
    indices = pidjax.evaluate(gains, plant, loop=pidjax.Loop(model))
    for name in pidjax.INDEX_NAMES:
        values = np.asarray(getattr(indices, name))
        assert np.all(np.isfinite(values)), name
        assert np.all(values >= 0) and np.all(values <= pidjax.UNSTABLE_PENALTY)
        assert np.all(values[~np.asarray(indices.stable)] == pidjax.UNSTABLE_PENALTY)
    assert 0 < np.mean(indices.stable) < 1
    trajectory = pidjax.simulate(gains[:500], plant, loop=pidjax.Loop(model))
    for field in ("output", "control", "error"):
        assert np.all(np.isfinite(np.asarray(getattr(trajectory, field)))), field
    metrics = pidjax.step_metrics(gains[:500], plant, loop=pidjax.Loop(model))
    for field, values in metrics._asdict().items():
        assert not np.any(np.isnan(np.asarray(values, float))), field
    margins = pidjax.margins(gains[:500], plant, loop=pidjax.Loop(model))
    for field, values in margins._asdict().items():
        assert not np.any(np.isnan(np.asarray(values, float))), field


def test_limited_actuator_with_absurd_gains():
    rng = np.random.default_rng(5)
    options = pidjax.PIDOptions(output_limits=(-2.0, 2.0))
    indices = pidjax.evaluate(absurd_gains(rng, 1000), pidjax.FOPDT(1.0, 1.0, 0.1), loop=pidjax.Loop(options=options))
    assert np.all(np.isfinite(np.asarray(indices.ise)))


def test_marginal_and_unstable_simple_loops():
    plant = pidjax.FOPDT(1.0, 1.0, 0.1)
    ku, _ = pidjax.ultimate(plant)
    result = pidjax.evaluate(np.array([[0.9 * float(ku), 0.0, 0.0], [1.1 * float(ku), 0.0, 0.0]]), plant)
    assert list(np.asarray(result.stable)) == [True, False]
    assert float(result.itae[1]) == pidjax.UNSTABLE_PENALTY


@pytest.mark.parametrize("convention", ["integral", "sampled", "paper"])
def test_indices_never_below_zero(convention):
    """Huge gains on a delay-free integrator: the error vanishes after the
    first samples, and the sums' round-off once left ISE, MSE and ITSE at
    -1e-13 (found by the heavy hypothesis profile); every index is >= 0."""
    gains = np.array([[5.40845585e07, 2.14659123e07, 3.55372709e07], [1.34587542e08, 7.81311401e07, 2.64455630e07]])
    indices = pidjax.evaluate(
        gains, pidjax.IPDT(1.0, 0.0), loop=pidjax.Loop(pidjax.DFR2(), convention=convention, dt=0.01, horizon=5.0)
    )
    assert np.all(np.asarray(indices.stable))
    for name in pidjax.INDEX_NAMES:
        assert np.all(np.asarray(getattr(indices, name)) >= 0), name
