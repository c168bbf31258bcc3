"""Proper plants: a direct term ``D`` with a filtered PID, against references
that share none of pidjax's discretisation: a Runge-Kutta integration of the
neutral dead-time loop (tests/reference.py), closed forms of the rational
loops (Pade 6, dfr2 and no delay, where ``D`` closes an algebraic loop) and
python-control's margins and closed-loop poles.

Behind a true dead time the output echoes ``D`` times the controller's
output a delay earlier: it jumps at every multiple of the delay, by
``rho = |D| (Kp + Kd / filter_time)`` times the previous jump, and the loop
is stable only while ``rho < 1``. The controllers span that range up to the
edge (``rho`` 0.32, 0.6, 0.9 and 1.2)."""

import control
import jax
import numpy as np
import pytest
import scipy.signal
from conftest import compilations
from loops import closed_loop, controller_polynomials, delay_polynomials, load_loop, open_loop
from reference import extrapolated, linear_dead_time_reference, rational_integrals, sampled_limited_reference

import pidjax

NUM = np.array([0.2, 0.5, 1.0, 1.0])  # D = 0.2, zeros -0.53 +- 1.79j and -1.44
DEN = np.array([1.0, 3.0, 3.0, 1.0])
DELAY = 0.5
FILTER = 0.05
HORIZON = 20.0
PLANT = pidjax.TransferFunction(NUM, DEN, DELAY)
OPTIONS = pidjax.PIDOptions(filter_time=FILTER)
GAINS = np.array([[0.6, 0.4, 0.05], [1.0, 0.5, 0.1], [1.5, 0.6, 0.15], [2.0, 0.5, 0.2]])
RHO = 0.2 * (GAINS[:, 0] + GAINS[:, 2] / FILTER)
INDICES = ("ise", "iae", "itae", "itse")


def test_the_echo_factors_span_the_edge():
    np.testing.assert_allclose(RHO, [0.32, 0.6, 0.9, 1.2])


@pytest.mark.parametrize("response", ["setpoint", "load"])
def test_dead_time_integrals_match_a_runge_kutta_reference(response):
    """The indices against the reference at 100 and 200 steps per delay,
    Richardson-extrapolated (the two differ by 2e-7 for rho <= 0.6; at rho =
    0.9, where the echoes outlive 20 delays, by 1.4e-3, so there at 200 and
    400): within 1e-6 for rho <= 0.6 (measured 7e-8) and 1e-3 at rho = 0.9
    (measured ITAE 1.8e-4, the rest below 3e-5)."""
    load = response == "load"
    loop = pidjax.Loop(options=OPTIONS, horizon=HORIZON)
    found = pidjax.evaluate(GAINS[:3], PLANT, loop=loop, response=response)
    assert np.all(np.asarray(found.stable))

    def reference(gains, steps):
        runs = [linear_dead_time_reference(gains, NUM, DEN, DELAY, HORIZON, m, FILTER, load)[2] for m in steps]
        return extrapolated(*runs)

    near = reference(GAINS[:2], (100, 200))
    edge = reference(GAINS[2:3], (200, 400))
    for name in INDICES:
        value = np.asarray(getattr(found, name))
        np.testing.assert_allclose(value[:2], near[name], rtol=1e-6, err_msg=name)
        np.testing.assert_allclose(value[2], edge[name][0], rtol=1e-3, err_msg=name)


def test_sampled_response_jumps_at_the_echoes():
    """The samples against the reference's nodes: the output jumps by
    ``D`` times the controller's first output at ``t = L`` (its right limit
    is sampled there), and within 5e-4 throughout for rho <= 0.6 (measured
    1.3e-4 at rho = 0.6, the default steps resolving the filter time)."""
    loop = pidjax.Loop(options=OPTIONS, horizon=10.0)
    response = pidjax.simulate(GAINS[:2], PLANT, loop=loop)
    time, output = np.asarray(response.time), np.asarray(response.output)
    _, y, _ = linear_dead_time_reference(GAINS[:2], NUM, DEN, DELAY, 10.0, 100, FILTER)
    nodes = np.rint(time / (DELAY / 100)).astype(int)
    np.testing.assert_allclose(output, y[:, nodes], atol=5e-4)
    at_delay = np.flatnonzero(np.isclose(time, DELAY))[0]
    first_output = GAINS[:2, 0] + GAINS[:2, 2] / FILTER
    np.testing.assert_allclose(output[:, at_delay - 1], 0.0, atol=1e-15)
    np.testing.assert_allclose(output[:, at_delay], 0.2 * first_output, rtol=1e-12)


