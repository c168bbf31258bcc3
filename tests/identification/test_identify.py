"""Identification: the open-loop response against closed forms, known plants
recovered from noisy records, the standard errors' coverage, the optimum's
minimality, and every kind of bad data refused by name.

The records have 1000 samples where they can, so that the fits of one model
share one compiled program."""

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compilations

import pidjax
from pidjax.internal import held_response

N = 1000


def step_response(kind, params, tau):
    """Closed-form unit step responses at ``tau >= 0``."""
    if kind == "fopdt":
        k, t = params
        return k * -np.expm1(-tau / t)
    if kind == "sopdt":
        k, t1, t2 = params
        return k * (1.0 - (t1 * np.exp(-tau / t1) - t2 * np.exp(-tau / t2)) / (t1 - t2))
    if kind == "underdamped":
        k, t0, zeta = params
        wd = math.sqrt(1.0 - zeta * zeta) / t0
        decay = np.exp(-zeta * tau / t0)
        return k * (1.0 - decay * (np.cos(wd * tau) + zeta / math.sqrt(1.0 - zeta * zeta) * np.sin(wd * tau)))
    if kind == "ipdt":
        (k,) = params
        return k * tau
    if kind == "ifopdt":
        k, t = params
        return k * (tau + t * np.expm1(-tau / t))
    if kind == "direct":
        # (0.5 s^2 + s + 1) / (s + 1)^2 = 0.5 + 0.5 / (s + 1)^2
        return 1.0 - 0.5 * np.exp(-tau) * (1.0 + tau)
    raise AssertionError(kind)


COEFFICIENTS = {
    "fopdt": lambda k, t: ([k], [t, 1.0]),
    "sopdt": lambda k, t1, t2: ([k], [t1 * t2, t1 + t2, 1.0]),
    "underdamped": lambda k, t0, zeta: ([k], [t0 * t0, 2 * zeta * t0, 1.0]),
    "ipdt": lambda k: ([k], [1.0, 0.0]),
    "ifopdt": lambda k, t: ([k], [t, 1.0, 0.0]),
    "direct": lambda: ([0.5, 1.0, 1.0], [1.0, 2.0, 1.0]),
}
CASES = {
    "fopdt": (1.7, 0.8),
    "sopdt": (1.2, 2.0, 0.5),
    "underdamped": (0.9, 0.6, 0.25),
    "ipdt": (0.4,),
    "ifopdt": (0.6, 1.5),
    "direct": (),
}


def superposed(kind, params, delay, t, u):
    """The response to ``u`` held between samples as a sum of delayed steps,
    one per change of the input (the plant at rest at ``u[0]``)."""
    y = np.zeros_like(t)
    for k in range(1, t.size):
        jump = u[k] - u[k - 1]
        if jump:
            tau = t - t[k] - delay
            y += np.where(tau >= 0, jump * step_response(kind, params, np.maximum(tau, 0.0)), 0.0)
    return y


def prbs(rng, t, clock):
    """A pseudo-random binary input, switching (or not) every ``clock`` seconds."""
    bits = rng.integers(0, 2, int(t[-1] / clock) + 2)
    return bits[((t - t[0]) / clock).astype(int)].astype(float)


@pytest.mark.parametrize("kind", list(CASES))
@pytest.mark.parametrize("uniform", [True, False], ids=["uniform", "uneven"])
def test_response_against_closed_forms(kind, uniform):
    """The exact response of the fit (both of its paths) against the closed
    forms superposed, at a delay that is no whole number of samples, on a
    time axis from 0 (the response works in times since the record's
    start): to 1e-11 of the output's range."""
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 12.0, 400)
    if not uniform:
        t = np.sort(np.concatenate([[0.0], rng.uniform(0.0, 12.0, 399)]))
    u = prbs(rng, t, 0.7)
    u -= u[0]
    delay = 0.437
    num, den = COEFFICIENTS[kind](*CASES[kind])
    with jax.enable_x64(True):
        ours = np.asarray(
            jax.jit(held_response, static_argnames="uniform")(
                jnp.asarray(num), jnp.asarray(den), delay, jnp.asarray(t), jnp.asarray(u), uniform=uniform
            )
        )
    reference = superposed(kind, CASES[kind], delay, t, u)
    np.testing.assert_allclose(ours, reference, rtol=0, atol=1e-11 * np.ptp(reference))


