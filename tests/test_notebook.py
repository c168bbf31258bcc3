"""The notebooks run top to bottom (their code cells, in order, at a small GA
size): explore.ipynb's tuned controller beats every classical rule on its
index; robust.ipynb's constrained controller meets its bounds; evaluate.ipynb
reproduces the paper's Ziegler-Nichols column; from_data.ipynb's controller,
identified from a step test and sampled, runs its process as designed. Every figure they show is
readable (``figures.assert_readable``)."""

import json
import pathlib

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest
from figures import assert_readable

NOTEBOOK = pathlib.Path(__file__).resolve().parents[1] / "notebooks" / "explore.ipynb"


def _run(name, replacements, monkeypatch):
    """Execute the notebook's code cells in order, its first cell with
    ``replacements`` (text -> text, each of which must occur), checking
    every figure it shows."""
    matplotlib.use("Agg")
    shown = []

    def show(*_, **__):
        for number in plt.get_fignums():
            shown.append(number)
            assert_readable(f"{name} figure {len(shown)}", plt.figure(number))
        plt.close("all")

    monkeypatch.setattr(plt, "show", show)
    path = NOTEBOOK.with_name(name)
    cells = [c for c in json.loads(path.read_text())["cells"] if c["cell_type"] == "code"]
    namespace = {}
    for number, cell in enumerate(cells):
        source = "".join(cell["source"])
        if number == 0:
            for old, new in replacements.items():
                assert old in source
                source = source.replace(old, new)
        exec(compile(source, f"{name} cell {number}", "exec"), namespace)
    assert shown, f"{name} shows no figure"
    return namespace


def test_explore_notebook_runs(monkeypatch):
    namespace = _run(
        "explore.ipynb", {"POPULATION, GENERATIONS = 100, 300": "POPULATION, GENERATIONS = 12, 6"}, monkeypatch
    )
    assert namespace["GENERATIONS"] == 6
    result = namespace["result"]
    assert result.status == "ok" and result.value <= result.ga_value
    values = np.asarray(getattr(namespace["values"], namespace["INDEX"].lower()))
    # The GA starts from the Ziegler-Nichols and IMC controllers.
    names = namespace["names"]
    assert values[-1] <= min(values[names.index("ziegler_nichols_closed_loop")], values[names.index("imc")])


@pytest.mark.slow
def test_robust_notebook_runs(monkeypatch):
    """Slow: its parts (constraints, fronts, load, saturation, retuning) each
    have default tests of their own."""
    small = {
        "(pidjax.GA(population=100, generations=300), pidjax.Refine())": "pidjax.GA(population=12, generations=6)",
        '"first_generations": 300': '"first_generations": 6',
        "pidjax.GA(population=40, generations=20)": "pidjax.GA(population=40, generations=3)",
        "STEPS = 30": "STEPS = 4",
    }
    namespace = _run("robust.ipynb", small, monkeypatch)
    robust = namespace["robust"]
    assert robust.status == "ok" and robust.constraints["ms"]["value"] <= 1.4
    assert len(namespace["front"].rows) == 6 and len(namespace["history"]) == 4
    assert namespace["two_dof"].objective == "combined" and 0 <= namespace["two_dof"].setpoint_weight <= 1
    assert len(namespace["effort"].rows) == 5 and namespace["saturated"].step_metrics["peak_control"] <= 2.0 + 1e-12


def test_evaluate_notebook_runs(monkeypatch):
    """As it is: the paper's Ziegler-Nichols ITAE (within 2 % of Table 2,
    paper mode), their responses on both delay models, 10 000 random
    controllers on the true dead time."""
    namespace = _run("evaluate.ipynb", {}, monkeypatch)
    itae = np.asarray(
        namespace["pidjax"].evaluate(namespace["zn"], namespace["plant"], loop=namespace["pidjax"].paper.LOOP).itae
    )
    published = namespace["pidjax"].paper.table2("ziegler_nichols")
    paper_itae = [published[d]["ITAE"] for d in namespace["pidjax"].paper.DELAYS]
    np.testing.assert_allclose(itae, paper_itae, rtol=0.02)
    stable = namespace["stable"]
    assert stable.shape == (10_000,) and 0 < stable.mean() < 1


def test_from_data_notebook_runs(monkeypatch):
    """A step test of a process pidjax is not told (three lags, a nonlinear
    sensor, noise): the second-order fit leaves a residual at the noise's
    level; the sampled controller tuned on it meets its Ms bound, and run on
    the original process it settles on the setpoint (within the noise) with
    an IAE (of the process's noise-free output, between the samples too)
    within 10 % of its design's (1.2 % at this GA size)."""
    namespace = _run(
        "from_data.ipynb", {"POPULATION, GENERATIONS = 60, 40": "POPULATION, GENERATIONS = 20, 8"}, monkeypatch
    )
    fit, result = namespace["fit"], namespace["result"]
    assert fit.model == "sopdt" and fit.residual_rms < 1.2 * 0.01
    assert result.status == "ok" and result.constraints["ms"]["met"]
    measured, setpoint = namespace["measured"], namespace["setpoint"]
    assert abs(np.mean(measured[-25:]) - setpoint[-1]) < 0.01
    assert namespace["achieved_iae"] == pytest.approx(result.value, rel=0.1)
