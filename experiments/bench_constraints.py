"""The cost of a step-response constraint (overshoot, control effort) in the GA.

The objective needs the index of the setpoint step response, the
constraint its overshoot and largest |u|. Measuring them as two calls
(``pidjax.evaluate`` for the index, ``pidjax.step_metrics`` for the
overshoot, and the control signal not at all) simulates the loop twice;
pidjax's fitness simulates it once (``pidjax.simulate(..., indices=True)``)
and takes the index and every step measure from that one response. Both are jitted over one GA
population and timed alternately in the same run; also the unconstrained
fitness (``pidjax.evaluate`` alone) as the floor.

    python experiments/bench_constraints.py [--population 100] [--delay-model exact] [--rounds 15]

Reports median times and the ratio two-calls / one-response.
"""

import argparse
import statistics

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from _bench import alternated  # noqa: E402

import pidjax  # noqa: E402
from pidjax.internal import delay_model_of  # noqa: E402


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--population", type=int, default=100)
    parser.add_argument("--delay-model", default="exact")
    parser.add_argument("--rounds", type=int, default=15)
    args = parser.parse_args()
    plant = pidjax.FOPDT(1.0, 1.0, 0.25)
    loop = pidjax.Loop(delay_model_of(args.delay_model))
    zn = np.asarray(pidjax.rules.ziegler_nichols_closed_loop(plant))
    gains = jnp.asarray(zn * np.random.default_rng(0).uniform(0.3, 1.0, (args.population, 3)))

    @jax.jit
    def index_only(g):
        return pidjax.evaluate(g, plant, loop=loop).iae

    @jax.jit
    def two_calls(g):
        return pidjax.evaluate(g, plant, loop=loop).iae, pidjax.step_metrics(g, plant, loop=loop).overshoot_percent

    @jax.jit
    def one_response(g):
        # As the fitness does: the index of the very response the step
        # measures are taken from.
        response = pidjax.simulate(g, plant, loop=loop, indices=True)
        steps = pidjax.step_metrics_from_response(
            response.time, response.output, jnp.ones(g.shape[0]), stable=response.stable
        )
        return response.indices.iae, steps.overshoot_percent, jnp.max(jnp.abs(response.control), axis=-1)

    fns = [lambda f=f: jax.block_until_ready(f(gains)) for f in (index_only, two_calls, one_response)]
    for fn in fns:
        fn()
    check_two, check_one = two_calls(gains), one_response(gains)
    np.testing.assert_allclose(check_two[0], check_one[0], rtol=1e-9)
    # The exact delay's integrals align its internal step to the delay, so
    # the samples that the step measures read there differ from
    # step_metrics' own grid (1e-4 relative in the overshoot). The aligned
    # grid is the closer: against tests/reference.py's output-form
    # integration (200 and 400 nodes per sample), 1.5e-7 percentage points
    # at worst against step_metrics' 7.9e-3, on ZN detunings and a tuned IAE
    # optimum of FOPDT(1, 1, 0.25).
    np.testing.assert_allclose(check_two[1], check_one[1], rtol=1e-3, atol=1e-9)
    rounds = alternated(fns, args.rounds)
    medians = [statistics.median(r[k] for r in rounds) * 1e3 for k in range(3)]
    print(f"{args.delay_model} model, population {args.population}, median of {args.rounds} alternated rounds:")
    print(f"  index only (no constraint):            {medians[0]:8.2f} ms")
    print(f"  index + overshoot, two simulations:    {medians[1]:8.2f} ms")
    print(f"  index + overshoot + max |u|, one:      {medians[2]:8.2f} ms")
    print(f"  two simulations / one response: {medians[1] / medians[2]:.2f}x")


if __name__ == "__main__":
    main()
