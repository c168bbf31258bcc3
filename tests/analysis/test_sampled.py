"""A controller with a sample time of its own: the discrete PID's difference
equations against python-control's discretisations, the sampled loop's
simulation against a step-by-step reference and against the controller run
on its own measurements, its stability verdict against the closed-loop
roots and its margins against python-control's discrete margins (the
plant's pulse transfer function in closed form, the delay a fraction of a
sample included), and its convergence to the continuous loop."""

import json
import math

import control
import numpy as np
import pytest
import scipy.signal
from conftest import compilations, sampled_options
from reference import sampled_limited_reference

import pidjax
from pidjax.scale.checkpoint import tuning_from_record, tuning_record

INDICES = ("ise", "iae", "itae", "itse")
GAINS = np.array([3.0, 4.0, 0.2])
METHODS = [("forward", "backward"), ("backward", "tustin"), ("tustin", "tustin"), ("tustin", "forward")]


def continuous_pid(gains, filter_time):
    kp, ki, kd = gains
    return control.tf([kp], [1]) + control.tf([ki], [1, 0]) + control.tf([kd, 0], [filter_time, 1])


@pytest.mark.parametrize("method", ["forward", "backward", "tustin"])
def test_difference_equations_against_python_control(method):
    """One method for both terms is the substitution of ``s`` in the whole
    ``C(s)``: python-control's ``sample_system`` (euler, backward_diff,
    tustin) gives the same controller, to 1e-12 on the unit circle."""
    ts, tf = 0.05, 0.04
    options = pidjax.PIDOptions(filter_time=tf)
    controller = pidjax.discretize(GAINS, ts, options, method=method)
    _, num_y, den = controller.transfer_function()
    ours = control.tf(num_y, den, ts)
    name = {"forward": "euler", "backward": "backward_diff", "tustin": "tustin"}[method]
    theirs = control.sample_system(continuous_pid(GAINS, tf), ts, method=name)
    z = np.exp(1j * np.linspace(0.05, math.pi, 40))
    np.testing.assert_allclose(ours(z), theirs(z), rtol=1e-12)


def test_positional_and_velocity_forms_and_the_setpoint_channel():
    """Unsaturated, the velocity form outputs the positional form's
    sequence; the transfer function's setpoint channel (weights b and c)
    gives both, for a measured sequence and a moving setpoint."""
    options = pidjax.PIDOptions(filter_time=0.03, setpoint_weight=0.6, derivative_setpoint_weight=0.3)
    rng = np.random.default_rng(0)
    r, y = np.cumsum(rng.standard_normal(200)) * 0.1, rng.standard_normal(200)
    for integral, derivative in METHODS:
        o = options._replace(integral_method=integral, derivative_method=derivative)
        positional = pidjax.discretize(GAINS, 0.05, o).run(r, y)
        velocity = pidjax.discretize(GAINS, 0.05, o, form="velocity").run(r, y)
        np.testing.assert_allclose(velocity, positional, rtol=0, atol=1e-10)
        num_r, num_y, den = pidjax.discretize(GAINS, 0.05, o).transfer_function()
        filtered = scipy.signal.lfilter(num_r, den, r) - scipy.signal.lfilter(num_y, den, y)
        np.testing.assert_allclose(filtered, positional, rtol=0, atol=1e-9)


PLANT = pidjax.FOPDT(1.0, 1.0, 0.137)


@pytest.mark.parametrize("integral,derivative", METHODS)
@pytest.mark.parametrize(
    "limits,antiwindup", [(None, "clamping"), ((-0.5, 2.2), "clamping"), ((-0.5, 2.2), "back-calculation")]
)
def test_simulation_runs_the_discrete_controller(integral, derivative, limits, antiwindup):
    """The loop simulated with ``sample_time`` holds exactly the outputs that
    the :class:`pidjax.DiscretePID` computes from the loop's own measured
    samples (to 1e-12): its methods, limits, anti-windup and weights; the
    delay 0.137 s is 2.74 samples, the plant integrated on 8 steps per sample."""
    options = sampled_options(integral, derivative, limits, antiwindup)
    loop = pidjax.Loop(dt=0.05, horizon=6.0, substeps=8, options=options)
    trajectory = pidjax.simulate(GAINS[None], PLANT, loop=loop)
    y, u = np.asarray(trajectory.output)[0], np.asarray(trajectory.control)[0]
    if limits is not None:
        assert np.isclose(u.max(), limits[1])
    np.testing.assert_allclose(pidjax.discretize(GAINS, 0.05, options).run(1.0, y), u, rtol=0, atol=1e-12)