@pytest.mark.parametrize("model", ["pade", "dfr2", "no delay"])
def test_rational_loops_match_closed_forms(model):
    """Pade 6 and dfr2 (the plant's D times the approximant's direct term
    closes an algebraic loop through the PID's) and no delay at all (D and
    the PID's direct term alone): every index of both responses within 1e-7
    of the closed form (measured 2.2e-8, the load's IAE on Pade)."""
    delay = 0.0 if model == "no delay" else DELAY
    delay_model = pidjax.DFR2() if model == "dfr2" else pidjax.Pade(6)
    polynomials = delay_polynomials("dfr2" if model == "dfr2" else "pade", delay, 6)
    loop = pidjax.Loop(options=OPTIONS, horizon=HORIZON, delay_model=delay_model)
    plant = pidjax.TransferFunction(NUM, DEN, delay)
    for response, transfer, level in (("setpoint", closed_loop, 1.0), ("load", load_loop, 0.0)):
        found = pidjax.evaluate(GAINS[:3], plant, loop=loop, response=response)
        for k, gains in enumerate(GAINS[:3]):
            reference = rational_integrals(*transfer(gains, (NUM, DEN), polynomials, FILTER), HORIZON, level)
            for name in INDICES:
                value = float(getattr(found, name)[k])
                np.testing.assert_allclose(value, reference[name], rtol=1e-7, err_msg=f"{response} {name} {k}")


def test_margins_and_verdict_match_python_control_on_pade():
    """Pade 6: gain and phase margins, Ms, Mt, Mks within 1e-5 of
    python-control's (a dense grid for the peaks), the verdict that of the
    closed-loop poles: the last controller, rho = 1.2, unstable."""
    loop = pidjax.Loop(options=OPTIONS, delay_model=pidjax.Pade(6))
    found = pidjax.margins(GAINS, PLANT, loop=loop)
    omega = np.logspace(-3, 4, 200001)
    for k, gains in enumerate(GAINS):
        open_ = open_loop(gains, (NUM, DEN), delay_polynomials("pade", DELAY, 6), FILTER)
        stable = bool(np.all(np.real(control.poles(control.feedback(open_, 1))) < 0))
        assert bool(found.stable[k]) == stable == (RHO[k] < 1.0)
        if not stable:
            continue
        gm, pm, *_ = control.stability_margins(open_)
        value = open_(1j * omega)
        numerator, _, denominator = controller_polynomials(gains, FILTER)
        c = np.polyval(numerator, 1j * omega) / np.polyval(denominator, 1j * omega)
        peaks = {
            "ms": np.max(1 / np.abs(1 + value)),
            "mt": np.max(np.abs(value / (1 + value))),
            "mks": np.max(np.abs(c / (1 + value))),
        }
        np.testing.assert_allclose(float(found.gain_margin[k]), gm, rtol=1e-5)
        np.testing.assert_allclose(float(found.phase_margin[k]), pm, rtol=1e-5)
        for name, expected in peaks.items():
            np.testing.assert_allclose(float(getattr(found, name)[k]), expected, rtol=1e-5, err_msg=name)