def test_response_derivative_in_the_delay_against_differences():
    """The Jacobian the standard errors come from: the delay's derivative
    against central differences (step 1e-6, between sample crossings), to 1e-7."""
    t = np.linspace(0.0, 10.0, 300)
    u = np.where(t >= 1.0, 1.0, 0.0)
    num, den = jnp.asarray([1.2]), jnp.asarray([1.0, 2.5, 1.0])

    def response(delay):
        return held_response(num, den, delay, jnp.asarray(t), jnp.asarray(u), uniform=True)

    with jax.enable_x64(True):
        delay, h = 0.4321, 1e-6
        derivative = np.asarray(jax.jacfwd(response)(delay))
        difference = (np.asarray(response(delay + h)) - np.asarray(response(delay - h))) / (2 * h)
    np.testing.assert_allclose(derivative, difference, rtol=0, atol=1e-7)


def record(kind, params, delay, *, rng, noise, u=None, t=None, u_rest=2.0, y_rest=5.0, drift=0.0):
    """A noisy record of a known plant, on a time axis from 100 s."""
    t = np.linspace(100.0, 130.0, N) if t is None else t
    if u is None:
        u = u_rest + np.where(t >= 102.0, 1.0, 0.0) - np.where(t >= 116.0, 1.5, 0.0)
    clean = y_rest + drift * (t - t[0]) + superposed(kind, params, delay, t, u)
    return t, u, clean + noise * rng.standard_normal(t.size)


def within(fit, truth, sigmas=4.0):
    """Every true parameter within ``sigmas`` standard errors of its estimate."""
    for name, value in truth.items():
        error = fit.standard_errors[name]
        assert abs(fit.parameters[name] - value) <= sigmas * error, (name, fit.parameters[name], value, error)


@pytest.mark.parametrize(
    "model,kind,params,names",
    [
        ("fopdt", "fopdt", (1.7, 2.3), ("gain", "time_constant")),
        ("ipdt", "ipdt", (0.4,), ("gain",)),
        ("ifopdt", "ifopdt", (0.6, 1.5), ("gain", "time_constant")),
    ],
)
def test_recovers_known_plants(model, kind, params, names):
    """Two steps (up, then down past the start), offsets in both signals,
    noise 1 % of the response: the truth within 4 standard errors, the
    standard errors within 3 % of the values, the residual the noise's."""
    rng = np.random.default_rng(11)
    t, u, y = record(kind, params, 0.83, rng=rng, noise=0.01)
    fit = pidjax.identify(t, u, y, model)
    truth = dict(zip(names, params, strict=True)) | {"delay": 0.83, "output_at_rest": 5.0}
    within(fit, truth)
    for name in names:
        assert fit.standard_errors[name] <= 0.03 * abs(fit.parameters[name])
    assert fit.converged
    assert fit.residual_rms == pytest.approx(0.01, rel=0.1)
    assert fit.r_squared > 0.99
    if model == "fopdt":
        assert isinstance(fit.plant, pidjax.FOPDT)
    if model == "ipdt":
        assert isinstance(fit.plant, pidjax.IPDT)
        within(fit, {"initial_slope": 0.0})