@pytest.mark.parametrize("limits", [(-1e9, 1e9), (-0.5, 2.2)], ids=["linear", "limited"])
@pytest.mark.parametrize("plant", ["fopdt", "proper"])
def test_indices_against_the_step_by_step_reference(limits, plant):
    """The indices of the continuous output under the sampled controller
    (forward integral, backward derivative, clamping) against the
    step-by-step reference at the controller's step (scipy's matrix
    exponential, Simpson's rule on 128 panels per part of a step, |e| by
    trapezoids): to 1e-7, the reference's own accuracy.
    On a plant with a direct term without delay (the algebraic loop) too."""
    ts = 0.05
    if plant == "fopdt":
        model, realisation, delay = PLANT, ([[-1.0]], [[1.0]], [[1.0]], [[0.0]]), 0.137
    else:
        model = pidjax.TransferFunction([0.5, 1.0], [1.0, 1.0], 0.0)
        realisation, delay = scipy.signal.tf2ss([0.5, 1.0], [1.0, 1.0]), 0.0
    options = pidjax.PIDOptions(filter_time=0.03, sample_time=ts, output_limits=limits)
    loop = pidjax.Loop(dt=ts, horizon=6.0, substeps=4, options=options)
    found = pidjax.evaluate(GAINS[None], model, loop=loop)
    trajectory = pidjax.simulate(GAINS[None], model, loop=loop)
    y, expected = sampled_limited_reference(GAINS, realisation, delay, ts, 120, limits, 0.03)
    np.testing.assert_allclose(np.asarray(trajectory.output)[0, :-1], y, rtol=0, atol=1e-12)
    for name in INDICES:
        np.testing.assert_allclose(float(np.asarray(getattr(found, name))[0]), expected[name], rtol=1e-7)


def test_tuned_sampled_optimum_against_the_step_by_step_reference():
    """Where the optimiser stops, on the limited sampled loop: the tuned IAE
    against the step-by-step reference at its gains (to 1e-7), not only
    against the evaluator that tuned it."""
    options = pidjax.PIDOptions(filter_time=0.03, sample_time=0.05, output_limits=(-0.5, 2.2))
    loop = pidjax.Loop(dt=0.05, horizon=6.0, substeps=4, options=options)
    result = pidjax.tune(PLANT, "IAE", loop=loop, search=(pidjax.GA(8, 3), pidjax.Refine(steps=20)))
    _, expected = sampled_limited_reference(
        result.gains, ([[-1.0]], [[1.0]], [[1.0]], [[0.0]]), 0.137, 0.05, 120, (-0.5, 2.2), 0.03
    )
    np.testing.assert_allclose(result.value, expected["iae"], rtol=1e-7)


def fopdt_pulse(ts, delay, time_constant=1.0, gain=1.0):
    """The FOPDT's pulse transfer function with the delay ``(m + f) ts``
    (Astrom and Wittenmark): ``(b0 z + b1) / (z^(m+1) (z - a))``."""
    m = math.floor(delay / ts + 1e-12)
    f = delay / ts - m
    a = math.exp(-ts / time_constant)
    late = math.exp(-(1 - f) * ts / time_constant)
    b0, b1 = gain * (1 - late), gain * (late - a)
    den = np.polymul(np.concatenate([[1.0], np.zeros(m + 1)]), [1.0, -a])
    return control.tf([b0, b1], den, ts)