def test_margins_of_the_neutral_loop():
    """The true dead time: the echoes' circle of radius rho sets the limits
    at infinite frequency, ``Ms >= 1 / (1 - rho)``, ``Mt >= rho / (1 -
    rho)``, ``Mks >= (Kp + Kd / filter_time) / (1 - rho)``, and a gain margin
    of ``1 / rho`` where that is the closest to 1; the phase margin within
    1e-3 degrees of numpy's loop on a dense grid (its spacing), and every
    peak within 1e-6 of the larger of numpy's grid maximum up to 1e5 rad/s
    and that limit."""
    loop = pidjax.Loop(options=OPTIONS)
    found = pidjax.margins(GAINS, PLANT, loop=loop)
    np.testing.assert_array_equal(np.asarray(found.stable), RHO < 1.0)
    omega = np.logspace(-3, 5, 2000001)
    s = 1j * omega
    g = np.polyval(NUM, s) / np.polyval(DEN, s) * np.exp(-s * DELAY)
    for k, gains in enumerate(GAINS[:3]):
        numerator, _, denominator = controller_polynomials(gains, FILTER)
        c = np.polyval(numerator, s) / np.polyval(denominator, s)
        value = c * g
        rho, direct = RHO[k], gains[0] + gains[2] / FILTER
        peaks = {
            "ms": max(np.max(1 / np.abs(1 + value)), 1 / (1 - rho)),
            "mt": max(np.max(np.abs(value / (1 + value))), rho / (1 - rho)),
            "mks": max(np.max(np.abs(c / (1 + value))), direct / (1 - rho)),
        }
        for name, expected in peaks.items():
            np.testing.assert_allclose(float(getattr(found, name)[k]), expected, rtol=1e-6, err_msg=name)
        crossing = np.flatnonzero(np.diff(np.sign(np.abs(value) - 1.0)) != 0)[0]
        phase = np.degrees(np.angle(value[crossing])) % 360.0 - 180.0
        np.testing.assert_allclose(float(found.phase_margin[k]), phase, atol=1e-3)
        grid_gm = np.min(1 / np.abs(value[np.flatnonzero(np.diff(np.sign(value.imag)) != 0)]))
        assert float(found.gain_margin[k]) <= grid_gm * (1 + 1e-6)
        if abs(np.log(1 / rho)) < abs(np.log(grid_gm)):
            np.testing.assert_allclose(float(found.gain_margin[k]), 1 / rho, rtol=1e-12)


def test_ultimate_gain_is_the_lower_of_the_crossover_and_the_echo_limit():
    """Ku of the proportional loop: 5.436 at the first crossover, but the
    echoes of ``Kp D`` are unstable from ``Kp = 1 / D = 5`` on; without a
    delay there are no echoes and no crossover."""
    plants = pidjax.TransferFunction(NUM, DEN, np.array([DELAY, 0.0]))
    ku, tu = (np.asarray(v) for v in pidjax.ultimate(plants))
    omega = np.linspace(0.01, 10.0, 1000001)
    g = np.polyval(NUM, 1j * omega) / np.polyval(DEN, 1j * omega) * np.exp(-1j * omega * DELAY)
    first = np.flatnonzero((np.diff(np.sign(g.imag)) != 0) & (g.real[1:] < 0))[0]
    assert 1.0 / np.abs(g[first]) > 5.4
    np.testing.assert_allclose(tu[0], 2 * np.pi / omega[first], rtol=1e-5)
    np.testing.assert_allclose(ku, [5.0, np.inf], rtol=1e-12)
    assert tu[1] == np.inf
    loop = pidjax.Loop(options=OPTIONS)
    assert np.array_equal(pidjax.is_stable([[4.99, 0.0, 0.0], [5.01, 0.0, 0.0]], PLANT, loop=loop), [True, False])


def test_without_a_delay_the_limit_is_real():
    """No delay: no echoes, the loop at infinite frequency the real ``Kc D``.
    The exact model's Nyquist verdict and ``evaluate``'s (the delay-free
    loop's transition) agree with the closed-loop poles, also past rho = 1
    (Kp = 6: rho = 1.2, stable); ``D < 0`` limits Kp to ``1 / |D|``, where
    ``1 + Kp D`` passes through zero."""
    plant = pidjax.TransferFunction(NUM, DEN, 0.0)
    gains = np.array([[1.0, 0.5, 0.1], [6.0, 1.0, 0.0]])
    loop = pidjax.Loop(options=OPTIONS)
    for g in gains:
        open_ = open_loop(g, (NUM, DEN), (np.array([1.0]), np.array([1.0])), FILTER)
        expected = bool(np.all(np.real(control.poles(control.feedback(open_, 1))) < 0))
        assert expected
        assert bool(pidjax.is_stable(g, plant, loop=loop)) == expected
        assert bool(pidjax.evaluate(g, plant, loop=loop).stable) == expected
    inverse = pidjax.TransferFunction([-0.5, 1.0], [1.0, 1.0], 0.0)
    np.testing.assert_allclose(float(pidjax.ultimate(inverse, delay_model=pidjax.Pade(2))[0]), 2.0, rtol=1e-12)
    assert np.array_equal(pidjax.is_stable([[1.99, 0.0, 0.0], [2.01, 0.0, 0.0]], inverse, loop=loop), [True, False])