@pytest.mark.parametrize(
    "kind,params,expected",
    [("sopdt", (1.2, 2.0, 0.5), pidjax.SOPDT), ("underdamped", (0.9, 0.6, 0.25), pidjax.TransferFunction)],
)
def test_second_order_real_and_complex_poles(kind, params, expected):
    """One ``"sopdt"`` model fits both: its time constant and damping
    (damping >= 1 for real poles), the plant an SOPDT or an underdamped
    transfer function. A PRBS input on an uneven time axis."""
    rng = np.random.default_rng(5)
    t = np.sort(np.concatenate([[100.0], rng.uniform(100.0, 130.0, N - 1)]))
    u = 2.0 + prbs(rng, t, 1.5)
    _, _, y = record(kind, params, 0.61, rng=rng, noise=0.01, u=u, t=t)
    fit = pidjax.identify(t, u, y, "sopdt")
    if kind == "sopdt":
        k, t1, t2 = params
        tau = math.sqrt(t1 * t2)
        truth = {"gain": k, "time_constant": tau, "damping": (t1 + t2) / (2 * tau)}
    else:
        truth = dict(zip(("gain", "time_constant", "damping"), params, strict=True))
    within(fit, truth | {"delay": 0.61})
    assert isinstance(fit.plant, expected)


def test_template_third_order_and_a_fixed_delay():
    """A user's structure, ``b0 / (s^3 + a2 s^2 + a1 s + a0)``, on the plant
    ``1 / (s + 1)^3`` (a PRBS): within 4 standard errors. With the delay
    fixed at its true value, the delay has no standard error."""
    rng = np.random.default_rng(8)
    t = np.linspace(100.0, 160.0, N)
    u = prbs(rng, t, 3.0)
    # 1/(s+1)^3 as the superposition of its own step response.
    step = lambda tau: 1.0 - np.exp(-tau) * (1.0 + tau + 0.5 * tau * tau)  # noqa: E731
    y = 1.0 + 0.005 * rng.standard_normal(N)
    for k in range(1, N):
        if u[k] != u[k - 1]:
            tau = t - t[k] - 0.5
            y += np.where(tau >= 0, (u[k] - u[k - 1]) * step(np.maximum(tau, 0.0)), 0.0)
    template = pidjax.Template(num=["b0"], den=[1, "a2", "a1", "a0"])
    fit = pidjax.identify(t, u, y, template)
    within(fit, {"a2": 3.0, "a1": 3.0, "a0": 1.0, "b0": 1.0, "delay": 0.5})
    fixed = pidjax.identify(t, u, y, template._replace(delay=0.5))
    assert fixed.standard_errors["delay"] is None
    assert fixed.parameters["delay"] == 0.5
    within(fixed, {"a2": 3.0, "a1": 3.0, "a0": 1.0, "b0": 1.0})
    assert isinstance(fixed.plant, pidjax.TransferFunction)


def test_standard_errors_cover_the_truth_at_their_nominal_rate():
    """Over 200 noisy step tests of one FOPDT, each parameter's 95 % interval
    (1.96 standard errors) holds the truth in 90 % to 99 % of them (the
    binomial spread of 200 draws at 95 % is 1.5 %)."""
    truth = {"gain": 1.5, "time_constant": 2.0, "delay": 0.7, "output_at_rest": 5.0}
    t = np.linspace(100.0, 120.0, N)
    u = 2.0 + np.where(t >= 101.0, 1.0, 0.0)
    clean = 5.0 + superposed("fopdt", (1.5, 2.0), 0.7, t, u)
    covered = dict.fromkeys(truth, 0)
    seeds = 200
    for seed in range(seeds):
        y = clean + 0.05 * np.random.default_rng(seed).standard_normal(N)
        fit = pidjax.identify(t, u, y, "fopdt")
        for name, value in truth.items():
            covered[name] += abs(fit.parameters[name] - value) <= 1.96 * fit.standard_errors[name]
    for name, count in covered.items():
        assert 0.90 <= count / seeds <= 0.99, (name, count)


