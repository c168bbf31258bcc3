"""The default precision is the safe one: float64 unless float32 is asked for.

In float32 every kernel integrates the deviation from the loop's
equilibrium, so a settled error keeps its digits; the indices are then
within about 1e-4 of float64 for controllers with Ms <= 3 at the default
sampling, but for ITAE at the smallest delays (7e-4 at a tuned optimum on
dfr2; experiments/float32_safety.py measures where float32 is safe). So
pidjax computes in float64 even with ``jax_enable_x64`` off, unless the
gains are float32 (or the call is traced in float32), and tuning is float64
unless ``GA(precision="float32")``.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compilations

import pidjax

PLANT = pidjax.FOPDT(1.0, 1.0, 0.01)
GAINS = np.array([[8.0, 20.0, 0.8], [6.0, 10.0, 0.5], [4.0, 6.0, 0.2]])
DFR2_LOOP = pidjax.Loop(delay_model=pidjax.DFR2())
SMALL = {"search": pidjax.GA(population=12, generations=5), "loop": DFR2_LOOP}


def test_evaluate_without_x64_is_float64_arithmetic():
    """With x64 off, float64 (numpy) gains give JAX's float32 arrays holding
    the float64 results (within float32 rounding, 1e-6); float32 gains give
    float32 arithmetic, whose ITAE here is more than 1e-5 off (rounding
    the float64 result to float32 would be 1e-7 off). A second call
    does not recompile."""
    reference = pidjax.evaluate(GAINS, PLANT, loop=pidjax.Loop(pidjax.DFR2()))
    with jax.enable_x64(False):
        default = pidjax.evaluate(GAINS, PLANT, loop=pidjax.Loop(pidjax.DFR2()))
        asked = pidjax.evaluate(GAINS.astype(np.float32), PLANT, loop=pidjax.Loop(pidjax.DFR2()))
        trajectory = pidjax.simulate(GAINS, PLANT, loop=pidjax.Loop(pidjax.DFR2()))
        margin = pidjax.margins(GAINS, PLANT, loop=pidjax.Loop(pidjax.DFR2()))
        step = pidjax.step_metrics(GAINS, PLANT, loop=pidjax.Loop(pidjax.DFR2()))
        with compilations() as count:
            pidjax.evaluate(GAINS * 1.1, PLANT, loop=pidjax.Loop(pidjax.DFR2()))
        assert count[0] == 0
    assert default.itae.dtype == asked.itae.dtype == trajectory.output.dtype == margin.ms.dtype == jnp.float32
    for name in pidjax.INDEX_NAMES:
        np.testing.assert_allclose(getattr(default, name), getattr(reference, name), rtol=1e-6)
    assert np.max(np.abs(np.asarray(asked.itae) / np.asarray(reference.itae) - 1)) > 1e-5
    np.testing.assert_allclose(margin.ms, pidjax.margins(GAINS, PLANT, loop=pidjax.Loop(pidjax.DFR2())).ms, rtol=1e-6)
    full = pidjax.step_metrics(GAINS, PLANT, loop=pidjax.Loop(pidjax.DFR2()))
    np.testing.assert_allclose(step.overshoot_percent, full.overshoot_percent, rtol=1e-6)
    np.testing.assert_allclose(
        trajectory.output, pidjax.simulate(GAINS, PLANT, loop=pidjax.Loop(pidjax.DFR2())).output, atol=1e-6
    )


def test_traced_float32_stays_float32():
    """Inside a caller's float32 trace the arithmetic is the tracer's."""
    with jax.enable_x64(False):
        traced = jax.jit(lambda g: pidjax.evaluate(g, PLANT, loop=pidjax.Loop(pidjax.DFR2())).itae)(jnp.asarray(GAINS))
        direct = pidjax.evaluate(GAINS.astype(np.float32), PLANT, loop=pidjax.Loop(pidjax.DFR2())).itae
    assert traced.dtype == jnp.float32
    np.testing.assert_allclose(traced, direct, rtol=1e-5)


def test_tuning_is_float64_whatever_the_flag():
    """tune gives the same result, bit for bit, with x64 on and off;
    GA(precision="float32") runs the GA in float32 (its value is float32's) and
    reports float64 indices of its gains (1e-9 against evaluate, as for
    float64: batches of other sizes round differently)."""
    on = pidjax.tune(PLANT, "ITAE", **SMALL)
    with jax.enable_x64(False):
        off = pidjax.tune(PLANT, "ITAE", **SMALL)
        retuned_off = pidjax.Retuner(
            PLANT, "ITAE", search=pidjax.GA(population=8, generations=20), first_generations=4, loop=DFR2_LOOP
        ).update(PLANT)
    assert np.array_equal(off.gains, on.gains) and (off.value, off.indices) == (on.value, on.indices)
    retuned_on = pidjax.Retuner(
        PLANT, "ITAE", search=pidjax.GA(population=8, generations=20), first_generations=4, loop=DFR2_LOOP
    ).update(PLANT)
    assert np.array_equal(retuned_off.pop("gains"), retuned_on.pop("gains")) and retuned_off == retuned_on
    search = dataclasses.replace(SMALL["search"], precision="float32")
    single = pidjax.tune(PLANT, "ITAE", **{**SMALL, "search": search})
    assert single.status == "ok"
    itae = float(pidjax.evaluate(np.asarray(single.gains), PLANT, loop=pidjax.Loop(pidjax.DFR2())).itae)
    np.testing.assert_allclose(single.indices["itae"], itae, rtol=1e-9)
    assert single.value != pytest.approx(itae, rel=1e-6)


# Tuned optima on FOPDT(1, 1, L), L = 0.01, 0.01, 0.1, 0.1 (ISE, ITAE each):
# pidjax.sweep([0.01, 0.1], ["ISE", "ITAE"], [0], loop=Loop(model)) in float64.
OPTIMA_DELAYS = np.array([0.01, 0.01, 0.1, 0.1])
OPTIMA = {
    "dfr2": np.array(
        [
            [80.2977, 99.3665, 0.478731],
            [75.2319, 74.9146, 0.315889],
            [8.31795, 9.94665, 0.487698],
            [7.76698, 7.45465, 0.312533],
        ]
    ),
    "pade": np.array(
        [
            [80.6364, 97.7040, 0.480356],
            [74.4511, 74.1501, 0.301421],
            [8.36500, 9.77734, 0.488216],
            [7.73586, 7.43355, 0.302386],
        ]
    ),
}


@pytest.mark.parametrize(("model", "horizon"), [("dfr2", 15.0), ("dfr2", 100.0), ("pade", 100.0), ("exact", 100.0)])
def test_float32_integrals_of_tuned_optima(model, horizon):
    """Every kernel integrates the deviation from the loop's equilibrium,
    whose error there is zero exactly: float32's indices of tuned optima
    (Ms 1.8 to 2.4) are within 1e-4 of float64's, at L = 0.01 and over 100 s
    (where a settled bias of 1e-6 had made ITAE several times too large),
    ITAE within 1e-3: at L = 0.01 its optima's tails are a mode that the
    controller's zero all but cancels, an error of 3e-7 beside states of
    order 1, which float32 reads to 6e-8 (measured 7.0e-4 for dfr2, 3.6e-4
    for Pade, 2.1e-4 for the true dead time, evaluated at the Pade optima)."""
    delay_model = {"dfr2": pidjax.DFR2(), "pade": pidjax.Pade(4), "exact": pidjax.Exact()}[model]
    loop = pidjax.Loop(delay_model, horizon=horizon)
    gains = OPTIMA["pade" if model == "exact" else model]
    reference = pidjax.evaluate(gains, pidjax.FOPDT(1.0, 1.0, OPTIMA_DELAYS), loop=loop)
    single = pidjax.evaluate(
        gains.astype(np.float32),
        pidjax.FOPDT(np.float32(1), np.float32(1), OPTIMA_DELAYS.astype(np.float32)),
        loop=loop,
    )
    assert single.itae.dtype == jnp.float32 and np.all(single.stable)
    for name in pidjax.INDEX_NAMES:
        tolerance = 1e-3 if name == "itae" else 1e-4
        np.testing.assert_allclose(getattr(single, name), getattr(reference, name), rtol=tolerance, err_msg=name)


def test_float32_output_before_the_delay_is_zero():
    """On the true dead time the float32 output is exactly 0 before the
    delay, where nothing has reached the plant (the deviation basis alone
    leaves its rounding there, -1.7e-6, which had moved the 0-95 % rise
    time's start from 0 to the delay, by 5 s); the step measures then agree
    with float64 within a sample."""
    plant = pidjax.FOPDT(1.0, 1.0, 5.0)
    gains = np.array([[0.63464206, 0.09073598, 0.7210413], [0.3362646, 0.13214417, 0.3792064]], np.float32)
    narrow = pidjax.FOPDT(*(np.float32(v) for v in plant))
    output = np.asarray(pidjax.simulate(gains, narrow).output)
    assert output.dtype == np.float32 and np.all(output[:, :500] == 0.0)
    wide, single = pidjax.step_metrics(gains.astype(np.float64), plant), pidjax.step_metrics(gains, narrow)
    for name in ("rise_time", "rise_time_10_90", "settling_time", "peak_time"):
        np.testing.assert_allclose(np.asarray(getattr(single, name)), getattr(wide, name), rtol=0, atol=0.0101)