def test_state_space_and_python_control_give_the_same_plant():
    """``D`` of a state-space model, of python-control's, and of the
    transfer function's leading coefficient: the same loop (1e-10)."""
    system = control.ss(control.tf(NUM, DEN))
    plants = [pidjax.from_control(system, delay=DELAY), pidjax.StateSpace(system.A, system.B, system.C, 0.2, DELAY)]
    loop = pidjax.Loop(options=OPTIONS)
    expected = np.asarray(pidjax.evaluate(GAINS[1], PLANT, loop=loop).itae)
    for plant in plants:
        np.testing.assert_allclose(np.asarray(pidjax.evaluate(GAINS[1], plant, loop=loop).itae), expected, rtol=1e-10)


def test_a_batch_with_and_without_direct_terms_equals_each_plant_alone():
    plants = [PLANT, pidjax.TransferFunction(NUM[1:], DEN, DELAY), pidjax.FOPDT(1.0, 1.0, DELAY)]
    loop = pidjax.Loop(options=OPTIONS)
    together = pidjax.evaluate(np.tile(GAINS[1], (3, 1)), pidjax.stack(plants), loop=loop)
    for k, plant in enumerate(plants):
        alone = pidjax.evaluate(GAINS[1], plant, loop=loop)
        np.testing.assert_allclose(float(together.itae[k]), float(alone.itae), rtol=1e-12)


def test_half_rule_of_lead_lag_plants():
    """Skogestad's rules for a lead against a lag (his T3 and T1, and the
    inverse response time of a right-half-plane zero added to the delay):
    ``(0.5 s + 1) / (s + 1) -> e^{-0.5 s} / (0.5 s + 1)``, ``(-0.5 s + 1) /
    (s + 1) -> e^{-s} / (s + 1)``; ``(2 s + 1) / (s + 1)`` keeps no lag."""
    assert pidjax.reduce(pidjax.TransferFunction([0.5, 1.0], [1.0, 1.0], 0.5)) == pidjax.FOPDT(1.0, 0.5, 0.5)
    assert pidjax.reduce(pidjax.TransferFunction([-0.5, 1.0], [1.0, 1.0], 0.5)) == pidjax.FOPDT(1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="keeps 0 lag"):
        pidjax.reduce(pidjax.TransferFunction([2.0, 1.0], [1.0, 1.0], 0.5))


def test_direct_term_refused_with_an_ideal_derivative():
    calls = [
        lambda: pidjax.evaluate(GAINS[0], PLANT),
        lambda: pidjax.tune(PLANT, search=pidjax.GA(population=4, generations=2)),
        lambda: pidjax.Retuner(PLANT, loop=pidjax.Loop(delay_model=pidjax.Pade(2))),
    ]
    for call in calls:
        with pytest.raises(ValueError, match="ideal derivative the loop Kd s D is improper"):
            call()


@pytest.mark.parametrize(
    "delays, model, antiwindup, response, weights",
    [
        ((0.5, 0.503, 0.0, 0.004), "exact", "clamping", "setpoint", (1.0, 1.0)),
        ((0.503, 0.0), "exact", "back-calculation", "load", (1.0, 1.0)),
        ((0.5,), "pade", "back-calculation", "setpoint", (0.6, 0.0)),
    ],
    ids=["exact", "load", "pade-3-weights"],
)
def test_limited_loop_matches_a_step_by_step_reference(delays, model, antiwindup, response, weights):
    """Actuator limits on a proper plant: the sampled-data PID against the
    same definition written out step by step (tests/reference.py: scipy's
    matrix exponential, Simpson's rule on 128 panels per part of a step,
    bisection for the algebraic loop), the limits reached. One batch of
    plants per case, each member checked alone: behind 40 and 40.24 steps of
    delay (the output jumps inside each step, as the delayed input changes),
    0.32 of a step (not algebraic) and none (algebraic, ``g = 0.52``); on
    python-control's Pade 3, whose direct term -1 makes ``g = -0.52``, with
    setpoint weights ``b = 0.6`` and ``c = 0``. The indices within 1e-7
    (measured 2.8e-9), the samples within 1e-12 (2.6e-14)."""
    dt, substeps, horizon = 0.05, 4, 10.0
    h = dt / substeps
    load = response == "load"
    limits = (-0.8, 0.5) if load else (-0.2, 1.1)
    tracking = 0.3 if antiwindup == "back-calculation" else None
    options = OPTIONS._replace(
        output_limits=limits,
        antiwindup=antiwindup,
        tracking_time=tracking,
        setpoint_weight=weights[0],
        derivative_setpoint_weight=weights[1],
    )
    delay_model = pidjax.Exact() if model == "exact" else pidjax.Pade(3)
    loop = pidjax.Loop(delay_model, dt=dt, horizon=horizon, substeps=substeps, options=options)
    plants = pidjax.stack([pidjax.TransferFunction(NUM, DEN, delay) for delay in delays])
    found = pidjax.evaluate(GAINS[1], plants, loop=loop, response=response)
    trajectory = pidjax.simulate(GAINS[1], plants, loop=loop, response=response)
    steps = round(horizon / h)
    for k, delay in enumerate(delays):
        if model == "exact":
            realisation, reference_delay = scipy.signal.tf2ss(NUM, DEN), delay
        else:
            num, den = control.pade(delay, 3)
            realisation, reference_delay = scipy.signal.tf2ss(np.polymul(NUM, num), np.polymul(DEN, den)), 0.0
        y, expected = sampled_limited_reference(
            GAINS[1], realisation, reference_delay, h, steps, limits, FILTER, tracking, load, weights
        )
        control_output = np.asarray(trajectory.control)[k]
        assert np.isclose(control_output.max(), limits[1]) or np.isclose(control_output.min(), limits[0])
        np.testing.assert_allclose(np.asarray(trajectory.output)[k, :-1], y[::substeps], rtol=0, atol=1e-12)
        for name in INDICES:
            value = float(np.asarray(getattr(found, name))[k])
            np.testing.assert_allclose(value, expected[name], rtol=1e-7, err_msg=f"{name}, delay {delay}")


