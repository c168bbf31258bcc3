"""The "integral" indices are the integrals of the continuous error.

References share nothing with the kernels: for the rational delay models the
closed-form step response of the loop's transfer function, integrated by
Gauss-Legendre panels split at the roots of the error (``reference.
rational_integrals``); for the true dead time a second-order scheme in
output form on a much finer grid, Richardson-extrapolated over two steps
(``reference.dead_time_integrals``).
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PAPER_DELAYS, compilations
from loops import closed_loop, delay_polynomials, load_loop, plant_polynomials
from reference import dead_time_integrals, extrapolated, rational_integrals

import pidjax
from pidjax import UNSTABLE_PENALTY, internal
from pidjax.analysis import evaluation as _api
from pidjax.internal import delay_model_of, indices_from_response

NAMES = ("ise", "iae", "itae", "itse")
# The rational models' integrals are exact up to the split of |e| at its sign
# changes (fifth order in the step): 1e-5 relative is required of them.
RATIONAL_TOLERANCE = 1e-5
# The true dead time: 1e-3 relative is required, at every delay.
DEAD_TIME_TOLERANCE = 1e-3
# Delays that are whole numbers of internal steps: the delayed signal a cubic
# Hermite over each step, fourth order (3e-5 off at worst at the defaults).
HERMITE_TOLERANCE = 1e-4
DELAYS = (0.001, *PAPER_DELAYS, 5.0)
DFR2 = pidjax.DFR2()


def ziegler_nichols(delay, delay_model=DFR2):
    """The closed-loop Ziegler-Nichols gains of FOPDT(1, 1, delay), Ku and Tu
    taken with ``delay_model``."""
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    return np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant, delay_model=delay_model), float)


def controllers(delay, options=None):
    """Ziegler-Nichols, two random detunings of it, and a large-derivative
    one (a GA optimum's shape: Kd near 0.7 behind the delay), (4, 3); and
    which of them are stable on the dfr2 loop (with these options)."""
    zn = ziegler_nichols(delay)
    rng = np.random.default_rng(int(delay * 1e4))
    random = zn * rng.uniform(0.4, 0.9, size=(2, 3))
    strong = np.array([0.6 / delay**0.9, 1.0 / delay**0.8, min(0.68, 0.3 + delay)])
    gains = np.vstack([zn, random, strong])
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    return gains, np.asarray(pidjax.is_stable(gains, plant, loop=pidjax.Loop(pidjax.DFR2(), options=options)))


def rational_reference(gains, delay, model, response, filter_time=None, horizon=15.0):
    plant = plant_polynomials("fopdt")
    delay_poly = delay_polynomials("pade" if model == "pade" else "dfr2", delay, order=4)
    if response == "load":
        num, den = load_loop(gains, plant, delay_poly, filter_time)
        return rational_integrals(num, den, horizon, setpoint=0.0, panel=2e-3, fast=(1000 * delay, delay / 8))
    num, den = closed_loop(gains, plant, delay_poly, filter_time)
    return rational_integrals(num, den, horizon, panel=2e-3, fast=(1000 * delay, delay / 8))


def relative(value, reference):
    return abs(float(value) / reference - 1.0)


def test_split_of_a_sign_change_against_quadrature():
    """One step of a damped cosine that changes sign inside it, split by
    ``absolute_integrals`` against adaptive quadrature split at the root
    bracketed to round-off. The error per step, relative to ``h max |e|``,
    falls as the cube of ``omega h`` (fifth order in the step in absolute
    terms, as ``max |e|`` near a sign change is itself of order ``h``):
    measured 3.3e-4 (omega h)^3 at 0.05 and 0.2, 4.1e-4 at 1."""
    from scipy import integrate, optimize

    from pidjax.internal import absolute_integrals

    h = 0.01
    rng = np.random.default_rng(0)
    for omega_h in (0.05, 0.2, 0.5, 1.0):
        omega = omega_h / h
        rows, expected = [], []
        while len(rows) < 50:
            decay, phase, start = rng.uniform(-0.6, 0.6) * omega, rng.uniform(0, 2 * np.pi), rng.uniform(0, 5)

            def e(s, decay=decay, phase=phase, omega=omega):
                return np.exp(-decay * s) * np.cos(omega * s + phase)

            if e(0.0) * e(h) >= 0:
                continue
            root = optimize.brentq(e, 0.0, h, xtol=1e-16, rtol=1e-15)

            def quad(f, lo, hi):
                return integrate.quad(f, lo, hi, epsabs=1e-17, epsrel=1e-12)[0]

            timed = lambda s, e=e, start=start: (start + s) * e(s)  # noqa: E731
            rows.append((e(0.0), e(h), quad(e, 0, h), quad(lambda s, e=e: s * e(s), 0, h), start))
            expected.append(
                (
                    abs(quad(e, 0, root)) + abs(quad(e, root, h)),
                    abs(quad(timed, 0, root)) + abs(quad(timed, root, h)),
                )
            )
        e0, e1, integral, moment, start = np.array(rows).T
        iae, itae = (np.asarray(v) for v in absolute_integrals(e0, e1, integral, moment, start, h))
        expected = np.array(expected)
        size = h * np.maximum(np.abs(e0), np.abs(e1))
        tolerance = 1e-3 * omega_h**3
        assert np.max(np.abs(iae - expected[:, 0]) / size) < tolerance, omega_h
        assert np.max(np.abs(itae - expected[:, 1]) / (size * (start + h))) < tolerance, omega_h


def test_split_of_a_lobe_against_quadrature():
    """One step of a damped cosine whose ends share a sign while it dips
    through zero between them (its crest between 0.2 and 0.8 of the step),
    against adaptive quadrature split at both roots bracketed to round-off.
    The error relative to ``h max |e|`` falls as the square of ``omega h``
    (the moment cubic's own error, moved to its roots, where a shallow lobe's
    slope is small; the roots of the cubic are found to within 3e-4 of it at
    omega h = 2): measured 1.9e-3 (omega h)^2 at 0.1 and 0.2, 2.8e-3 at 0.5,
    2.4e-3 at 1. Taken as keeping its sign, each of these steps was off by up
    to 0.3 of ``h max |e|``."""
    from scipy import integrate, optimize

    from pidjax.internal import absolute_integrals

    h = 0.01
    rng = np.random.default_rng(0)
    for omega_h in (0.1, 0.2, 0.5, 1.0):
        omega = omega_h / h
        rows, expected, sizes = [], [], []
        while len(rows) < 50:
            decay, start, crest = rng.uniform(-0.6, 0.6) * omega, rng.uniform(0, 5), rng.uniform(0.2, 0.8) * h
            ends = max(np.cos(omega * crest), np.cos(omega * (h - crest)))
            offset = -rng.uniform(ends, 1.0)

            def e(s, decay=decay, omega=omega, crest=crest, offset=offset):
                return np.exp(-decay * s) * (np.cos(omega * (s - crest)) + offset)

            if not (e(0.0) < 0 and e(h) < 0 and e(crest) > 0):
                continue
            nodes = (
                0.0,
                optimize.brentq(e, 0.0, crest, xtol=1e-18, rtol=1e-15),
                optimize.brentq(e, crest, h, xtol=1e-18, rtol=1e-15),
                h,
            )

            def quad(f, lo, hi):
                return integrate.quad(f, lo, hi, epsabs=1e-17, epsrel=1e-12)[0]

            timed = lambda s, e=e, start=start: (start + s) * e(s)  # noqa: E731
            rows.append((e(0.0), e(h), quad(e, 0, h), quad(lambda s, e=e: s * e(s), 0, h), start))
            pieces = list(zip(nodes[:-1], nodes[1:], strict=True))
            expected.append([sum(abs(quad(f, a, b)) for a, b in pieces) for f in (e, timed)])
            sizes.append(h * np.max(np.abs(e(np.linspace(0.0, h, 201)))))
        e0, e1, integral, moment, start = np.array(rows).T
        iae, itae = (np.asarray(v) for v in absolute_integrals(e0, e1, integral, moment, start, h))
        expected, size = np.array(expected), np.array(sizes)
        tolerance = 5e-3 * omega_h**2
        assert np.max(np.abs(iae - expected[:, 0]) / size) < tolerance, omega_h
        assert np.max(np.abs(itae - expected[:, 1]) / (size * (start + h))) < tolerance, omega_h


def test_dfr2_integrals_where_the_error_dips_through_zero_inside_a_step():
    # Near Ziegler-Nichols at L = 0.1 (gains 0.5 to 1.2 of it): the error
    # dips through zero for 6 ms at t = 0.41 s, inside one step of the
    # default grid, between ends of one sign. Taken as keeping its sign,
    # the step had left IAE 5.5e-6 and ITAE 1.4e-5 off; with the lobe split
    # off, 4e-9.
    gains = np.array([11.585111389591498, 49.45984874466437, 0.45103714163009])
    plant = pidjax.FOPDT(1.0, 1.0, 0.1)
    got = pidjax.evaluate(gains, plant, loop=pidjax.Loop(pidjax.DFR2(), convention="integral"))
    num, den = closed_loop(gains, plant_polynomials("fopdt"), delay_polynomials("dfr2", 0.1))
    reference = rational_integrals(num, den, 15.0)
    for name in NAMES:
        assert relative(getattr(got, name), reference[name]) < RATIONAL_TOLERANCE, name


def test_split_gradient_through_a_lobe_matches_central_differences():
    """IAE and ITAE of a step that dips through zero between ends of one
    sign, differentiated in reverse mode against central differences; and
    finite where the lobe just closes (the cubic's extremum at zero)."""
    import jax
    import jax.numpy as jnp

    from pidjax.internal import absolute_integrals

    h = 0.01
    # p(x) = -0.2 + 2.4 x - 2.4 x^2: both ends -0.2, its crest 0.4 at x = 1/2.
    e0, e1, integral, moment = -0.2, -0.2, h * 0.2, h * h * 0.1
    with jax.enable_x64(True):

        def total(*a):
            iae, itae = absolute_integrals(*a, 1.0, h)
            return iae + 3.0 * itae

        args = [jnp.asarray(v, jnp.float64) for v in (e0, e1, integral, moment)]
        gradient = np.array([float(g) for g in jax.grad(total, argnums=(0, 1, 2, 3))(*args)])
        for k in range(4):
            step = 1e-6 * max(abs(float(args[k])), 1e-3)
            up, down = list(args), list(args)
            up[k], down[k] = args[k] + step, args[k] - step
            central = (float(total(*up)) - float(total(*down))) / (2 * step)
            assert gradient[k] == pytest.approx(central, rel=1e-6, abs=1e-9), k
        # A crest of exactly 0: p(x) = -0.4 (1 - 2 x)^2, no lobe, a finite slope.
        closed = [jnp.asarray(v, jnp.float64) for v in (-0.4, -0.4, -h * 0.4 / 3, -h * h * 0.2 / 3)]
        assert np.all(np.isfinite([float(g) for g in jax.grad(total, argnums=(0, 1, 2, 3))(*closed)]))


def test_split_gradient_is_finite_where_the_discriminant_rounds_to_zero():
    """e0 = 1, e1 = -1e-300 and int e = h / 3: the ends differ in sign, yet
    the quadratic through them is (1 - x)^2 to round-off, its discriminant
    exactly 0. The split's value is that of the double root; its gradient
    was NaN (sqrt's infinite slope at 0 times a zero cotangent)."""
    import jax
    import jax.numpy as jnp

    from pidjax.internal import absolute_integrals

    h = 0.01
    with jax.enable_x64(True):
        args = [jnp.asarray(v, jnp.float64) for v in (1.0, -1e-300, h / 3, h * h / 12)]

        def total(*a):
            return sum(absolute_integrals(*a, 1.0, h))

        gradient = jax.grad(total, argnums=(0, 1, 2, 3))(*args)
        assert np.all(np.isfinite([float(g) for g in gradient]))
        assert float(total(*args)) == pytest.approx(h / 3 + h / 3 + h * h / 12, rel=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("response", ["setpoint", "load"])
@pytest.mark.parametrize("filter_time", [None, 0.05])
def test_rational_integrals_are_the_integrals_of_the_continuous_error(response, filter_time):
    # dfr2 at every paper delay, 0.001 and 5, at dt = 0.01 and 0.001, in one
    # batch (one compilation per sample time).
    options = pidjax.PIDOptions(filter_time=filter_time)
    sets = [controllers(delay, options) for delay in DELAYS]
    gains = np.stack([g for g, _ in sets])
    plant = pidjax.FOPDT(1.0, 1.0, np.array(DELAYS)[:, None])
    references = {
        (i, k): rational_reference(g, delay, "dfr2", response, filter_time)
        for i, (delay, (controller_set, stable)) in enumerate(zip(DELAYS, sets, strict=True))
        for k, g in enumerate(controller_set)
        if stable[k]
    }
    for dt in (0.01, 0.001):
        loop = pidjax.Loop(pidjax.DFR2(), convention="integral", dt=dt, options=options)
        got = pidjax.evaluate(gains, plant, loop=loop, response=response)
        for (i, k), reference in references.items():
            assert bool(got.stable[i, k])
            for name in NAMES:
                error = relative(getattr(got, name)[i, k], reference[name])
                assert error < RATIONAL_TOLERANCE, (DELAYS[i], dt, gains[i, k], name, error)


@pytest.mark.parametrize("model", ["exact", "dfr2", "pade"])
def test_integrals_at_a_delay_of_ten_time_constants(model):
    # The long end of the delays pidjax is checked over, L = 10 T, over 100 s (ten delays),
    # setpoint and load. Ziegler-Nichols itself is unstable there on the
    # true dead time (Kd K / T = 1.7: the derivative's echoes grow), so two
    # detunings of it with Kd K / T = 0.51 and 0.17.
    delay, horizon = 10.0, 100.0
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    delay_model = delay_model_of(model)
    zn = ziegler_nichols(delay, delay_model)
    gains = zn * np.array([[0.6, 0.6, 0.3], [0.4, 0.5, 0.1]])
    assert np.all(np.asarray(pidjax.is_stable(gains, plant, loop=pidjax.Loop(delay_model))))
    for response in ("setpoint", "load"):
        got = pidjax.evaluate(gains, plant, loop=pidjax.Loop(delay_model, horizon=horizon), response=response)
        if model == "exact":
            # 400 and 800 nodes per delay: 40 and 80 per time constant.
            references = extrapolated_dead_time(gains, delay, horizon, response, nodes=400)
        for k, g in enumerate(gains):
            if model == "exact":
                reference = {name: values[k] for name, values in references.items()}
                tolerance = HERMITE_TOLERANCE
            else:
                # Panels of L / 32 (L / 8 leaves the load's IAE 1.2e-5 off).
                delay_poly = delay_polynomials(model, delay, order=4)
                loop = (load_loop if response == "load" else closed_loop)(g, plant_polynomials("fopdt"), delay_poly)
                setpoint = 0.0 if response == "load" else 1.0
                reference = rational_integrals(*loop, horizon, setpoint, panel=1e-3, fast=(horizon, delay / 32))
                tolerance = RATIONAL_TOLERANCE
            for name in NAMES:
                assert relative(getattr(got, name)[k], reference[name]) < tolerance, (response, k, name)


def test_rational_load_integrals_at_the_smallest_delay():
    # The load error at L = 0.001 is of order 1e-6 and ITAE about 1e-8: the
    # settled error's round-off floor, weighted by t over 15 s, was 2.6e-3 of
    # it before the kernel integrated the deviation from the equilibrium.
    delay = 0.001
    gains = ziegler_nichols(delay)
    got = pidjax.evaluate(
        gains, pidjax.FOPDT(1.0, 1.0, delay), loop=pidjax.Loop(pidjax.DFR2(), convention="integral"), response="load"
    )
    reference = rational_reference(gains, delay, "dfr2", "load")
    for name in NAMES:
        assert relative(getattr(got, name), reference[name]) < RATIONAL_TOLERANCE, name


def test_pade_integrals_and_mse():
    delay = 0.05
    gains, _ = controllers(delay)
    gains = gains[:3]
    got = pidjax.evaluate(gains, pidjax.FOPDT(1.0, 1.0, delay), loop=pidjax.Loop(pidjax.Pade(4), convention="integral"))
    for k, g in enumerate(gains):
        reference = rational_reference(g, delay, "pade", "setpoint")
        for name in NAMES:
            assert relative(getattr(got, name)[k], reference[name]) < RATIONAL_TOLERANCE
        assert relative(got.mse[k], reference["ise"] / 15.0) < RATIONAL_TOLERANCE


@pytest.mark.parametrize("delay", [0.01, 1.0])
def test_pade_load_integrals_resolve_the_approximant(delay):
    # Pade 4's step response changes sign about once per order within a
    # delay: at 4 steps per delay (the rule for every model before) the load
    # step's IAE was 6e-4 off at L = 0.01; the fast stretch now takes 4
    # steps per order.
    gains, stable = controllers(delay)
    gains = gains[:3][stable[:3]]
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    got = pidjax.evaluate(gains, plant, loop=pidjax.Loop(pidjax.Pade(4), convention="integral"), response="load")
    for k, g in enumerate(gains):
        reference = rational_reference(g, delay, "pade", "load")
        for name in NAMES:
            assert relative(getattr(got, name)[k], reference[name]) < RATIONAL_TOLERANCE, (k, name)


def test_rational_delay_groups_match_single_delay_calls():
    # Delays that need the same fast steps share a kernel (its grid set by
    # the group's smallest and largest delays): each member within the
    # tolerance of its delay alone, and a repeat does not recompile.
    delays = np.array([0.01, 0.05, 0.5, 2.0])
    gains = np.array([[3.0, 2.0, 0.1], [1.2, 0.5, 0.05]])
    plant = pidjax.FOPDT(1.0, 1.0, delays[:, None])
    together = pidjax.evaluate(gains, plant, loop=pidjax.Loop(pidjax.DFR2()))
    for i, delay in enumerate(delays):
        alone = pidjax.evaluate(gains, pidjax.FOPDT(1.0, 1.0, delay), loop=pidjax.Loop(pidjax.DFR2()))
        for name in ("mse", *NAMES):
            np.testing.assert_allclose(getattr(together, name)[i], getattr(alone, name), rtol=RATIONAL_TOLERANCE)
    with compilations() as count:
        pidjax.evaluate(gains, plant, loop=pidjax.Loop(pidjax.DFR2()))
    assert count[0] == 0


def test_sampled_convention_is_the_trapezoid_of_the_samples():
    gains = ziegler_nichols(0.1)
    plant = pidjax.FOPDT(1.0, 1.0, 0.1)
    response = pidjax.simulate(gains, plant, loop=pidjax.Loop(pidjax.DFR2()))
    got = pidjax.evaluate(gains, plant, loop=pidjax.Loop(pidjax.DFR2(), convention="sampled"))
    error = np.asarray(response.error)
    assert float(got.ise) == pytest.approx(np.trapezoid(error**2, dx=0.01), rel=1e-12)
    assert float(got.itae) == pytest.approx(np.trapezoid(response.time * np.abs(error), dx=0.01), rel=1e-12)
    with pytest.raises(ValueError, match="convention"):
        indices_from_response(response.time, response.error, response.stable, "integral")


def extrapolated_dead_time(gains, delay, horizon, response="setpoint", nodes=100):
    """The dead-time reference integrals at ``nodes`` and twice as many per
    step, Richardson-extrapolated."""
    coarse = dead_time_integrals(gains, 1.0, 1.0, delay, horizon, nodes, load=response == "load")
    fine = dead_time_integrals(gains, 1.0, 1.0, delay, horizon, 2 * nodes, load=response == "load")
    return extrapolated(coarse, fine)


@pytest.mark.slow
@pytest.mark.parametrize("delay", [0.01, 0.1, 1.0])
def test_dead_time_integrals(delay):
    # The horizon a whole number of reference steps and long enough to settle.
    horizon = {0.01: 3.0, 0.1: 8.0, 1.0: 15.0}[delay]
    gains, stable = controllers(delay)
    gains = gains[stable & np.asarray(pidjax.is_stable(gains, pidjax.FOPDT(1.0, 1.0, delay)))]
    reference = extrapolated_dead_time(gains, delay, horizon)
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    for dt in (0.01, 0.001):
        got = pidjax.evaluate(gains, plant, loop=pidjax.Loop(convention="integral", dt=dt, horizon=horizon))
        for name in NAMES:
            errors = np.abs(np.asarray(getattr(got, name)) / reference[name] - 1.0)
            assert np.all(errors < HERMITE_TOLERANCE), (delay, dt, name, errors)


def test_dead_time_integrals_at_an_itae_optimum():
    # The exact-delay GA's ITAE optimum at L = 0.01: it nearly cancels the
    # plant's pole, and its slow mode (amplitude about 1e-6) decides ITAE's
    # tail. The linear in-step model, second order, reported it 1.15 % low at
    # 20 steps per delay; the Hermite model, at the default 5, within 1e-4.
    delay, horizon = 0.01, 15.0
    gains = np.array([[74.58911510771786, 74.29890203521276, 0.29682497312595923]])
    reference = extrapolated_dead_time(gains, delay, horizon, nodes=20)
    got = pidjax.evaluate(gains, pidjax.FOPDT(1.0, 1.0, delay), loop=pidjax.Loop(convention="integral"))
    for name in NAMES:
        assert relative(getattr(got, name)[0], reference[name][0]) < HERMITE_TOLERANCE, name
    # The delay traced, on a grid of its own of 5 steps per delay (ITAE
    # 3.5e-5 off; 2.7e-4 at 3 steps, 1.4e-3 at 2).
    traced = jax.jit(
        lambda d: pidjax.evaluate(gains, pidjax.FOPDT(1.0, 1.0, d), loop=pidjax.Loop(substeps=5, max_delay=0.02))
    )
    got = traced(jnp.asarray(delay))
    for name in NAMES:
        assert relative(getattr(got, name)[0], reference[name][0]) < HERMITE_TOLERANCE, name


def test_a_delay_between_samples_is_aligned_by_the_default():
    # L = 0.337 at dt = 0.01 is a whole number of internal steps at 10
    # substeps: the default finds them, and the scheme is second order there.
    delay, horizon = 0.337, 8.0
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    gains = ziegler_nichols(delay, pidjax.Exact())
    reference = extrapolated_dead_time(gains, delay, horizon, nodes=337)
    got = pidjax.evaluate(gains, plant, loop=pidjax.Loop(convention="integral", horizon=horizon))
    for name in NAMES:
        assert relative(getattr(got, name), reference[name][0]) < 1e-5, name


@pytest.mark.parametrize("delay", [0.00997, 0.0997, 0.3331])
def test_a_delay_no_substeps_align_takes_its_own_grid(delay):
    # 0.0997 s is 9.97 samples of 0.01 s: no number of substeps near the
    # default makes it whole, so the indices are integrated on a grid of the
    # delay itself (h = L / 5), where the echoes' jumps fall on nodes; on the
    # sample grid they were smeared over a step (ITAE 1.3e-2 off at 0.00997).
    # The horizon a whole number of delays, for the reference's grid.
    horizon = {0.00997: 2.991, 0.0997: 9.97, 0.3331: 9.993}[delay]
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    zn = ziegler_nichols(delay, pidjax.Exact())
    strong = np.array([0.6 / delay**0.9, 1.0 / delay**0.8, min(0.68, 0.3 + delay)])
    gains = np.vstack([zn, 0.7 * zn, strong])
    gains = gains[np.asarray(pidjax.is_stable(gains, plant))]
    reference = extrapolated_dead_time(gains, delay, horizon, nodes=60)
    # An explicit substeps sets the least step of a grid the delay divides.
    for dt, substeps in ((0.01, None), (0.001, None), (0.01, 4)):
        if abs(horizon / dt - round(horizon / dt)) > 1e-9:
            continue
        got = pidjax.evaluate(
            gains, plant, loop=pidjax.Loop(convention="integral", dt=dt, horizon=horizon, substeps=substeps)
        )
        for name in NAMES:
            errors = np.abs(np.asarray(getattr(got, name)) / reference[name] - 1.0)
            assert np.all(errors < HERMITE_TOLERANCE), (delay, dt, substeps, name, errors)


def test_the_delay_grid_ends_at_the_horizon():
    # 0.5 s, within the transient, is 50.15 steps of 0.0997 / 10 (10 per
    # delay for the filter): the last step is cut at the horizon. A filtered
    # loop, against a Pade-10 loop (see below), which has no grid.
    delay, horizon, filter_time = 0.0997, 0.5, 0.05
    options = pidjax.PIDOptions(filter_time=filter_time)
    gains = ziegler_nichols(delay, pidjax.Exact()) * np.array([[1.0, 1.0, 1.0], [0.6, 0.8, 0.5]])
    got = pidjax.evaluate(
        gains, pidjax.FOPDT(1.0, 1.0, delay), loop=pidjax.Loop(convention="integral", horizon=horizon, options=options)
    )
    cfg, _ = internal.loop_config(
        pidjax.FOPDT(1.0, 1.0, delay), pidjax.Loop(horizon=0.5), options, False, integrals=True
    )
    assert cfg.tail == pytest.approx(0.1505, abs=1e-3) and cfg.dt == pytest.approx(delay / 10)
    for k, g in enumerate(gains):
        num, den = closed_loop(g, plant_polynomials("fopdt"), delay_polynomials("pade", delay, order=10), filter_time)
        reference = rational_integrals(num, den, horizon)
        for name in NAMES:
            assert relative(getattr(got, name)[k], reference[name]) < HERMITE_TOLERANCE, name
        assert relative(got.mse[k], reference["ise"] / horizon) < HERMITE_TOLERANCE


@pytest.mark.parametrize("horizon", [0.5, 2.0])
def test_the_delay_grid_ends_at_the_horizon_with_an_ideal_derivative(horizon):
    # The cut last step behind the derivative's echoes, against the output-
    # form reference on a grid of 1e-4 s (997 and 1994 nodes per delay, so
    # that any horizon of whole 1e-4 s is a whole number of its steps) where
    # pidjax's own grid is 0.0997 / 5: 25.08 and 100.30 steps. Ziegler-
    # Nichols, a large derivative gain and the exact-delay GA's ITAE optimum.
    delay = 0.0997
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    gains = np.vstack(
        [
            ziegler_nichols(delay, pidjax.Exact()),
            [0.6 / delay**0.9, 1.0 / delay**0.8, 0.3 + delay],
            [7.758190191463591, 7.4617825954073185, 0.2964049238764801],
        ]
    )
    assert np.all(np.asarray(pidjax.is_stable(gains, plant)))
    coarse = dead_time_integrals(gains, 1.0, 1.0, delay, horizon, 997)
    reference = extrapolated(coarse, dead_time_integrals(gains, 1.0, 1.0, delay, horizon, 1994))
    got = pidjax.evaluate(gains, plant, loop=pidjax.Loop(convention="integral", horizon=horizon))
    for name in NAMES:
        errors = np.abs(np.asarray(getattr(got, name)) / reference[name] - 1.0)
        assert np.all(errors < HERMITE_TOLERANCE), (name, errors)


def test_delays_no_substeps_align_in_one_batch():
    # Each delay on its own grid, in one call; the samples of simulate stay
    # on the sample grid and its indices are evaluate's.
    delays = np.array([0.0997, 0.1, 0.0997])
    plant = pidjax.FOPDT(1.0, 1.0, delays)
    gains = np.stack([ziegler_nichols(float(v), pidjax.Exact()) for v in delays]) * np.array([[1.0], [1.0], [0.7]])
    together = pidjax.evaluate(gains, plant, loop=pidjax.Loop(convention="integral", horizon=3.0))
    trajectory = pidjax.simulate(gains, plant, loop=pidjax.Loop(convention="integral", horizon=3.0), indices=True)
    assert trajectory.output.shape == (3, 301)
    for k, delay in enumerate(delays):
        alone = pidjax.evaluate(
            gains[k], pidjax.FOPDT(1.0, 1.0, float(delay)), loop=pidjax.Loop(convention="integral", horizon=3.0)
        )
        for name in NAMES:
            assert relative(getattr(together, name)[k], float(getattr(alone, name))) < 1e-12, (k, name)
            assert relative(getattr(trajectory.indices, name)[k], float(getattr(alone, name))) < 1e-12, (k, name)


@pytest.mark.parametrize(("dt", "substeps"), [(0.01, 3), (0.01, 1), (0.001, 3)])
def test_a_traced_delay_takes_a_grid_of_its_own(dt, substeps):
    # Inside jax.jit the delay is unknown when the kernel is built, so no
    # grid of the batch can divide it: each member runs on h = L / floor(L /
    # (dt / substeps)), with the echoes' jumps on nodes, and integrates to
    # the horizon on its whole steps and the last part of one. On the sample
    # grid (the linear model) these read 1.7e-3 (dt = 0.01, 3 substeps) and
    # 4.7e-3 (1 substep) off. L = 0.125 s, 12.5 samples; the horizon 120.4
    # delays, a whole number of the reference's steps but not of pidjax's
    # (37 steps per delay at 0.01 s and 3 substeps: 4454.8 of them).
    delay, horizon = 0.125, 15.05
    zn = ziegler_nichols(delay, pidjax.Exact())
    gains = np.vstack([zn, 0.7 * zn, [0.6 / delay**0.9, 1.0 / delay**0.8, 0.3 + delay]])
    assert np.all(np.asarray(pidjax.is_stable(gains, pidjax.FOPDT(1.0, 1.0, delay))))

    @partial(jax.jit, static_argnums=1)
    def evaluate(d, response):
        plant = pidjax.FOPDT(1.0, 1.0, d)
        return pidjax.evaluate(
            gains, plant, loop=pidjax.Loop(dt=dt, horizon=horizon, substeps=substeps, max_delay=0.3), response=response
        )

    for response in ("setpoint", "load") if dt == 0.01 and substeps == 3 else ("setpoint",):
        reference = extrapolated_dead_time(gains, delay, horizon, nodes=40, response=response)
        got = evaluate(jnp.asarray(delay), response)
        for name in NAMES:
            errors = np.abs(np.asarray(getattr(got, name)) / reference[name] - 1.0)
            assert np.all(errors < HERMITE_TOLERANCE), (response, name, errors)


def test_gradient_on_a_grid_of_its_own_matches_central_differences():
    # The traced delay's grid, its last part of a step included (L = 0.2219
    # at 3 substeps: 66 steps per delay, 4462.2 steps in 15 s).
    delay = 0.2219
    gains = ziegler_nichols(delay, pidjax.Exact())

    def itae(g, d):
        return pidjax.evaluate(g, pidjax.FOPDT(1.0, 1.0, d), loop=pidjax.Loop(substeps=3, max_delay=0.3)).itae

    grad = np.asarray(jax.jit(jax.grad(itae))(jnp.asarray(gains), jnp.asarray(delay)))
    value = jax.jit(itae)
    eps = 1e-5 * gains
    central = [
        (float(value(gains + e, delay)) - float(value(gains - e, delay))) / (2 * e[k])
        for k, e in enumerate(np.diag(eps))
    ]
    np.testing.assert_allclose(grad, central, rtol=1e-5)


def test_a_traced_delay_shorter_than_the_least_step_takes_the_penalty():
    # One step of h = L < dt / substeps: the horizon would need more steps
    # than the kernel runs, so the index is not computed but penalised.
    # So does one beyond max_delay (the delay line would not hold it), or NaN.
    gains = ziegler_nichols(0.1, pidjax.Exact())
    evaluate = jax.jit(
        lambda d: pidjax.evaluate(gains, pidjax.FOPDT(1.0, 1.0, d), loop=pidjax.Loop(substeps=2, max_delay=0.3))
    )
    for delay in (0.004, 0.0, 0.31, np.nan):
        outside = evaluate(jnp.asarray(delay))
        assert float(outside.itae) == UNSTABLE_PENALTY and not bool(outside.stable), delay
    enough = evaluate(jnp.asarray(0.005))
    assert float(enough.itae) < 1.0 and bool(enough.stable)


def test_unaligned_delays_beyond_the_kernels_of_one_call(monkeypatch):
    # More delays that no substeps align than the kernels of one call (here
    # one), with a zero delay among them: every member on a grid of its own
    # of at least L_min / 5, the zero delay on the delay-free loop. Each
    # within the Hermite bound of the delay's own grid (that grid itself is
    # within it of the reference, above).
    monkeypatch.setattr(_api, "MAX_DELAY_GROUPS", 1)
    delays = np.array([0.0997, 0.3331, 0.0])
    plant = pidjax.FOPDT(1.0, 1.0, delays)
    gains = np.stack([ziegler_nichols(max(float(v), 0.01), pidjax.Exact()) for v in delays])
    together = pidjax.evaluate(gains, plant, loop=pidjax.Loop(horizon=3.0))
    loop = pidjax.Loop(horizon=3.0)
    cfg, mixed = internal.loop_config(plant, loop, pidjax.PIDOptions(), with_trajectory=False, integrals=True)
    assert cfg.grid == (pytest.approx(0.0997 / 5), 0.01, 301) and mixed
    # simulate: the samples on the sample grid, the indices evaluate's.
    trajectory = pidjax.simulate(
        gains, plant, loop=pidjax.Loop(convention="integral", horizon=3.0, substeps=4), indices=True
    )
    assert trajectory.output.shape == (3, 301) and np.all(np.asarray(trajectory.stable))
    with_substeps = pidjax.evaluate(gains, plant, loop=pidjax.Loop(horizon=3.0, substeps=4))
    for k, delay in enumerate(delays):
        alone = pidjax.evaluate(gains[k], pidjax.FOPDT(1.0, 1.0, float(delay)), loop=pidjax.Loop(horizon=3.0))
        for name in NAMES:
            value = float(getattr(alone, name))
            assert relative(getattr(together, name)[k], value) < HERMITE_TOLERANCE, (k, name)
            assert relative(getattr(with_substeps, name)[k], value) < HERMITE_TOLERANCE, (k, name)
            assert getattr(trajectory.indices, name)[k] == getattr(with_substeps, name)[k], (k, name)


@pytest.mark.slow
def test_dead_time_load_integrals():
    delay, horizon = 0.1, 8.0
    gains = controllers(delay)[0][:2]
    reference = extrapolated_dead_time(gains, delay, horizon, response="load")
    got = pidjax.evaluate(
        gains, pidjax.FOPDT(1.0, 1.0, delay), loop=pidjax.Loop(convention="integral", horizon=horizon), response="load"
    )
    for name in NAMES:
        assert np.all(np.abs(np.asarray(getattr(got, name)) / reference[name] - 1.0) < DEAD_TIME_TOLERANCE)


@pytest.mark.slow
def test_dead_time_with_filter_against_a_high_order_pade_loop():
    # A filtered loop has little high-frequency content: Pade 10 is its true
    # dead time to far below the tolerance.
    delay, filter_time = 0.1, 0.01
    gains = controllers(delay)[0][:3]
    options = pidjax.PIDOptions(filter_time=filter_time)
    got = pidjax.evaluate(
        gains, pidjax.FOPDT(1.0, 1.0, delay), loop=pidjax.Loop(convention="integral", options=options)
    )
    for k, g in enumerate(gains):
        num, den = closed_loop(g, plant_polynomials("fopdt"), delay_polynomials("pade", delay, order=10), filter_time)
        reference = rational_integrals(num, den, 15.0)
        for name in NAMES:
            assert relative(getattr(got, name)[k], reference[name]) < DEAD_TIME_TOLERANCE, name


def test_indices_do_not_depend_on_the_sample_time():
    # dt sets the returned samples, not the integrals: halving it moves no
    # index beyond the tolerance, in every kernel.
    plant = pidjax.FOPDT(1.0, 1.0, 0.1)
    gains = ziegler_nichols(0.1)
    limits = pidjax.PIDOptions(output_limits=(-5.0, 5.0))
    for loop, tolerance in (
        (pidjax.Loop(pidjax.DFR2()), RATIONAL_TOLERANCE),
        (pidjax.Loop(), DEAD_TIME_TOLERANCE),
        (pidjax.Loop(options=limits, substeps=10), DEAD_TIME_TOLERANCE),
    ):
        coarse = pidjax.evaluate(gains, plant, loop=loop)
        # Half the sample time; with given substeps the same internal step.
        fine_loop = dataclasses.replace(loop, dt=0.005, substeps=None if loop.substeps is None else 5)
        fine = pidjax.evaluate(gains, plant, loop=fine_loop)
        for name in NAMES:
            assert relative(getattr(coarse, name), float(getattr(fine, name))) < tolerance, (loop, name)
