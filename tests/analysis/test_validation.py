"""Misuse raises ValueError naming the argument, before anything is compiled."""

import dataclasses

import numpy as np
import pytest

import pidjax
from pidjax.analysis import evaluation as _api

PLANT = pidjax.FOPDT(1.0, 1.0, 0.1)
GAINS = np.array([1.0, 1.0, 0.1])
LOOP_FIELDS = tuple(field.name for field in dataclasses.fields(pidjax.Loop))


@pytest.fixture(autouse=True)
def no_compilation(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("compiled before the arguments were checked")

    for name in ("_evaluate_flat", "_simulate_flat", "_simulate_indices_flat", "_step_metrics_flat", "_margins_flat"):
        monkeypatch.setattr(_api, name, refuse)


@pytest.mark.parametrize(
    "kwargs,argument",
    [
        ({"plant": pidjax.FOPDT(1.0, 1.0, -0.1)}, "plant.delay"),
        ({"plant": pidjax.FOPDT(1.0, 1.0, np.nan)}, "plant.delay"),
        ({"plant": pidjax.FOPDT(1.0, 1.0, np.inf)}, "plant.delay"),
        ({"plant": pidjax.FOPDT(1.0, 0.0, 0.1)}, "plant.time_constant"),
        ({"plant": pidjax.SOPDT(1.0, 1.0, -2.0, 0.1)}, "plant.time_constant_2"),
        ({"plant": pidjax.FOPDT(0.0, 1.0, 0.1)}, "plant.gain"),
        ({"plant": "not a plant"}, "plant"),
        ({"dt": 0.0}, "dt"),
        ({"dt": -0.01}, "dt"),
        ({"horizon": 0.001}, "horizon"),
        ({"gains": np.ones(2)}, "gains"),
        ({"gains": np.ones((4, 2))}, "gains"),
        ({"gains": np.array([1.0, np.nan, 0.0])}, "gains"),
        ({"convention": "textbook"}, "convention"),
        ({"delay_model": "pade7"}, "delay_model"),
        # A delay model's own argument is checked as the model is built.
        (lambda: {"delay_model": pidjax.Pade(7)}, "Pade order"),
        (lambda: {"delay_model": pidjax.Pade(0)}, "Pade order"),
        ({"options": pidjax.PIDOptions(filter_time=0.0)}, "options.filter_time"),
        ({"options": pidjax.PIDOptions(output_limits=(1.0, -1.0))}, "options.output_limits"),
        ({"options": pidjax.PIDOptions(output_limits=(-1.0, 1.0), antiwindup="none")}, "options.antiwindup"),
        ({"substeps": 0}, "substeps"),
        ({"threads": 0}, "threads"),
        ({"threads": 1.5}, "threads"),
        ({"threads": True}, "threads"),
        ({"plant": pidjax.FOPDT(1.0, 1.0, 1e-7)}, "dt"),
    ],
)
def test_evaluate_rejects(kwargs, argument):
    with pytest.raises(ValueError, match=argument.replace(".", r"\.")):
        call = {"gains": GAINS, "plant": PLANT, **(kwargs() if callable(kwargs) else kwargs)}
        loop = {name: call.pop(name) for name in LOOP_FIELDS if name in call}
        pidjax.evaluate(call.pop("gains"), call.pop("plant"), loop=pidjax.Loop(**loop), **call)


def test_other_entry_points_check_too():
    bad = pidjax.FOPDT(1.0, -1.0, 0.1)
    for fn in (pidjax.simulate, pidjax.step_metrics, pidjax.margins):
        with pytest.raises(ValueError, match="plant.time_constant"):
            fn(GAINS, bad)
    for fn in (pidjax.evaluate, pidjax.simulate, pidjax.step_metrics, pidjax.margins, pidjax.is_stable):
        with pytest.raises(ValueError, match=r"loop must be a pidjax\.Loop"):
            fn(GAINS, PLANT, loop="exact")
    for fn in (pidjax.evaluate, pidjax.simulate):
        with pytest.raises(ValueError, match="response must be one of 'setpoint', 'load'"):
            fn(GAINS, PLANT, response="step")
    with pytest.raises(ValueError, match="indices must be True or False"):
        pidjax.simulate(GAINS, PLANT, indices="integral")
    with pytest.raises(ValueError, match="plant.time_constant"):
        pidjax.simulate(GAINS, bad, indices=True)
    with pytest.raises(ValueError, match="rise_limits"):
        pidjax.step_metrics(GAINS, PLANT, rise_limits=(0.9, 0.1))
    with pytest.raises(ValueError, match="settling_band"):
        pidjax.step_metrics(GAINS, PLANT, settling_band=-0.05)
    with pytest.raises(ValueError, match="plant.delay"):
        pidjax.ultimate(pidjax.FOPDT(1.0, 1.0, 0.0))


def test_unbroadcastable_shapes():
    with pytest.raises(ValueError, match="broadcast"):
        pidjax.evaluate(np.ones((4, 3)), pidjax.FOPDT(1.0, 1.0, np.array([0.1, 0.2, 0.3])))