@pytest.mark.parametrize(
    "delay, model, response",
    [(0.50312, pidjax.Exact(), "setpoint"), (0.0, pidjax.Exact(), "load"), (0.5, pidjax.Pade(), "load")],
    ids=["exact", "no-delay", "pade"],
)
def test_wide_limits_converge_to_the_linear_loop(delay, model, response):
    """Limits never reached: as the internal step halves, the sampled-data
    PID's indices approach the continuous loop's (first order: the error
    halves, from at most 5.7e-3 at 20 steps per sample, measured; the delay
    of 0.50312 is no whole number of either step)."""
    plant = pidjax.TransferFunction(NUM, DEN, delay)
    linear = pidjax.evaluate(GAINS[:3], plant, loop=pidjax.Loop(model, options=OPTIONS), response=response)
    wide = OPTIONS._replace(output_limits=(-1e9, 1e9))
    errors = []
    for substeps in (20, 40):
        loop = pidjax.Loop(model, options=wide, substeps=substeps)
        digital = pidjax.evaluate(GAINS[:3], plant, loop=loop, response=response)
        errors.append(
            max(np.max(np.abs(np.asarray(getattr(digital, n)) / np.asarray(getattr(linear, n)) - 1)) for n in INDICES)
        )
    assert errors[1] < 6e-3 and 1.8 < errors[0] / errors[1] < 2.2


def test_an_ill_posed_limited_loop_is_unstable_not_nan():
    """Without a delay the sampled loop through ``D`` has a unique solution
    only while ``1 + D (Kp + Kd / (filter_time + h)) > 0``. On ``(0.2 s - 1)
    / (s + 1)`` with ``Kp = -5.5``, ``Kd = 0.03`` and ``h = 0.02`` that is
    -0.014, though the continuous loop (``1 + D Kc = 0.02``) is well posed
    and stable: the limited loop is reported unstable and penalised, its
    neighbour ``Kp = -4`` (``1 + g = 0.29``) is not."""
    plant = pidjax.TransferFunction([0.2, -1.0], [1.0, 1.0], 0.0)
    gains = np.array([[-5.5, -2.0, 0.03], [-4.0, -2.0, 0.03]])
    linear = pidjax.evaluate(gains, plant, loop=pidjax.Loop(options=OPTIONS, dt=0.02))
    assert np.all(np.asarray(linear.stable))
    loop = pidjax.Loop(options=OPTIONS._replace(output_limits=(-20.0, 20.0)), dt=0.02, substeps=1)
    found = pidjax.evaluate(gains, plant, loop=loop)
    np.testing.assert_array_equal(np.asarray(found.stable), [False, True])
    assert np.all(np.isfinite(np.asarray(found.iae)))


