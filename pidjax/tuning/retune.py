"""Retuning as the plant drifts: each update continues the GA from the last
population on the new plant, in one compiled call of fixed shape."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from pidjax._checks import check_integer
from pidjax.analysis.evaluation import (
    UNALIGNED_REFINEMENT,
    _least_member_step,
    _time_scales,
    check_direct_term,
    points_per_delay,
)
from pidjax.analysis.measures import INDEX_NAMES, UNSTABLE_PENALTY
from pidjax.analysis.settings import DEFAULT_LOOP, Loop
from pidjax.models.delay import DFR2, Exact, Pade
from pidjax.optim.ga import GAParams, _evolve
from pidjax.tuning.settings import GA, Goal
from pidjax.tuning.tune import (
    _check_target,
    _indices_of,
    _single,
    decode,
    fitness_function,
    search_box,
    warm_members,
)

RETUNE_GA = GA(population=40, generations=10)
"""The :class:`Retuner`'s GA by default: a small population, 10 generations
an update (the first update runs ``first_generations``): within 1 % of a
converged tuning in under 50 ms an update (median) on a 2-core CPU, on the Pade
model and on the true dead time (searched on its Pade surrogate), see the
documentation's benchmarks, Retuning."""


@functools.partial(jax.jit, static_argnames=("config", "loop", "shape", "target"))
def _generations(key, population, plant, picks, lower, upper, config, loop, shape, target):
    """``config.generations`` GA generations from ``population`` on ``plant``
    (a batch of one run, as the tuner's); ``shape``: GAOT's selection
    pressure q and non-uniform shape b; ``target``: the setpoint step's
    index with the loop's controller options."""
    fitness = fitness_function(plant, picks, loop, "log-time", (), None, target, None)
    params = GAParams(lower, upper, jnp.full((1,), shape[0]), jnp.full((1,), shape[1]))
    state, _ = _evolve(key[None], params, fitness, config, population[None])
    return state.population[0], state.fitness[0], state.best[0], state.best_fitness[0]


@functools.partial(jax.jit, static_argnames=("loop", "target"))
def _verified(candidates, plant, picks, loop, target):
    """The best of ``candidates`` (k, 3) by the index on the delivered delay
    model, and that index."""
    fitness = fitness_function(plant, picks, loop, "log-time", (), None, target, None)
    values = fitness(candidates[None])[0]
    best = jnp.argmin(values)
    return candidates[best], values[best]


def _traced_substeps(plant, delay, dt, convention, options):
    """Default substeps for a traced delay that may drift down to half the
    first: on the integrals the evaluator's least step of a grid of its own
    for each delay (see ``_least_member_step``), at half the delay and the
    plant's and the filter's time scales; on the sampled conventions the
    linear model's nodes, refined as the evaluator refines a delay that is
    not a whole number of steps (a drifting one rarely is)."""
    if convention == "integral":
        least = _least_member_step(None, None, delay / 2, _time_scales(plant, options))
        return math.ceil(dt / least * (1 - 1e-9))
    return UNALIGNED_REFINEMENT * math.ceil(points_per_delay(False) * dt / (delay / 2))