def test_the_optimum_is_minimal():
    """The residual's sum of squares at the fit is below that at every
    parameter moved by a tenth of its standard error either way, and at
    random moves of that size (the second-order fit on a PRBS)."""
    rng = np.random.default_rng(21)
    t = np.linspace(100.0, 130.0, N)
    u = prbs(rng, t, 1.5)
    _, _, y = record("sopdt", (1.2, 2.0, 0.5), 0.61, rng=rng, noise=0.02, u=u, t=t)
    fit = pidjax.identify(t, u, y, "sopdt")

    def rss(parameters):
        moved = dataclasses.replace(fit, parameters=parameters)
        return float(np.sum((moved.predict(t, u) - y) ** 2))

    best = rss(fit.parameters)
    assert best == pytest.approx(float(np.sum((fit.fitted - y) ** 2)), rel=1e-12)
    moves = []
    for name in fit.parameters:
        for sign in (-1, 1):
            moves.append({name: sign * 0.1 * fit.standard_errors[name]})
    for _ in range(10):
        moves.append({k: 0.1 * fit.standard_errors[k] * rng.standard_normal() for k in fit.parameters})
    for move in moves:
        moved = {k: v + move.get(k, 0.0) for k, v in fit.parameters.items()}
        assert rss(moved) > best, move


def test_a_clean_single_step_is_fitted_exactly():
    """A clean single step (no noise): the fit is the plant to 1e-6."""
    t = np.linspace(0.0, 20.0, N)
    u = np.where(t >= 1.0, 1.0, 0.0)
    y = superposed("fopdt", (2.0, 1.5), 0.7, t, u)
    fit = pidjax.identify(t, u, y, "fopdt")
    assert fit.parameters["gain"] == pytest.approx(2.0, rel=1e-6)
    assert fit.parameters["time_constant"] == pytest.approx(1.5, rel=1e-6)
    assert fit.parameters["delay"] == pytest.approx(0.7, rel=1e-6)


def test_second_record_of_the_same_length_compiles_nothing():
    rng = np.random.default_rng(0)
    t, u, y = record("fopdt", (1.0, 1.0), 0.5, rng=rng, noise=0.01)
    pidjax.identify(t, u, y)
    with compilations() as count:
        pidjax.identify(t[:-3], u[:-3], 2.0 * y[:-3])
    assert count[0] == 0


def test_result_writes_reads_plots_and_predicts(tmp_path):
    """The JSON file's plant is the fitted one; ``predict`` on the record is
    the fitted output; the plot has the output, residual and input axes."""
    rng = np.random.default_rng(2)
    t, u, y = record("ifopdt", (0.6, 1.5), 0.83, rng=rng, noise=0.01)
    fit = pidjax.identify(t, u, y, "ifopdt")
    path = fit.save(tmp_path / "fit.json")
    data = json.loads(path.read_text())
    assert data["model"] == "ifopdt" and data["plant"]["type"] == "TransferFunction"
    loaded = pidjax.load_plant(path)
    np.testing.assert_array_equal(loaded.den, fit.plant.den)
    assert loaded.delay == fit.plant.delay
    np.testing.assert_allclose(fit.predict(t, u), fit.fitted, rtol=1e-12)
    figure = fit.plot()
    assert len(figure.axes) == 3
    np.testing.assert_array_equal(figure.axes[0].lines[1].get_ydata(), fit.fitted)
    assert "ifopdt" in str(fit) and "delay" in str(fit) and "  plant: TransferFunction(num [" in str(fit)


def _step_test():
    t = np.linspace(0.0, 20.0, 200)
    u = np.where(t >= 2.0, 1.0, 0.0)
    y = superposed("fopdt", (1.0, 1.0), 0.5, t, u) + 0.01 * np.random.default_rng(0).standard_normal(200)
    return t, u, y