@pytest.mark.parametrize("delay", [0.2, 0.137], ids=["whole", "fraction"])
@pytest.mark.parametrize("integral,derivative", METHODS[:3])
def test_verdict_and_margins_against_the_discrete_loop(delay, integral, derivative):
    """The verdict across the edge of stability (the whole controller scaled
    from 0.5 to 5 in 251 steps) against the closed-loop roots of ``C(z)
    G(z)``, every one; the gain and phase margins, the crossover
    frequencies (to 1e-8) and Ms (to 1e-6, against a grid of 200 000
    frequencies) against python-control on the same discrete loop."""
    ts = 0.1
    options = pidjax.PIDOptions(
        filter_time=0.06, sample_time=ts, integral_method=integral, derivative_method=derivative
    )
    loop = pidjax.Loop(dt=0.05, horizon=5.0, options=options)
    plant = pidjax.FOPDT(1.0, 1.0, delay)
    pulse = fopdt_pulse(ts, delay)
    scales = np.linspace(0.5, 5.0, 251)
    gains = GAINS[None] * scales[:, None] * np.array([1.0, 0.6, 0.5])
    verdict = np.asarray(pidjax.is_stable(gains, plant, loop=loop))
    roots = []
    for g in gains:
        _, num, den = pidjax.discretize(g, ts, options).transfer_function()
        closed = control.feedback(control.tf(num, den, ts) * pulse, 1)
        roots.append(np.max(np.abs(control.poles(closed))) < 1)
    assert (~verdict).any() and verdict.any()
    np.testing.assert_array_equal(verdict, roots)
    g = gains[40]
    margins = pidjax.margins(g[None], plant, loop=loop)
    _, num, den = pidjax.discretize(g, ts, options).transfer_function()
    open_loop = control.tf(num, den, ts) * pulse
    gm, pm, _, wpc, wgc, _ = control.stability_margins(open_loop)
    np.testing.assert_allclose(float(margins.gain_margin[0]), gm, rtol=1e-8)
    np.testing.assert_allclose(float(margins.phase_margin[0]), pm, rtol=1e-8)
    np.testing.assert_allclose(float(margins.gain_crossover_frequency[0]), wgc, rtol=1e-8)
    np.testing.assert_allclose(float(margins.phase_crossover_frequency[0]), wpc, rtol=1e-8)
    w = np.linspace(1e-4, math.pi / ts, 200_000)
    ms = np.max(np.abs(1.0 / (1.0 + open_loop(np.exp(1j * w * ts)))))
    np.testing.assert_allclose(float(margins.ms[0]), ms, rtol=1e-6)


# python-control's stability_margins divides by zero on its way (its own affair).
@pytest.mark.filterwarnings("ignore:divide by zero:RuntimeWarning", "ignore:invalid value:RuntimeWarning")
@pytest.mark.parametrize("delay", [0.0, 0.5], ids=["none", "one sample"])
def test_gain_margin_at_the_nyquist_frequency(delay):
    """A PI on a lag whose sampled loop crosses -180 degrees at the Nyquist
    frequency pi / Ts (no delay at Ts = 0.5 s; the delay of one sample
    crosses below it): the gain margin there, not an infinite one. Against
    python-control's discrete loop: ``-1 / L(-1)`` evaluated by it where
    the crossover is the Nyquist frequency (its ``stability_margins``
    returns 4e-15 there), its ``stability_margins`` otherwise (to 1e-8)."""
    ts, gains = 0.5, np.array([1.5, 1.0, 0.0])
    loop = pidjax.Loop(dt=0.05, horizon=10.0, options=pidjax.PIDOptions(sample_time=ts))
    margins = pidjax.margins(gains[None], pidjax.FOPDT(1.0, 1.0, delay), loop=loop)
    _, num, den = pidjax.discretize(gains, ts).transfer_function()
    open_loop = control.tf(num, den, ts) * fopdt_pulse(ts, delay)
    if delay == 0.0:
        gm, wpc = -1.0 / float(np.real(open_loop(-1.0))), math.pi / ts
    else:
        gm, _, _, wpc, _, _ = control.stability_margins(open_loop)
    np.testing.assert_allclose(float(margins.gain_margin[0]), gm, rtol=1e-8)
    np.testing.assert_allclose(float(margins.phase_crossover_frequency[0]), wpc, rtol=1e-8)


