"""Index gradients through the simulator against finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pidjax
from pidjax import paper

GAINS = np.array([[5.0, 6.0, 0.3], [1.0, 0.8, 0.4]])
PLANT = pidjax.FOPDT(1.0, 1.0, np.array([0.1, 1.0]))
UNALIGNED = pidjax.FOPDT(1.0, 1.0, np.array([0.0997, 0.9973]))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("loop", "plant_of_test"),
    [
        (paper.LOOP, PLANT),
        (pidjax.Loop(), PLANT),
        # Delays that no substeps near the default align: each integrated on
        # its own grid, the horizon's last step cut short (see _delay_grid).
        (pidjax.Loop(), UNALIGNED),
    ],
    ids=["paper", "exact", "exact-own-grid"],
)
@pytest.mark.parametrize("index", pidjax.INDEX_NAMES)
def test_index_gradients_match_central_differences(loop, plant_of_test, index):
    """d index / d gains through the simulator against central differences
    (step 1e-6 of each gain's size), within 1e-4 of the largest component
    (the absolute-error indices have kinks where a sample's error changes
    sign), at two stable controllers; and finite at a high-gain one, where
    the paper's ITAE (a plain sum, 100 times the integral) once overflowed
    the exponential's derivative."""

    def value(gains):
        return getattr(pidjax.evaluate(gains, plant_of_test, loop=loop), index)

    gradient = np.asarray(jax.grad(lambda g: jnp.sum(value(g)))(jnp.asarray(GAINS)))
    assert np.all(np.isfinite(gradient))
    steps = 1e-6 * np.abs(GAINS)
    numeric = np.zeros_like(GAINS)
    for k in range(3):
        shift = np.zeros_like(GAINS)
        shift[:, k] = steps[:, k]
        numeric[:, k] = (np.asarray(value(GAINS + shift)) - np.asarray(value(GAINS - shift))) / (2 * steps[:, k])
    scale = np.max(np.abs(numeric), axis=1, keepdims=True)
    np.testing.assert_allclose(gradient / scale, numeric / scale, atol=1e-4)
    high = jnp.array([[116.9, 4759.9, 0.437]])
    plant = pidjax.FOPDT(1.0, 1.0, 0.01)
    steep = jax.grad(lambda g: jnp.sum(getattr(pidjax.evaluate(g, plant, loop=loop), index)))(high)
    assert np.all(np.isfinite(np.asarray(steep)))