@pytest.mark.parametrize(
    "change,message",
    [
        (lambda t, u, y: (t, u, np.where(np.arange(200) == 17, np.nan, y)), r"y must be finite: y\[17\] is nan"),
        (lambda t, u, y: (np.where(np.arange(200) == 3, np.inf, t), u, y), r"t must be finite: t\[3\] is inf"),
        (lambda t, u, y: (t, np.ones(200), y), "u is constant .*no excitation"),
        (lambda t, u, y: (t, u, np.full(200, 2.0)), "y is constant"),
        (lambda t, u, y: (t[:8], u[:8], y[:8]), "too short: 8 samples"),
        (lambda t, u, y: (t[::-1], u, y), "t must increase strictly"),
        (lambda t, u, y: (t, u[:-1], y), "one entry per sample"),
        (lambda t, u, y: (t, u[None], y), "u must be one-dimensional"),
        (lambda t, u, y: (t, np.where(t >= t[-4], 1.0, 0.0), y), "input first changes at t = .*leaving 4 samples"),
        (
            lambda t, u, y: (t, u, 0.01 * np.random.default_rng(1).standard_normal(200)),
            "does not respond to u within the record.*too short for the delay",
        ),
        (lambda t, u, y: (t, ["a"] * 200, y), "u must be a sequence of real numbers"),
    ],
    ids=[
        "nan",
        "inf",
        "no-excitation",
        "constant-y",
        "short",
        "decreasing",
        "lengths",
        "2d",
        "late-step",
        "no-response",
        "strings",
    ],
)
def test_bad_data_refused_by_name(change, message):
    t, u, y = change(*_step_test())
    with pytest.raises(ValueError, match=message):
        pidjax.identify(t, u, y)


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"model": "arx"}, "model must be one of 'fopdt', 'sopdt', 'ipdt', 'ifopdt' or a pidjax.Template"),
        ({"model": pidjax.Template(num=["b"], den=["a", "c"])}, "one fixed non-zero coefficient"),
        ({"model": pidjax.Template(num=[1.0], den=[1, "a"])}, "one fitted coefficient at least"),
        ({"model": pidjax.Template(num=["b", "b"], den=[1, "a"])}, "appears twice"),
        ({"model": pidjax.Template(num=["b"] * 3, den=[1, "a"])}, "num must have 1 to 2 entries"),
        ({"model": pidjax.Template(num=["b"], den=[1, "a"], start=(("x", 1),))}, "not among the template's names"),
        ({"model": pidjax.Template(num=["b"], den=[1, 0, 0])}, "one pole at the origin at most"),
        ({"model": pidjax.Template(num=["b"], den=[1, "a"], delay=-1)}, "Template.delay must be None"),
        ({"model": pidjax.Template(num=["b"], den=[0, "a", 1])}, "leading coefficient must be a name or a non-zero"),
        ({"model": pidjax.Template(num=["b"], den=[1, "a"], delay=30.0)}, "Template.delay = 30.0 leaves no response"),
        ({"iterations": 0}, "iterations must be an integer >= 1"),
        ({"max_delay": -1.0}, "max_delay must be > 0"),
    ],
)
def test_bad_arguments_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        pidjax.identify(*_step_test(), **kwargs)


def test_templates_differing_in_a_fixed_coefficient_compile_their_own_fits():
    """``(k s + 1) / (s^2 + a s + 1)`` and ``(s + k) / (s^2 + a s + 1)``: a
    coefficient fitted in one where the other fixes it to the same index's
    value. Each fit's output is its own model's (its ``predict``)."""
    rng = np.random.default_rng(4)
    t = np.linspace(0.0, 30.0, N)
    u = prbs(rng, t, 1.5)
    y = superposed("underdamped", (0.9, 1.0, 0.5), 0.3, t, u) + 0.01 * rng.standard_normal(N)
    for template in (pidjax.Template(["k", 1], [1, "a", 1]), pidjax.Template([1, "k"], [1, "a", 1])):
        fit = pidjax.identify(t, u, y, template)
        np.testing.assert_allclose(fit.predict(t, u), fit.fitted, rtol=1e-9, atol=1e-12)