@pytest.mark.parametrize(
    "plant",
    [pidjax.TransferFunction([2.0, 2.0], [1.0, 1.0], DELAY), pidjax.StateSpace([[-1.0]], [1.0], [0.0], 2.0, DELAY)],
)
def test_a_static_gain_is_refused(plant):
    with pytest.raises(ValueError, match="static gain D = 2.0"):
        pidjax.evaluate(GAINS[0], plant, loop=pidjax.Loop(options=OPTIONS))


def test_tuned_on_a_proper_plant():
    """A short GA and refinement: a stable controller inside the echo limit
    (rho < 1), whose reported IAE is the evaluator's and, at the optimum the
    search found, the Runge-Kutta reference's (100 and 200 steps per delay,
    extrapolated): within 1e-6 (measured 1.7e-8, at rho = 0.73)."""
    loop = pidjax.Loop(options=OPTIONS)
    search = (pidjax.GA(population=24, generations=12), pidjax.Refine(steps=10))
    result = pidjax.tune(PLANT, "IAE", loop=loop, search=search)
    assert result.status == "ok" and result.margins["ms"] < 10.0
    assert 0.2 * (result.gains[0] + result.gains[2] / FILTER) < 1.0
    np.testing.assert_allclose(result.value, float(pidjax.evaluate(result.gains, PLANT, loop=loop).iae), rtol=1e-9)
    runs = [linear_dead_time_reference(result.gains, NUM, DEN, DELAY, loop.horizon, m, FILTER)[2] for m in (100, 200)]
    np.testing.assert_allclose(result.value, extrapolated(*runs)["iae"][0], rtol=1e-6)
    jax.clear_caches()


def test_retuner_on_a_proper_plant():
    """The Retuner with a derivative filter and a setpoint weight (given as
    an array) follows a proper plant's drifting delay on the true dead time
    (searched on its Pade surrogate): each update's value is the
    evaluator's at its gains, inside the echo limit, and the third update
    compiles nothing. The first update's optimum against the Runge-Kutta
    reference (100 and 200 steps per delay, extrapolated): within 1e-5
    (measured 9.1e-8)."""
    loop = pidjax.Loop(options=OPTIONS._replace(setpoint_weight=np.asarray(0.8)))
    retuner = pidjax.Retuner(PLANT, "IAE", loop=loop, first_generations=20)
    updates = []
    for delay in (DELAY, 0.55, 0.6):
        plant = pidjax.TransferFunction(NUM, DEN, delay)
        if len(updates) < 2:
            updates.append(retuner.update(plant))
        else:
            with compilations() as count:
                updates.append(retuner.update(plant))
            assert count[0] == 0
        gains = updates[-1]["gains"]
        assert gains is not None and 0.2 * (gains[0] + gains[2] / FILTER) < 1.0
        found = pidjax.evaluate(gains, plant, loop=loop)
        np.testing.assert_allclose(updates[-1]["value"], float(found.iae), rtol=1e-6)
    first = updates[0]["gains"]
    runs = [
        linear_dead_time_reference(first, NUM, DEN, DELAY, loop.horizon, m, FILTER, setpoint_weight=0.8)
        for m in (100, 200)
    ]
    np.testing.assert_allclose(updates[0]["value"], extrapolated(*(r[2] for r in runs))["iae"][0], rtol=1e-5)


def test_limited_tuned_optimum_matches_the_step_by_step_reference():
    """A short tuning of the IAE with actuator limits on the proper plant
    (the sampled-data PID, 4 internal steps per sample of 0.05): at the
    optimum it finds, the limits reached, the reported IAE is the step-by-step
    reference's within 1e-7 (measured 3.9e-10)."""
    limits = (-0.5, 1.5)
    loop = pidjax.Loop(dt=0.05, horizon=10.0, substeps=4, options=OPTIONS._replace(output_limits=limits))
    search = (pidjax.GA(population=16, generations=8), pidjax.Refine(steps=10))
    result = pidjax.tune(PLANT, "IAE", loop=loop, search=search)
    assert result.status == "ok"
    y, expected = sampled_limited_reference(
        result.gains, scipy.signal.tf2ss(NUM, DEN), DELAY, 0.0125, 800, limits, FILTER
    )
    control_output = np.asarray(pidjax.simulate(result.gains, PLANT, loop=loop).control)
    assert np.isclose(control_output.max(), limits[1]) or np.isclose(control_output.min(), limits[0])
    np.testing.assert_allclose(result.value, expected["iae"], rtol=1e-7)