def test_the_sampled_loop_converges_to_the_continuous_one():
    """As the sample time halves from L / 4 to L / 32 (L = 0.2), every index
    of the sampled loop approaches the continuous loop's: the error at
    least 1.6 times smaller at each halving (first order), below 1.5 % at
    L / 32 (forward integral, backward derivative; Tustin's second order:
    at least 3 times smaller, below 0.1 %)."""
    plant = pidjax.FOPDT(1.0, 1.0, 0.2)
    options = pidjax.PIDOptions(filter_time=0.02)
    continuous = pidjax.evaluate(GAINS[None], plant, loop=pidjax.Loop(dt=0.00625, options=options))
    for (integral, derivative), factor, last in ((("forward", "backward"), 1.6, 0.015), (("tustin",) * 2, 3.0, 1e-3)):
        errors = []
        for ts in (0.05, 0.025, 0.0125, 0.00625):
            sampled = options._replace(sample_time=ts, integral_method=integral, derivative_method=derivative)
            found = pidjax.evaluate(GAINS[None], plant, loop=pidjax.Loop(dt=0.00625, options=sampled))
            errors.append(max(abs(float(getattr(found, n)[0]) / float(getattr(continuous, n)[0]) - 1) for n in INDICES))
        assert all(a >= factor * b for a, b in zip(errors, errors[1:], strict=False)), errors
        assert errors[-1] < last, errors


def test_bumpless_change_of_gains_and_tuning_discretize():
    """At the sample where new gains take over, the new controller outputs
    what the old one would have (positional and velocity forms); a tuning
    discretises with its own setpoint weight."""
    rng = np.random.default_rng(1)
    y = rng.standard_normal(50)
    options = pidjax.PIDOptions(filter_time=0.03, setpoint_weight=0.5)
    for form in ("positional", "velocity"):
        old = pidjax.discretize(GAINS, 0.05, options, form=form)
        new = pidjax.discretize(
            GAINS * np.array([1.5, 0.7, 2.0]), 0.05, options._replace(setpoint_weight=0.9), form=form
        )
        state = old.initial_state()
        for k in range(20):
            _, state = old.update(state, 1.0, y[k])
        expected, _ = old.update(state, 1.0, y[20])
        switched, _ = new.update(old.bumpless(new, state, 1.0, y[20]), 1.0, y[20])
        assert switched == pytest.approx(expected, abs=1e-12)
    at_rest = pidjax.discretize(GAINS, 0.05, options).initial_state(setpoint=2.0, measurement=1.5, output=0.7)
    assert pidjax.discretize(GAINS, 0.05, options).update(at_rest, 2.0, 1.5)[0] == pytest.approx(0.7, abs=1e-12)
    tuned = pidjax.tune(
        PLANT,
        "IAE",
        search=pidjax.GA(6, 2),
        goal=pidjax.Goal(tune_setpoint_weight=True),
        loop=pidjax.Loop(options=options),
    )
    controller = tuned.discretize(0.05, options, method="tustin")
    assert controller.setpoint_weight == tuned.setpoint_weight and controller.integral_method == "tustin"
    np.testing.assert_array_equal([controller.kp, controller.ki, controller.kd], tuned.gains)


def test_second_call_compiles_nothing_and_tune_takes_a_sample_time():
    options = pidjax.PIDOptions(filter_time=0.03, sample_time=0.05, integral_method="tustin")
    loop = pidjax.Loop(dt=0.05, horizon=6.0, options=options)
    pidjax.evaluate(GAINS[None], PLANT, loop=loop)
    with compilations() as count:
        pidjax.evaluate(GAINS[None] * 1.1, PLANT, loop=loop)
    assert count[0] == 0
    result = pidjax.tune(PLANT, "IAE", loop=loop, goal=pidjax.Goal(constraints={"ms": 1.6}), search=pidjax.GA(8, 3))
    found = pidjax.evaluate(result.gains[None], PLANT, loop=loop)
    assert result.value == pytest.approx(float(found.iae[0]), rel=1e-9)
    assert result.margins["ms"] == pytest.approx(float(pidjax.margins(result.gains[None], PLANT, loop=loop).ms[0]))
    # The tuning keeps the controller it tuned: discretize() is that one, and
    # its control sequence the simulated loop's.
    controller = result.discretize()
    assert (controller.sample_time, controller.filter_time, controller.integral_method) == (0.05, 0.03, "tustin")
    trajectory = pidjax.simulate(result.gains[None], PLANT, loop=loop)
    y, u = np.asarray(trajectory.output)[0], np.asarray(trajectory.control)[0]
    np.testing.assert_allclose(controller.run(1.0, y), u, rtol=0, atol=1e-12)
    assert result.discretize(filter_time=0.08).filter_time == 0.08
    again = tuning_from_record(json.loads(json.dumps(tuning_record(result))))
    assert again.options == result.options
    with pytest.raises(ValueError, match="sample_time is required: this controller was tuned continuous"):
        pidjax.tune(PLANT, "IAE", search=pidjax.GA(4, 1)).discretize()


