"""The heavy matrix (``python -m pytest -m slow``): every paper delay against
the references with many random stabilising controllers and every Pade order."""

import numpy as np
import pytest
from conftest import PAPER_DELAYS
from indices import integral_indices
from loops import ATOL, RTOL, closed_loop, delay_polynomials, plant_polynomials, scipy_step
from reference import INDEX_RTOL, dead_time_reference, reference_nodes

import pidjax

pytestmark = pytest.mark.slow


# The default step's 0.5 % holds for loops with at least this phase margin
# (degrees). Nearer the stability boundary a loop rings through the whole
# horizon and every discretisation's phase error accumulates over its cycles:
# below 5 degrees the error at L = 0.01 reaches about 2 %, and it grows without
# bound as the margin vanishes, like the indices themselves.
MIN_PHASE_MARGIN = 5.0


@pytest.mark.parametrize("delay", PAPER_DELAYS)
def test_many_random_controllers_against_dead_time_reference(delay):
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant))
    gains = zn * np.random.default_rng(1).uniform(0.2, 1.0, size=(40, 3))
    ours = pidjax.evaluate(gains, plant)
    keep = np.asarray(ours.stable) & (np.asarray(pidjax.margins(gains, plant).phase_margin) >= MIN_PHASE_MARGIN)
    assert keep.sum() >= 30
    y = dead_time_reference(gains[keep], 1.0, 1.0, delay, 0.01, 1501, reference_nodes(delay))
    expected = integral_indices(1.0 - y, 0.01)
    for name in pidjax.INDEX_NAMES:
        np.testing.assert_allclose(np.asarray(getattr(ours, name))[keep], expected[name], rtol=INDEX_RTOL)


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5, 6])
@pytest.mark.parametrize("delay", PAPER_DELAYS)
def test_every_pade_order_at_every_delay(order, delay):
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    gains = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant, delay_model=pidjax.Pade(order)))
    y = np.asarray(pidjax.simulate(gains, plant, loop=pidjax.Loop(pidjax.Pade(order))).output)
    reference = scipy_step(*closed_loop(gains, plant_polynomials("fopdt"), delay_polynomials("pade", delay, order)))
    np.testing.assert_allclose(y, reference, rtol=RTOL, atol=ATOL)