class Retuner:
    """An index-optimal PID kept up to date as the plant drifts.

    The first :meth:`update` runs ``first_generations`` of the GA from a warm
    start (as :func:`pidjax.tune`, in its automatic log-time box); every later
    one continues from the last population, clipped to the new plant's box,
    for ``generations`` more on the new plant. Shapes never change, so after the first two
    updates (one compilation each) an update compiles nothing, for any
    plant of the same kind.

    With the exact delay model the dead time is traced, which needs a fixed
    least internal step ``dt / substeps`` and a delay buffer: the loop's
    ``substeps``
    (default for the integrals: 5 internal steps per half the first delay,
    per plant time constant and per filter time; each update's delay then takes a grid of
    its own, ``h = L / floor(L substeps / dt)``, as :func:`pidjax.evaluate`
    gives a traced delay; for the sampled conventions 10 per half the first
    delay, times 4, the evaluator's refinement for a delay that is not a
    whole number of steps) and ``max_delay`` (default: twice the first
    delay); a delay beyond ``max_delay``, or shorter than ``dt / substeps``,
    raises ValueError.

    ``search_model`` (``Pade(order)`` or ``DFR2()``, with the loop's
    ``Exact()`` delay) runs the GA on that rational surrogate of the dead
    time, far cheaper per generation, and hands back the best of
    the surrogate's ``verified`` best members by the index on the true dead
    time: the value reported is always that of the loop's delay model. By
    default (``"auto"``) the true dead time is searched on ``Pade(4)`` and
    the other models on themselves; ``None`` searches the true dead time
    itself (305 ms an update, median, warm, on a 2-core CPU: ``python
    experiments/bench_retune.py --delay-model exact --search-model none``).

    Args:
        plant: the first plant (``FOPDT``, ``SOPDT``, ``IPDT`` with scalar
            fields, ``TransferFunction`` or ``StateSpace``); later ones must be
            of its kind and order.
        index: the index to minimise.
        loop: as in :func:`pidjax.tune`, its options those of a linear PID
            (a derivative filter and setpoint weights; no output limits; a
            plant with a direct term needs the filter); with ``Exact()`` its
            ``substeps`` and ``max_delay`` are the traced delay's least step
            and largest value, see above.
        search: the GA (:data:`RETUNE_GA` by default; its encoding must be
            ``"log-time"``): its population and the generations of every
            update after the first, which runs ``first_generations``.
        search_model: ``"auto"``, None (the GA searches the loop's delay
            model) or a rational model the GA searches instead, see above. verified: how
            many of its best members are checked on the loop's delay model.
        seed: fixes every update's result, given the sequence of plants.
    """

    def __init__(
        self,
        plant,
        index: str = "ITAE",
        *,
        loop: Loop = DEFAULT_LOOP,
        search: GA = RETUNE_GA,
        first_generations: int = 300,
        search_model="auto",
        verified: int = 4,
        seed: int = 0,
    ):
        first_plant = _single(plant)
        (self.index,) = _indices_of([index])
        if not isinstance(loop, Loop):
            raise ValueError(f"loop must be a pidjax.Loop; got {loop!r}")
        if loop.options is not None and loop.options.has_limits:
            limits = loop.options.output_limits
            raise ValueError(
                f"loop.options.output_limits must be None for the Retuner (its PID is linear); got {limits}"
            )
        if loop.options is not None and loop.options.sampled:
            raise ValueError(
                "loop.options.sample_time must be None for the Retuner (its searches run the continuous PID); "
                f"got {loop.options.sample_time}"
            )
        self._target = _check_target(Goal(), loop.options)
        # The options are the target's: the static loop holds none (as in tune),
        # so options given as arrays do not have to hash.
        loop = dataclasses.replace(loop, options=None)
        # A plant's direct term needs a derivative filter.
        check_direct_term(first_plant, self._target.options)
        if not isinstance(search, GA) or search.encoding != "log-time":
            raise ValueError(f"search must be a pidjax.GA of encoding 'log-time'; got {search!r}")
        # Later plants must share the first's realisation's structure (its order), for one compilation.
        self._structure = jax.tree_util.tree_structure(first_plant)
        self._kind = type(plant).__name__
        seed = check_integer("seed", seed, 0)
        first = dataclasses.replace(search, generations=check_integer("first_generations", first_generations, 1))
        self._configs = [first.config(), search.config()]
        self._shape = (float(search.selection_pressure), float(search.non_uniform_shape))
        if isinstance(loop.delay_model, Exact):
            delay = float(plant.delay)
            if delay <= 0:
                raise ValueError("Retuner with the Exact() delay model needs a first plant with a positive delay")
            max_delay = 2.0 * delay if loop.max_delay is None else loop.max_delay
            if max_delay < delay:
                raise ValueError(f"Loop.max_delay must be at least the first delay {delay:g}; got {max_delay:g}")
            substeps = loop.substeps
            if substeps is None:
                substeps = _traced_substeps(first_plant, delay, loop.dt, loop.convention, self._target.options)
            loop = dataclasses.replace(loop, substeps=substeps, max_delay=max_delay)
            self.max_delay, self.least_delay = max_delay, loop.dt / substeps
        else:
            self.max_delay = self.least_delay = None
        self._loop = loop
        self._search = None
        if isinstance(search_model, str) and search_model == "auto":
            search_model = Pade(4) if isinstance(loop.delay_model, Exact) else None
            # A setting the caller did not choose must not refuse a small population.
            verified = min(check_integer("verified", verified, 1), search.population)
        if search_model is not None:
            if not isinstance(search_model, (DFR2, Pade)):
                raise ValueError(
                    f"search_model must be 'auto', None, pidjax.DFR2() or pidjax.Pade(order); got {search_model!r}"
                )
            if not isinstance(loop.delay_model, Exact):
                raise ValueError(f"search_model needs the loop's delay model Exact(); got {loop.delay_model!r}")
            self._verified = check_integer("verified", verified, 1)
            if self._verified > search.population:
                raise ValueError(f"verified must be at most the population ({search.population}); got {verified}")
            self._search = dataclasses.replace(loop, delay_model=search_model, substeps=None, max_delay=None)
        self._delay_model = loop.delay_model
        # The first array operation, after every check: misuse compiles nothing.
        with jax.enable_x64(True):
            # Seeds above 2**32 keep their own keys, as in tune.
            self._key = jax.random.PRNGKey(seed)
        self._population = self._fitness = None
        self._bests = []
        self.updates = 0

    def _predicted(self, fields):
        """The last population, its worst members replaced by the best
        carried along the drift: the optimum moves smoothly with the plant,
        so the last two bests extrapolate to the new plant (the full step
        and half of it)."""
        population = self._population.copy()
        if len(self._bests) == 2:
            (older, older_best), (last, last_best) = self._bests
            before, now = np.linalg.norm(last - older), np.linalg.norm(fields - last)
            if before > 0:
                step = (last_best - older_best) * (now / before)
                worst = np.argsort(self._fitness)[-2:]
                population[worst] = [last_best + step, last_best + 0.5 * step]
        return population

    def update(self, plant) -> dict:
        """Retune for ``plant``; returns ``{"gains", "value", "index", "updates"}``:
        ``gains`` a float64 array ``(Kp, Ki, Kd)`` of the caller's own (as
        ``Tuning.gains``, but writable), or None when no stable controller
        was met."""
        single = _single(plant)
        check_direct_term(single, self._target.options)
        if jax.tree_util.tree_structure(single) != self._structure:
            raise ValueError(
                f"plant must be a {self._kind} of the first plant's order, as the first; got {type(plant).__name__}"
            )
        fields = np.concatenate([np.ravel(v) for v in jax.tree_util.tree_leaves(single)])
        # The kernel's own tolerance of a whole step (see member_grid).
        least = None if self.least_delay is None else self.least_delay * (1 - 1e-9)
        if self.max_delay is not None and not least <= float(plant.delay) <= self.max_delay:
            raise ValueError(
                f"plant.delay must be in [Loop.dt / Loop.substeps = {self.least_delay:g}, Loop.max_delay = "
                f"{self.max_delay:g}]; "
                f"got {float(plant.delay)}"
            )
        # float64 whatever jax_enable_x64 says, as tune and sweep.
        with jax.enable_x64(True):
            return self._update(single, fields)

    def _update(self, batch, fields) -> dict:
        lower, upper, _, _ = search_box("auto", "log-time", batch, self._delay_model)
        first = self._population is None
        config = self._configs[0] if first else self._configs[1]
        if first:
            # The GA draws the uniform members itself; these replace the first ones.
            warm = warm_members(batch, "log-time", config.population, self._delay_model)
            population = np.zeros((0, 3)) if warm is None else warm[0]
        else:
            population = self._predicted(np.asarray(fields, float))
        self._key, key = jax.random.split(self._key)
        traced = jax.tree_util.tree_map(lambda v: jnp.asarray(v, float), batch)
        picks = jnp.asarray([INDEX_NAMES.index(self.index)])
        searched = self._loop if self._search is None else self._search
        population, fitness, best, value = _generations(
            key,
            jnp.asarray(population),
            traced,
            picks,
            jnp.asarray(lower),
            jnp.asarray(upper),
            config,
            searched,
            self._shape,
            self._target,
        )
        if self._search is not None:
            candidates = population[jnp.argsort(fitness)[: self._verified]]
            best, value = _verified(candidates, traced, picks, self._loop, self._target)
        self._population, self._fitness = np.asarray(population), np.asarray(fitness)
        value = float(value)
        if value < UNSTABLE_PENALTY:
            self._bests = [*self._bests[-1:], (np.asarray(fields, float), np.asarray(best))]
        self.updates += 1
        gains = np.array(decode(best, "log-time"), np.float64) if value < UNSTABLE_PENALTY else None
        return {"gains": gains, "value": value, "index": self.index.upper(), "updates": self.updates}