def test_template_integrator_with_a_free_pole_and_a_free_constant():
    """``b / (s^2 + a s)`` (an integrator and a free pole) fits the FOPDT
    with an integrator, ``0.6 / (s (1.5 s + 1))``: ``a = 1 / 1.5``, ``b =
    0.4``, with a drift; ``k / (s + a0)`` has a free constant term, so no
    integrator and no drift."""
    rng = np.random.default_rng(6)
    t, u, y = record("ifopdt", (0.6, 1.5), 0.83, rng=rng, noise=0.01, drift=0.02)
    fit = pidjax.identify(t, u, y, pidjax.Template(["b"], [1, "a", 0]))
    within(fit, {"a": 1 / 1.5, "b": 0.4, "delay": 0.83, "initial_slope": 0.02})
    t, u, y = record("fopdt", (1.7, 2.3), 0.83, rng=rng, noise=0.01)
    fit = pidjax.identify(t, u, y, pidjax.Template(["k"], [1, "a0"]))
    assert "initial_slope" not in fit.parameters
    within(fit, {"a0": 1 / 2.3, "k": 1.7 / 2.3, "delay": 0.83})


def test_integrating_plant_off_balance_and_a_direct_term_with_a_fixed_delay():
    """An IPDT whose record starts drifting (its input off balance): the
    drift within 4 standard errors. A plant with a direct term, ``(0.5 s^2 +
    s + 1) / (s + 1)^2``, as ``(b2 s^2 + b1 s + b0) / (s^2 + a1 s + a0)``
    with its delay fixed (0 and 0.45 s)."""
    rng = np.random.default_rng(9)
    t, u, y = record("ipdt", (0.4,), 0.83, rng=rng, noise=0.01, drift=-0.03)
    fit = pidjax.identify(t, u, y, "ipdt")
    within(fit, {"gain": 0.4, "delay": 0.83, "initial_slope": -0.03})
    template = pidjax.Template(["b2", "b1", "b0"], [1, "a1", "a0"])
    truth = {"b2": 0.5, "b1": 1.0, "b0": 1.0, "a1": 2.0, "a0": 1.0}
    for delay in (0.0, 0.45):
        t = np.linspace(100.0, 130.0, N)
        u = 2.0 + prbs(rng, t, 1.0)
        _, _, y = record("direct", (), delay, rng=rng, noise=0.01, u=u, t=t)
        fit = pidjax.identify(t, u, y, template._replace(delay=delay))
        within(fit, truth)


def test_input_switching_every_sample_and_samples_far_apart():
    """A PRBS that may switch at every sample on a plant whose time constant
    is one sample (the differences are then mostly the response's, not
    noise: the fit still runs); and an underdamped plant on a time axis of
    1000 s per sample, whose damping (no unit) keeps its own bounds."""
    rng = np.random.default_rng(12)
    t = np.arange(N, dtype=float)
    u = rng.integers(0, 2, N).astype(float)
    _, _, y = record("fopdt", (1.0, 1.0), 2.5, rng=rng, noise=0.01, u=u, t=t)
    within(pidjax.identify(t, u, y), {"gain": 1.0, "time_constant": 1.0, "delay": 2.5})
    t = 1000.0 * np.arange(N, dtype=float)
    u = 2.0 + np.where(t >= 20000.0, 1.0, 0.0)
    _, _, y = record("underdamped", (0.9, 6000.0, 0.25), 6100.0, rng=rng, noise=0.005, u=u, t=t)
    fit = pidjax.identify(t, u, y, "sopdt")
    within(fit, {"gain": 0.9, "time_constant": 6000.0, "damping": 0.25, "delay": 6100.0})


def test_pure_noise_is_refused_however_long():
    """200 000 samples of noise after a step of the input: no response (the
    F statistic of the fit against the output's mean is below 10)."""
    rng = np.random.default_rng(13)
    t = np.linspace(0.0, 100.0, 200_000)
    u = np.where(t >= 1.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="does not respond to u within the record: the fitted plant explains"):
        pidjax.identify(t, u, 0.01 * rng.standard_normal(t.size))
