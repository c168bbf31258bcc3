"""Margins against python-control (rational loops) and against their meaning
(true dead time): scaling the gains by GM, or adding DM of delay, reaches the
stability boundary."""

import control
import numpy as np
import pytest
import scipy.optimize
from loops import _loop_polynomials, delay_polynomials, exact_loop, open_loop, plant_polynomials

import pidjax
from pidjax.internal import delay_model_of

RTOL = 1e-5


@pytest.mark.parametrize("model,order", [("dfr2", 4), ("pade", 3), ("pade", 6)])
def test_rational_margins_match_python_control(model, order):
    rng = np.random.default_rng(order)
    delay = 0.3
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    delay_model = delay_model_of(model, order)
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant, delay_model=delay_model))
    gains = zn * rng.uniform(0.3, 1.0, size=(5, 3))
    ours = pidjax.margins(gains, plant, loop=pidjax.Loop(delay_model))
    assert bool(np.all(ours.stable))
    for i, g in enumerate(gains):
        loop = open_loop(g, plant_polynomials("fopdt"), delay_polynomials(model, delay, order))
        gm, pm, sm, wpc, wgc, _ = control.stability_margins(loop)
        assert float(ours.gain_margin[i]) == pytest.approx(gm, rel=RTOL)
        assert float(ours.phase_margin[i]) == pytest.approx(pm, rel=RTOL)
        # python-control reports the nearest local approach to -1; the supremum
        # of |S| may instead be the limit at infinite frequency.
        num, den = np.asarray(loop.num[0][0]), np.asarray(loop.den[0][0])
        limit = num[0] / den[0] if len(num) == len(den) else 0.0
        assert float(ours.ms[i]) == pytest.approx(max(1.0 / sm, 1.0 / abs(1.0 + limit)), rel=RTOL)
        assert float(ours.phase_crossover_frequency[i]) == pytest.approx(wpc, rel=RTOL)
        assert float(ours.gain_crossover_frequency[i]) == pytest.approx(wgc, rel=RTOL)
        assert float(ours.critical_kp[i]) == pytest.approx(g[0] * gm, rel=RTOL)


@pytest.mark.parametrize("delay", [0.05, 0.4, 1.0])
def test_exact_margins_against_root_finding(delay):
    """Phase and gain crossovers of the exact loop found with scipy's brentq."""
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    g = 0.6 * np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant))
    ours = pidjax.margins(g, plant)
    w = np.logspace(-3, np.log10(60 / delay), 200000)
    loop = exact_loop(g, delay, w)
    crossing = np.nonzero(np.diff(np.sign(np.abs(loop) - 1)))[0][0]
    wgc = scipy.optimize.brentq(lambda x: abs(exact_loop(g, delay, x)) - 1, w[crossing], w[crossing + 1], xtol=1e-14)
    pm = np.degrees(np.angle(exact_loop(g, delay, wgc))) % 360 - 180
    assert float(ours.gain_crossover_frequency) == pytest.approx(wgc, rel=RTOL)
    assert float(ours.phase_margin) == pytest.approx(pm, rel=RTOL)
    assert float(ours.delay_margin) == pytest.approx(np.radians(pm) / wgc, rel=RTOL)
    imag = np.imag(loop)
    first = np.nonzero((np.diff(np.sign(imag)) != 0) & (np.real(loop[1:]) < 0))[0][0]
    wpc = scipy.optimize.brentq(lambda x: np.imag(exact_loop(g, delay, x)), w[first], w[first + 1], xtol=1e-14)
    assert float(ours.phase_crossover_frequency) == pytest.approx(wpc, rel=RTOL)
    assert float(ours.gain_margin) == pytest.approx(1 / abs(exact_loop(g, delay, wpc)), rel=RTOL)


@pytest.mark.parametrize("delay", [0.05, 0.25, 0.75])
def test_exact_margins_are_the_stability_boundary(delay):
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    g = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant)) * np.array([0.6, 0.5, 0.3])
    m = pidjax.margins(g, plant)
    assert bool(m.stable)
    gm, dm = float(m.gain_margin), float(m.delay_margin)
    scaled = np.stack([g * 0.99 * gm, g * 1.01 * gm])
    assert list(np.asarray(pidjax.is_stable(scaled, plant))) == [True, False]
    longer = pidjax.FOPDT(1.0, 1.0, np.array([delay + 0.99 * dm, delay + 1.01 * dm]))
    assert list(np.asarray(pidjax.is_stable(g, longer))) == [True, False]
    # The simulation agrees: the marginally unstable loop grows, the other decays.
    indices = pidjax.evaluate(scaled, plant, loop=pidjax.Loop(horizon=60.0))
    assert list(np.asarray(indices.stable)) == [True, False]


def test_ms_of_neutral_loop_includes_the_echo_bound():
    """With an ideal derivative behind a true delay |S| keeps peaking at 1/(1 - Kd K/T)."""
    plant = pidjax.FOPDT(1.0, 1.0, 0.1)
    g = np.array([1.0, 0.5, 0.8])
    assert float(pidjax.margins(g, plant).ms) >= 1 / (1 - 0.8) - 1e-9


@pytest.mark.parametrize("model", [pidjax.Exact(), pidjax.DFR2()])
def test_an_unstable_loop_has_no_margin_and_unbounded_peaks(model):
    """Two loops the verdict calls unstable (one far past its ultimate
    gain, one whose crossover's phase margin is negative) have no margin
    (0) and no bounded sensitivity (inf), beside a stable loop's finite
    values; with a derivative filter, so that the stable loop's Mks (the
    noise-to-control gain) is finite too."""
    plant = pidjax.FOPDT(1.0, 1.0, np.array([0.1, 0.5, 0.5]))
    gains = np.array([[100.0, 1.0, 1.0], [5.0, 1.0, 0.5], [1.0, 1.0, 0.1]])
    loop = pidjax.Loop(model, options=pidjax.PIDOptions(filter_time=0.02))
    m = pidjax.margins(gains, plant, loop=loop)
    assert list(np.asarray(m.stable)) == [False, False, True]
    # The verdict against the closed-loop roots, which share none of its
    # sampling: of the DFR loop itself, and of a Pade(10) stand-in for the
    # true dead time (its error at these delays far below the roots' margins).
    delay_model, order = ("dfr2", 2) if isinstance(model, pidjax.DFR2) else ("pade", 10)
    for g, delay, stable in zip(gains, plant.delay, np.asarray(m.stable), strict=True):
        delay_poly = delay_polynomials(delay_model, delay, order)
        characteristic = _loop_polynomials(g, plant_polynomials("fopdt"), delay_poly, 0.02)[2]
        assert (np.max(np.roots(np.trim_zeros(characteristic, "f")).real) < 0) == stable
    for name in ("gain_margin", "phase_margin", "delay_margin", "critical_kp"):
        assert list(np.asarray(getattr(m, name))[:2]) == [0.0, 0.0], name
        assert float(getattr(m, name)[2]) > 0, name
    for name in ("ms", "mt", "mks"):
        assert np.all(np.isinf(np.asarray(getattr(m, name))[:2])), name
        assert np.isfinite(float(getattr(m, name)[2])), name
    assert 1.0 < float(m.ms[2]) < 2.0 and float(m.mt[2]) < 2.0
