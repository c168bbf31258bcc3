"""The plain C loop of the evaluator benchmark (``experiments/c/pid_loop.c``) against pidjax."""

import pathlib
import sys

import numpy as np
import pytest
from loops import closed_loop, delay_polynomials, plant_polynomials
from reference import rational_integrals

import pidjax

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))
import _c_loop  # noqa: E402

# The Ziegler-Nichols gains of L = 0.1 (from dfr2, as in the paper), rounded.
GAINS = np.array([9.76, 50.48, 0.472])
# pidjax's default integrals of the true dead time are within about 1e-6 of
# the tests' fine reference here, the C loop at 4 substeps within 2e-8, and
# at 16 substeps its dfr2 loop within 2e-9 of the closed form (both schemes
# fourth order).
RTOL = 1e-5


def test_c_loop_matches_pidjax_and_the_closed_form():
    if _c_loop.compiler() is None:
        pytest.skip("no C compiler")
    c_loop = _c_loop.build()
    plant = pidjax.FOPDT(1.0, 1.0, 0.1)
    ours = pidjax.evaluate(GAINS[None], plant)
    theirs = c_loop.indices("exact", GAINS, 0.1, 0.01, 1501, 4)
    for name in pidjax.INDEX_NAMES:
        np.testing.assert_allclose(theirs[name], np.asarray(getattr(ours, name)), rtol=RTOL, err_msg=name)
    # dfr2 against the closed form of its loop: pidjax's dfr2 kernel would compile for longer than the rest.
    loop = closed_loop(GAINS, plant_polynomials("fopdt"), delay_polynomials("dfr2", 0.1))
    closed_form = rational_integrals(*loop, 15.0)
    theirs = c_loop.indices("dfr2", GAINS, 0.1, 0.01, 1501, 16)
    for name in ("iae", "ise", "itae", "itse"):
        np.testing.assert_allclose(theirs[name], closed_form[name], rtol=RTOL, err_msg=f"dfr2 {name}")
    np.testing.assert_allclose(theirs["mse"], closed_form["ise"] / 15.0, rtol=RTOL)