def test_sweep_tunes_the_sampled_loop():
    """A sweep over delays with a sampled controller (a whole number of
    samples and a fraction of one): each tuned value is the evaluator's on
    the sampled loop, and each tuning discretises to the controller it tuned."""
    options = pidjax.PIDOptions(filter_time=0.03, sample_time=0.05, derivative_method="tustin")
    loop = pidjax.Loop(dt=0.05, horizon=6.0, options=options)
    table = pidjax.sweep([0.1, 0.137], ["IAE"], 1, loop=loop, search=pidjax.GA(8, 3))
    for result, delay in zip(table.results, (0.1, 0.137), strict=True):
        found = pidjax.evaluate(result.gains[None], pidjax.FOPDT(1.0, 1.0, delay), loop=loop)
        assert result.value == pytest.approx(float(found.iae[0]), rel=1e-9)
        controller = result.discretize()
        assert (controller.sample_time, controller.derivative_method) == (0.05, "tustin")


@pytest.mark.parametrize(
    "options,loop,message",
    [
        ({"sample_time": -0.1}, {}, "options.sample_time must be None or a number > 0"),
        ({"sample_time": "fast"}, {}, "options.sample_time must be None or a number > 0"),
        ({"sample_time": 0.01 * math.pi}, {"dt": 0.01}, "must have a common internal step"),
        ({"sample_time": 0.05, "derivative_method": "tustin"}, {}, "needs a derivative filter"),
        ({"sample_time": 0.05, "derivative_method": "euler"}, {}, "options.derivative_method must be one of"),
        (
            {"sample_time": 0.05, "filter_time": 0.02, "derivative_method": "forward"},
            {},
            "filter_time > sample_time / 2",
        ),
        ({"sample_time": 0.05}, {"dt": 0.02, "substeps": 3}, "Loop.substeps = 3 must be a multiple of 2"),
        # Limited but not sampled, the methods apply at the internal step h.
        (
            {"filter_time": 0.001, "output_limits": (-1.0, 1.0), "derivative_method": "forward"},
            {"substeps": 1},
            r"needs filter_time > h / 2 = 0.005 .* h = Loop.dt / Loop.substeps = 0.01",
        ),
    ],
)
def test_misuse_is_refused_by_name(options, loop, message):
    loop = pidjax.Loop(options=pidjax.PIDOptions(**options), **loop)
    with pytest.raises(ValueError, match=message):
        pidjax.evaluate(GAINS[None], PLANT, loop=loop)


def test_discretize_misuse_and_the_retuner():
    with pytest.raises(ValueError, match="gains must be three finite numbers"):
        pidjax.discretize([1.0, 2.0], 0.1)
    with pytest.raises(ValueError, match="sample_time must be > 0"):
        pidjax.discretize(GAINS, 0.0)
    with pytest.raises(ValueError, match="form must be one of"):
        pidjax.discretize(GAINS, 0.1, form="incremental")
    with pytest.raises(ValueError, match="method must be one of"):
        pidjax.discretize(GAINS, 0.1, method="zoh")
    with pytest.raises(ValueError, match="'tustin' form needs a derivative filter"):
        pidjax.discretize(GAINS, 0.1, method="tustin")
    loop = pidjax.Loop(options=pidjax.PIDOptions(sample_time=0.05))
    with pytest.raises(ValueError, match="sample_time must be None for the Retuner"):
        pidjax.Retuner(PLANT, "IAE", loop=loop)
