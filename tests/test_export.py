"""The exported controllers (pidjax.export): the C compiled with the system's
compiler (C99, every warning an error) and the Python executed, each run
on the measured output of pidjax's own sampled-data simulation: the same
control sequence as the simulation, to 1e-9."""

import shutil
import subprocess

import numpy as np
import pytest
from conftest import sampled_options

import pidjax

GAINS = np.array([3.0, 4.0, 0.2])
PLANT = pidjax.FOPDT(1.0, 1.0, 0.137)
CASES = [
    ("positional", "forward", "backward", None, "clamping"),
    ("positional", "tustin", "tustin", (-0.5, 2.2), "clamping"),
    ("positional", "backward", "forward", (-0.5, 2.2), "back-calculation"),
    ("positional", "forward", "backward", (-0.5, 2.2), "back-calculation"),
    ("velocity", "tustin", "tustin", (-0.5, 2.2), "clamping"),
    # One side limited: the other is not clipped (and writes no infinity).
    ("positional", "tustin", "backward", (-np.inf, 2.2), "clamping"),
    ("velocity", "backward", "tustin", (-0.5, np.inf), "clamping"),
]
MAIN = """
#include <stdio.h>
#include "controller.h"
int main(void)
{
    pid_state s;
    double r, y;
    pid_init(&s, 0.0, 0.0, 0.0);
    while (scanf("%lf %lf", &r, &y) == 2) printf("%.17g\\n", pid_update(&s, r, y));
    return 0;
}
"""


def _compiler():
    return shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


def _recorded(options):
    """The setpoint and the measured output of the simulated sampled loop,
    and the controller's outputs there."""
    loop = pidjax.Loop(dt=0.05, horizon=6.0, substeps=8, options=options)
    trajectory = pidjax.simulate(GAINS[None], PLANT, loop=loop)
    y, u = np.asarray(trajectory.output)[0], np.asarray(trajectory.control)[0]
    return np.ones_like(y), y, u


@pytest.mark.parametrize("form,integral,derivative,limits,antiwindup", CASES)
def test_exported_c_and_python_run_the_simulated_controller(form, integral, derivative, limits, antiwindup, tmp_path):
    compiler = _compiler()
    if compiler is None:
        pytest.skip("no C compiler")
    options = sampled_options(integral, derivative, limits, antiwindup)
    r, y, simulated = _recorded(options)
    if form == "velocity":
        # The velocity form's own anti-windup differs from the simulated
        # loop's once saturated: its reference is pidjax's controller.
        simulated = pidjax.discretize(GAINS, 0.05, options, form=form).run(r, y)
    controller = pidjax.discretize(GAINS, 0.05, options, form=form)
    pidjax.export(controller, "c", tmp_path / "controller.h")
    (tmp_path / "main.c").write_text(MAIN)
    binary = tmp_path / "controller"
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2"]
    subprocess.run([compiler, *flags, "-o", str(binary), str(tmp_path / "main.c")], check=True, cwd=tmp_path)
    text = "\n".join(f"{float(a)!r} {float(b)!r}" for a, b in zip(r, y, strict=True))
    run = subprocess.run([str(binary)], input=text, capture_output=True, text=True, check=True)
    np.testing.assert_allclose(np.array(run.stdout.split(), float), simulated, rtol=0, atol=1e-9)
    namespace = {}
    exec(pidjax.export(controller, "python"), namespace)
    exported = namespace["pid"]()
    np.testing.assert_allclose([exported.update(a, b) for a, b in zip(r, y, strict=True)], simulated, atol=1e-9)
    if limits is not None and np.isfinite(limits[1]):
        assert np.isclose(simulated.max(), limits[1])


def test_two_controllers_in_one_program_and_a_start_at_rest(tmp_path):
    """Headers of different names compile into one program, a third one's
    functions never called without a warning (-Werror); each controller,
    positional or velocity, starts at rest where ``init`` puts it: its
    first output is the one given, without a bump."""
    compiler = _compiler()
    if compiler is None:
        pytest.skip("no C compiler")
    options = pidjax.PIDOptions(filter_time=0.03, output_limits=(-1.0, 5.0))
    for name, form in (("inner", "positional"), ("outer", "velocity"), ("spare", "positional")):
        controller = pidjax.discretize(GAINS, 0.05, options, form=form)
        pidjax.export(controller, "c", tmp_path / f"{name}.h", name=name)
        assert controller.update(controller.initial_state(2.0, 1.5, 0.7), 2.0, 1.5)[0] == pytest.approx(0.7, abs=1e-12)
    (tmp_path / "main.c").write_text(
        '#include <stdio.h>\n#include "inner.h"\n#include "outer.h"\n#include "spare.h"\nint main(void)\n{\n'
        "    inner_state a;\n    outer_state b;\n"
        "    inner_init(&a, 2.0, 1.5, 0.7);\n    outer_init(&b, 2.0, 1.5, 0.7);\n"
        '    printf("%.17g %.17g\\n", inner_update(&a, 2.0, 1.5), outer_update(&b, 2.0, 1.5));\n    return 0;\n}\n'
    )
    binary = tmp_path / "two"
    subprocess.run(
        [compiler, "-std=c99", "-Wall", "-Wextra", "-Werror", "-o", str(binary), "main.c"], check=True, cwd=tmp_path
    )
    first, second = map(float, subprocess.run([str(binary)], capture_output=True, text=True, check=True).stdout.split())
    assert first == pytest.approx(0.7, abs=1e-12) and second == pytest.approx(0.7, abs=1e-12)


def test_export_misuse():
    controller = pidjax.discretize(GAINS, 0.05)
    with pytest.raises(ValueError, match="controller must be a pidjax.DiscretePID"):
        pidjax.export(GAINS)
    with pytest.raises(ValueError, match="language must be one of"):
        pidjax.export(controller, "rust")
    with pytest.raises(ValueError, match="name must be an ASCII identifier that is not a keyword"):
        pidjax.export(controller, name="my pid")
    with pytest.raises(ValueError, match="name must be an ASCII identifier that is not a keyword"):
        pidjax.export(controller, "python", name="class")
    with pytest.raises(ValueError, match="name must not be one of the module's own names"):
        pidjax.export(controller, "python", name="KP")
    with pytest.raises(ValueError, match="cannot write"):
        pidjax.export(controller, "c", "/nonexistent-folder/pid.h")
