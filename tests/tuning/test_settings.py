"""The settings objects: each checks itself when it is made, in one
readable line naming the field; tune, sweep and pareto take only them; the
progress of a call goes to that call's callable, and a new callable
compiles nothing."""

import dataclasses
import re
import threading

import numpy as np
import optax
import pytest
from conftest import compilations

import pidjax
from pidjax import DFR2, GA, Exact, Goal, Loop, Pade, Refine

PLANT = pidjax.FOPDT(1.0, 1.0, 0.2)
TINY = GA(population=8, generations=3)
MODELS = re.escape("delay_model must be pidjax.Exact()")

BAD = [
    (lambda: Pade(7), "Pade order must be an integer from 1 to 6"),
    (lambda: Pade(True), "Pade order"),
    (lambda: Loop(delay_model="exact"), "Loop.delay_model must be pidjax.Exact"),
    (lambda: Loop(convention="trapezoid"), "Loop.convention must be one of"),
    (lambda: Loop(dt=0.0), "Loop.dt must be a positive finite number"),
    (lambda: Loop(dt=0.1, horizon=0.05), "Loop.horizon must be at least dt"),
    (lambda: Loop(options={"filter_time": 0.1}), "Loop.options must be None or a pidjax.PIDOptions"),
    (lambda: Goal(objective="disturbance"), "Goal.objective must be one of"),
    (lambda: Goal(load_weight=0.0), r"Goal.load_weight must be a number in \(0, 1000\]"),
    (lambda: Goal(load_weight=True), "Goal.load_weight"),
    (lambda: Goal(constraints=[("ms", 1.4)]), "Goal.constraints must be a dict"),
    (lambda: Goal(objective="load", tune_setpoint_weight=True), "Goal.tune_setpoint_weight=True needs objective"),
    (lambda: Goal(tune_setpoint_weight=1), "Goal.tune_setpoint_weight must be True or False"),
    (lambda: GA(population=1), "GA.population must be an integer >= 2"),
    (lambda: GA(generations=0), "GA.generations must be an integer >= 1"),
    (lambda: GA(encoding="binary"), "GA.encoding must be one of"),
    (lambda: GA(warm_start="yes"), "GA.warm_start must be True or False"),
    (lambda: GA(operators={"mutation": 3}), "GA.operators: unknown operator 'mutation'"),
    (lambda: GA(selection_pressure=1.0), r"GA.selection_pressure must be in \(0, 1\)"),
    (lambda: GA(non_uniform_shape=float("inf")), "GA.non_uniform_shape must be positive and finite"),
    (lambda: GA(bounds="tight"), "GA.bounds must be one of 'auto'"),
    (lambda: GA(bounds=[[0.1, 0.1], [1.0, 1.0]]), r"GA.bounds must be 'auto' or finite numbers \[lower, upper\]"),
    (lambda: GA(bounds=[[0.1, 0.1, np.nan], [1.0, 1.0, 1.0]]), "GA.bounds must be 'auto' or finite numbers"),
    (lambda: Loop(substeps=0), "Loop.substeps must be an integer >= 1"),
    (lambda: Loop(max_delay=-0.1), "Loop.max_delay must be None or a finite number >= 0"),
    (lambda: Refine(steps=0), "Refine.steps must be an integer >= 1"),
    (lambda: GA(precision="double"), "GA.precision must be one of 'float64', 'float32'"),
    (lambda: GA(precision=None), "GA.precision must be one of 'float64', 'float32'"),
    (lambda: Refine(optimizer="adam"), "Refine.optimizer must be an optax.GradientTransformation"),
]


