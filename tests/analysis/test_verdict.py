"""The rational stability verdict against the roots of the closed-loop polynomial."""

import jax.numpy as jnp
import numpy as np
import pytest
from loops import closed_loop, delay_polynomials, exact_loop, plant_of, plant_polynomials, scipy_step

import pidjax
from pidjax.internal import delay_model_of, sincos

# Loops whose rightmost root lies this close to the imaginary axis are left
# out: there the verdict's documented resolution, not its correctness, decides.
CLEAR = 1e-6

CASES = [
    ("dfr2", 4, "fopdt", 0.1),
    ("pade", 3, "sopdt", 0.5),
    ("pade", 6, "fopdt", 1.0),
    ("dfr2", 4, "ipdt", 0.3),
]


def rightmost_root(gains, kind, model, order, delay):
    """Largest real part of the closed-loop poles, the integrator cancelled when Ki = 0."""
    _, den = closed_loop(gains, plant_polynomials(kind), delay_polynomials(model, delay, order))
    if gains[1] == 0:
        den, remainder = np.polydiv(den, [1.0, 0.0])
        assert np.allclose(remainder, 0.0)
    return np.max(np.roots(den).real)


@pytest.mark.parametrize(("model", "order", "kind", "delay"), CASES)
def test_verdict_matches_polynomial_roots(model, order, kind, delay):
    rng = np.random.default_rng(order + len(kind))
    gains = np.exp(rng.uniform(np.log(1e-2), np.log(1e2), size=(400, 3)))
    gains[::7, 1] = 0.0  # P and PD controllers: an integrator cut off from the loop
    gains[::11, 2] = 0.0
    plant = plant_of(kind, delay)
    rightmost = np.array([rightmost_root(g, kind, model, order, delay) for g in gains])
    clear = np.abs(rightmost) > CLEAR
    expected = rightmost < 0
    delay_model = delay_model_of(model, order)
    verdict = np.asarray(pidjax.is_stable(gains, plant, loop=pidjax.Loop(delay_model)))
    indices = pidjax.evaluate(gains, plant, loop=pidjax.Loop(delay_model))
    assert clear.mean() > 0.95
    assert 0.1 < expected[clear].mean() < 0.9
    np.testing.assert_array_equal(verdict[clear], expected[clear])
    np.testing.assert_array_equal(np.asarray(indices.stable)[clear], expected[clear])


@pytest.mark.parametrize("gains", [(0.8, 0.0, 0.0), (0.8, 0.0, 0.05)])
def test_p_and_pd_controllers_are_simulated_not_penalised(gains):
    delay = 0.1
    expected = scipy_step(*closed_loop(gains, plant_polynomials("fopdt"), delay_polynomials("dfr2", delay)))
    output = np.asarray(pidjax.simulate(gains, pidjax.FOPDT(1.0, 1.0, delay), loop=pidjax.Loop(pidjax.DFR2())).output)
    # The same 1e-6 relative agreement as every other rational loop.
    np.testing.assert_allclose(output, expected, rtol=1e-6, atol=1e-9)
    assert bool(pidjax.is_stable(gains, pidjax.FOPDT(1.0, 1.0, delay), loop=pidjax.Loop(pidjax.DFR2())))


# The dense grid of the independent winding count: fine enough that the delay
# turns F by well under pi between neighbours up to its top frequency.
WINDING_POINTS = 200_000
# F this close to the origin somewhere on the grid: a loop at the stability
# boundary, where the count depends on resolution rather than correctness.
NEAR_BOUNDARY = 1e-3


def right_half_plane_zeros(gains, delay):
    """Zeros of F = 1 + C G e^{-sL} in the right half plane (FOPDT, K = T = 1)
    from the unwrapped phase of F on a dense grid, not from axis crossings.

    On the Nyquist contour, indented to the right around the controller's
    integrator (m = 1 when Ki > 0), the argument of F changes by 2 dArg - m pi,
    dArg its change from omega = 0+ to infinity, and this equals -2 pi Z.
    Returns None for a loop too close to the boundary to call.
    """
    f = 1.0 + exact_loop(gains, delay, np.geomspace(1e-7, 1e4 / delay, WINDING_POINTS))
    if np.min(np.abs(f)) < NEAR_BOUNDARY:
        return None
    phase = np.unwrap(np.angle(f))
    m = int(gains[1] != 0)
    return round(m / 2 - (phase[-1] - phase[0]) / np.pi)


@pytest.mark.parametrize("delay", [0.05, 0.3, 1.0])
def test_exact_verdict_matches_dense_winding(delay):
    rng = np.random.default_rng(int(delay * 100))
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    # Around the Ziegler-Nichols gains, which sit near the boundary at every delay.
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant))
    gains = zn * np.exp(rng.uniform(np.log(0.1), np.log(4.0), size=(150, 3)))
    gains[::7, 1] = 0.0
    # An ideal derivative's echoes make the loop neutral at Kd K / T = 1; kept
    # below 0.5 so that F stays near 1 at the top of the grid.
    gains[:, 2] = np.minimum(gains[:, 2], 0.5 * rng.uniform(size=150))
    zeros = [right_half_plane_zeros(g, delay) for g in gains]
    clear = np.array([z is not None for z in zeros])
    expected = np.array([z == 0 for z in zeros])
    # is_stable counts on the margins' fine grid, evaluate on its own coarse one.
    verdict = np.asarray(pidjax.is_stable(gains, plant))
    simulated = np.asarray(pidjax.evaluate(gains, plant).stable)
    assert clear.mean() > 0.95
    assert 0.1 < expected[clear].mean() < 0.9
    np.testing.assert_array_equal(verdict[clear], expected[clear])
    np.testing.assert_array_equal(simulated[clear], expected[clear])


@pytest.mark.parametrize("top", [1.0, 1e2, 1e4, 1.6e6])
def test_sincos_matches_numpy(top):
    """The verdict's shared-reduction cosine and sine agree with numpy's to a
    few units of the last place (1e-15 absolute), over the delay phases the
    Nyquist grid reaches (below 6e5 rad) and beyond."""
    x = np.random.default_rng(7).uniform(-top, top, 100_000)
    cos, sin = sincos(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(cos), np.cos(x), rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(sin), np.sin(x), rtol=0, atol=1e-15)
