"""Constrained tuning: the bounds hold on an independent loop (python-control
on the same Pade loop), the feasibility ranking, and bad constraints."""

import control
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import compilations
from loops import delay_polynomials, open_loop, plant_polynomials

import pidjax
from pidjax import internal

PLANT = pidjax.FOPDT(1.0, 1.0, 0.25)
# The rational Pade model, so that python-control builds the very same loop.
LOOP = pidjax.Loop(pidjax.Pade(6))
GA = pidjax.GA(population=20, generations=10)
SMALL = {"loop": LOOP, "search": (GA, pidjax.Refine(steps=10))}
BOUNDS = {"ms": 1.5, "gain_margin": 2.5, "phase_margin": 50.0, "overshoot": 5.0}


def _python_control_measures(gains):
    loop = open_loop(gains, plant_polynomials("fopdt"), delay_polynomials("pade", PLANT.delay, LOOP.delay_model.order))
    ms = np.max(1.0 / np.abs(1.0 + loop(1j * np.logspace(-3, 3, 200_001))))
    gm, pm, *_ = control.stability_margins(loop)
    info = control.step_info(control.feedback(loop, 1), T=np.linspace(0, 15, 150_001))
    return {"ms": ms, "gain_margin": gm, "phase_margin": pm, "overshoot": info["Overshoot"]}


def _meets_bounds(result, limits=BOUNDS):
    """The reported values meet the bounds, and python-control on the same
    loop agrees: Ms on a dense grid and stability_margins within 0.1 % of
    pidjax's, step_info's overshoot within 0.2 points (its time grid
    differs)."""
    assert {k: c["bound"] for k, c in result.constraints.items()} == limits
    assert all(c["met"] for c in result.constraints.values())
    oracle = _python_control_measures(result.gains)
    for name in ("ms", "gain_margin", "phase_margin"):
        np.testing.assert_allclose(result.constraints[name]["value"], oracle[name], rtol=1e-3)
    assert oracle["ms"] <= limits["ms"] * 1.001 and oracle["overshoot"] <= limits["overshoot"] + 0.2
    assert oracle["gain_margin"] >= limits["gain_margin"] * 0.999
    assert oracle["phase_margin"] >= limits["phase_margin"] * 0.999


@pytest.mark.slow
def test_constrained_tune_with_refinement_meets_every_bound():
    """IAE tuned under every constraint, the refinement on: the bounds hold
    on python-control's loop (see _meets_bounds)."""
    result = pidjax.tune(PLANT, "IAE", goal=pidjax.Goal(constraints=BOUNDS), **SMALL)
    assert result.status == "ok" and result.row()["constraints_met"] is True
    _meets_bounds(result)


def test_feasibility_ranking():
    """A feasible controller ranks before any infeasible one whatever their
    indices, the less violating infeasible one first, and an unstable loop
    keeps the unstable penalty."""
    gains = jnp.array([[3.352, 3.012, 0.3459], [1.0, 1.0, 0.1], [2.8, 2.6, 0.2], [50.0, 1.0, 0.0]])
    objective = jnp.array([0.3, 5.0, 0.4, pidjax.UNSTABLE_PENALTY])
    ranked = np.asarray(internal.penalised(objective, gains, PLANT, ("ms",), [1.5], loop=LOOP))
    ms = np.asarray(pidjax.margins(gains, PLANT, loop=LOOP).ms)
    assert ms[0] > 1.5 and ms[1] < 1.5 and ms[2] > 1.5
    np.testing.assert_allclose(ranked[0], pidjax.CONSTRAINT_PENALTY * ms[0] / 1.5, rtol=1e-12)
    assert ranked[1] == 5.0 and ranked[1] < ranked[2] < ranked[0] < ranked[3] == pidjax.UNSTABLE_PENALTY


BAD = [
    ({"margin": 2.0}, "unknown constraint"),
    ({"ms": 0.9}, "must be > 1"),
    ({"phase_margin": -5.0}, "must be > 0"),
    ({"overshoot": -1.0}, "must be >= 0"),
    ({"control": 0.0}, "must be > 0"),
    ({"ms": [1.3, 1.4]}, "finite number"),
    ({"overshoot": float("nan")}, "finite"),
    ({"ms": "1.4"}, "finite number"),
    # Not a dict: Goal itself refuses it, when it is made.
    ([("ms", 1.4)], "Goal.constraints must be a dict"),
]
IDS = [m for _, m in BAD[:-1]] + ["not-a-dict"]


@pytest.mark.parametrize(("constraints", "message"), BAD, ids=IDS)
def test_bad_constraints_raise_before_compiling(constraints, message):
    with compilations() as count, pytest.raises(ValueError, match=message):
        pidjax.tune(PLANT, "IAE", goal=pidjax.Goal(constraints=constraints), **SMALL)
    assert count[0] == 0


def test_pareto_front_under_every_constraint():
    """IAE against Ms at two bounds in one call, under GM >= 2.5, PM >= 50
    degrees and overshoot <= 5 % as well (no refinement here; the slow test
    covers it): every best controller meets its bounds on python-control's
    loop (as _meets_bounds checks), the index does not rise as the Ms bound
    loosens, the front flags follow, and the table and plot render. The
    unconstrained IAE optimum here has Ms 1.90, so the Ms bounds are
    active."""
    others = {k: v for k, v in BOUNDS.items() if k != "ms"}
    settings = {**SMALL, "search": GA}
    front = pidjax.pareto(PLANT, "IAE", levels=[1.3, 1.5], goal=pidjax.Goal(constraints=others), **settings)
    assert [r["ms_bound"] for r in front.rows] == [1.3, 1.5]
    for bound, result in zip((1.3, 1.5), front.results, strict=True):
        assert result.status == "ok"
        _meets_bounds(result, {**BOUNDS, "ms": bound})
    values = [r["value"] for r in front.rows]
    assert values[0] >= values[1] and front.rows[1]["on_front"]
    assert float(pidjax.margins([3.352, 3.012, 0.3459], PLANT, loop=LOOP).ms) > 1.85
    assert front.to_csv().count("\n") == 3 and "ms_bound" in front.to_markdown()
    import matplotlib

    matplotlib.use("Agg")
    assert front.plot().get_xlabel() == "maximum sensitivity Ms"
    with pytest.raises(ValueError, match="levels must be"):
        pidjax.pareto(PLANT, "IAE", levels=[0.9], **SMALL)
    with pytest.raises(ValueError, match="must not hold 'ms'"):
        pidjax.pareto(PLANT, "IAE", goal=pidjax.Goal(constraints={"ms": 1.4}), **SMALL)


@pytest.mark.slow
def test_ms_bound_holds_on_the_true_dead_time():
    """Tuned with the exact delay under Ms <= 1.4: python-control's Ms of the
    loop with a Pade approximant of order 10 (accurate far past the
    crossover) is within 0.1 % of pidjax's and meets the bound to 0.1 %."""
    goal, search = pidjax.Goal(constraints={"ms": 1.4}), (GA, pidjax.Refine(steps=10))
    result = pidjax.tune(PLANT, "IAE", goal=goal, search=search)
    assert result.status == "ok"
    kp, ki, kd = result.gains
    num, den = control.pade(PLANT.delay, 10)
    loop = control.tf([kd, kp, ki], [1.0, 0.0]) * control.tf([1.0], [1.0, 1.0]) * control.tf(num, den)
    ms = np.max(1.0 / np.abs(1.0 + loop(1j * np.logspace(-3, 2, 200_001))))
    np.testing.assert_allclose(result.constraints["ms"]["value"], ms, rtol=1e-3)
    assert ms <= 1.4 * 1.001