@pytest.mark.parametrize(("make", "message"), BAD, ids=[m.split(" ")[0] for _, m in BAD])
def test_a_setting_checks_itself_when_made(make, message):
    with pytest.raises(ValueError, match=message) as error:
        make()
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: pidjax.tune(PLANT, loop="paper"), "loop must be a pidjax.Loop"),
        (lambda: pidjax.tune(PLANT, goal={"objective": "load"}), "goal must be a pidjax.Goal"),
        (lambda: pidjax.tune(PLANT, search=Refine()), r"search must be GA\(...\) or \(GA\(...\), Refine\(...\)\)"),
        (lambda: pidjax.tune(PLANT, search=(TINY, TINY)), "search must be GA"),
        (lambda: pidjax.tune(PLANT, search=(TINY, Refine(), Refine())), "search must be GA"),
        (lambda: pidjax.sweep([0.1], search=[Refine(), TINY]), "search must be GA"),
        (
            lambda: pidjax.evaluate([1.0, 1.0, 0.1], PLANT, loop=pidjax.Loop("dfr2")),
            MODELS,
        ),
        (lambda: pidjax.margins([1.0, 1.0, 0.1], PLANT, loop=pidjax.Loop(Pade)), MODELS),
        (lambda: pidjax.ultimate(PLANT, delay_model=None), MODELS),
        (lambda: pidjax.Retuner(PLANT, search=GA(encoding="gains")), "search must be a pidjax.GA of encoding"),
        (lambda: pidjax.Retuner(PLANT, loop="paper"), "loop must be a pidjax.Loop"),
        (
            lambda: pidjax.Retuner(PLANT, loop=Loop(options=pidjax.PIDOptions(output_limits=(-1.0, 1.0)))),
            "loop.options.output_limits must be None for the Retuner",
        ),
        (lambda: pidjax.Retuner(PLANT, search_model="pade"), re.escape("search_model must be 'auto', None")),
        (lambda: pidjax.Retuner(PLANT, loop=Loop(DFR2()), search_model=Pade()), "search_model needs the loop's"),
    ],
)
def test_the_drivers_take_only_settings_objects(call, message):
    with compilations() as count, pytest.raises(ValueError, match=message) as error:
        call()
    assert "\n" not in str(error.value)
    assert count[0] == 0  # raised before anything compiled


def test_settings_are_values():
    assert Pade(4) == Pade() and hash(Pade(4)) == hash(Pade()) and Pade(3) != Pade(4)
    assert Exact() == Exact() and DFR2() != Exact()
    assert Loop() == Loop(delay_model=Exact()) and GA() == GA(population=100)
    assert dataclasses.replace(TINY, generations=5) == GA(population=8, generations=5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        Loop().dt = 0.1
    # A checkpoint records the settings by their repr; an optimiser's names addresses.
    assert repr(Refine(optax.sgd(0.1), steps=7)) == "Refine(steps=7)"
    assert pidjax.paper.LOOP == Loop(DFR2(), "paper", pidjax.paper.DT, pidjax.paper.HORIZON)
    assert (Loop().substeps, Loop().max_delay, Loop(horizon=1.0).samples) == (None, None, 101)
    # A box is held as nested tuples: a value, whose repr is complete.
    box = GA(bounds=np.array([[0.1, 0.1, 0.01], [1.0, 5.0, 1.0]]))
    assert box == GA(bounds=[[0.1, 0.1, 0.01], [1.0, 5.0, 1.0]]) and hash(box) == hash(GA(bounds=box.bounds))


def test_the_loop_evaluates_as_the_tuner_does():
    result = pidjax.tune(PLANT, "ISE", loop=pidjax.paper.LOOP, search=TINY)
    again = pidjax.evaluate(np.array(result.gains), PLANT, loop=pidjax.paper.LOOP)
    assert float(again.ise) == pytest.approx(result.value, rel=1e-12)


def test_each_call_reports_to_its_own_progress_and_a_new_callable_compiles_nothing():
    """Two tunings at once in two threads: each callable hears its own
    call's ticks, in order, and neither compiles what a first call compiled.
    23 generations after the first and 23 steps, a prime: slices of 2, the
    last of 1 run padded, a tick after each."""
    search, loop = (dataclasses.replace(TINY, generations=24), Refine(steps=23)), Loop(DFR2())
    alone = []
    first = pidjax.tune(PLANT, "IAE", loop=loop, search=search, progress=lambda *tick: alone.append(tick))
    assert alone[0][0] == "GA" and alone[-1] == ("refinement", 23, 23)
    assert [t for t in alone if t[0] == "GA"] == [("GA", 1 + stop, 24) for stop in [*range(2, 23, 2), 23]]
    assert [t for t in alone if t[0] != "GA"] == [("refinement", stop, 23) for stop in [*range(2, 23, 2), 23]]
    assert first.trace.best.shape == (24,) and first.trace.best[-1] == first.ga_value
    ticks = {seed: [] for seed in (0, 1)}
    results = {}

    def run(seed):
        report = ticks[seed].append
        results[seed] = pidjax.tune(PLANT, "IAE", loop=loop, search=search, seed=seed, progress=lambda *t: report(t))

    threads = [threading.Thread(target=run, args=(seed,)) for seed in ticks]
    with compilations() as count:
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    assert ticks[0] == alone and ticks[1] == alone
    assert results[0].seed == 0 and results[1].seed == 1
    assert count[0] == 0
