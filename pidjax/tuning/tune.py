"""Tuning: GA runs over delays x indices x seeds in one compiled call, the
optional gradient refinement, and a report of every result."""

from __future__ import annotations

import collections
import dataclasses
import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from pidjax import rules
from pidjax._checks import check_integer
from pidjax.analysis.constraints import check_constraints, needs_response, penalised, response_measures
from pidjax.analysis.constraints import report as _constraint_report
from pidjax.analysis.evaluation import (
    EXACT,
    _check_options,
    _check_plant,
    check_direct_term,
    evaluate,
    margins,
    simulate,
)
from pidjax.analysis.evaluation import ultimate as _ultimate
from pidjax.analysis.measures import INDEX_NAMES, UNSTABLE_PENALTY, StepMetrics
from pidjax.analysis.settings import DEFAULT_LOOP, Loop
from pidjax.models.controller import PIDOptions
from pidjax.models.delay import DelayModel, Exact
from pidjax.models.linear import Realisation, static_gain
from pidjax.models.plants import FOPDT, SOPDT
from pidjax.optim.ga import GAParams, GATrace, check_box, evolve_generations, evolve_start, join_traces
from pidjax.optim.refine import DEFAULT_OPTIMIZER, Box, descent_finish, descent_start, descent_steps
from pidjax.tuning.progress import Reporter
from pidjax.tuning.results import (
    LOAD_FIELDS,
    MARGIN_COLUMNS,
    STEP_COLUMNS,
    Tuning,
)
from pidjax.tuning.settings import DEFAULT_GOAL, DEFAULT_SEARCH, GA, Goal, Refine, check_search

# The setpoint weight's range when it is tuned, a fourth gene.
SETPOINT_WEIGHT_RANGE = (0.0, 1.0)

# bounds="auto": multiples of the plant's ultimate gain Ku and period Tu.
AUTO_LOG_TIME = ((0.01, 1.0), (0.05, 50.0), (0.001, 1.0))  # Kp / Ku, Ti / Tu, Td / Tu
AUTO_GAINS = (1.0, 2.0, 0.25)  # upper Kp / Ku, Ki / (Ku / Tu), Kd / (Ku Tu); lower 0
# IMC closed-loop time constants of the warm start, in units of the delay.
WARM_START_TAU = (0.25, 0.5, 1.0, 2.0)


class Target(NamedTuple):
    """What the compiled study minimises, static and hashable: the
    objective, whether the setpoint weight is a gene, and the controller's
    options (scalars)."""

    objective: str
    tune_setpoint_weight: bool
    options: PIDOptions


def _check_target(goal: Goal, options) -> Target:
    """The static target of ``goal`` with ``options`` (one controller's)."""
    options = _check_options(options)

    def scalar(name, value):
        if value is None:
            return None
        array = None if isinstance(value, jax.core.Tracer) else np.asarray(value)
        if array is None or array.ndim != 0:
            raise ValueError(f"Loop.options.{name} must be one number for tune and sweep; got {value!r}")
        return float(array)

    limits = options.output_limits
    fixed = options._replace(
        filter_time=scalar("filter_time", options.filter_time),
        setpoint_weight=scalar("setpoint_weight", options.setpoint_weight),
        derivative_setpoint_weight=scalar("derivative_setpoint_weight", options.derivative_setpoint_weight),
        output_limits=None if limits is None else tuple(scalar("output_limits", v) for v in limits),
        tracking_time=scalar("tracking_time", options.tracking_time),
        sample_time=scalar("sample_time", options.sample_time),
    )
    if goal.tune_setpoint_weight:
        # The gene replaces the options' weight: one compilation for any.
        fixed = fixed._replace(setpoint_weight=1.0)
    return Target(goal.objective, goal.tune_setpoint_weight, fixed)


SETPOINT_TARGET = Target("setpoint", False, PIDOptions())


# ---------------------------------------------------------------- encodings


def decode(genes, encoding: str):
    """Gains ``(..., 3)`` of chromosomes in ``encoding`` (see :data:`ENCODINGS`)."""
    if encoding == "gains":
        return genes
    e = jnp.exp(genes)
    return jnp.stack([e[..., 0], e[..., 0] / e[..., 1], e[..., 0] * e[..., 2]], axis=-1)


def encode(gains, encoding):
    """Chromosomes of positive-gain controllers, numpy."""
    if encoding == "gains":
        return gains
    kp, ki, kd = gains[..., 0], gains[..., 1], gains[..., 2]
    return np.stack([np.log(kp), np.log(kp / ki), np.log(kd / kp)], axis=-1)


def _check_auto_box(plant):
    """ValueError where the automatic box of a general plant cannot hold its
    stabilising controllers: the box's gains are positive, which a stable
    plant of negative static gain (a reverse-acting loop) needs negated, and
    with two integrators the phase starts at -180 degrees, so the first
    crossover is no ultimate point."""
    if np.any(np.asarray(plant.integrators) >= 2):
        raise ValueError(
            "bounds='auto' needs an ultimate gain, and a plant with two integrators has its phase at -180 degrees "
            "from zero frequency on: pass bounds as a (2, 3) array"
        )
    stable = np.asarray(plant.unstable) == 0
    if np.any(stable & (static_gain(plant) < 0)):
        raise ValueError(
            "the plant's static (or velocity) gain is negative, and the GA searches positive gains: negate the "
            "plant's numerator (and the controller's gains with it) for a reverse-acting loop"
        )


def search_box(bounds, encoding, plant, delay_model):
    """The gene box ``(runs, 3)`` each, and the box in the encoding's units."""
    if isinstance(bounds, str):
        if bounds != "auto":
            raise ValueError(f"bounds must be 'auto' or a (2, 3) array (lower; upper); got {bounds!r}")
        delay = np.asarray(plant.delay, float)
        if isinstance(plant, Realisation):
            _check_auto_box(plant)
        elif np.any(delay <= 0) or np.any(np.asarray(plant.gain, float) <= 0):
            raise ValueError(
                "bounds='auto' derives the box from the plant's ultimate gain and period, which need a positive "
                "delay and gain; pass bounds as a (2, 3) array for this plant"
            )
        ku, tu = (np.asarray(v) for v in _ultimate(plant, delay_model=delay_model))
        if not np.all(np.isfinite(ku) & np.isfinite(tu)):
            raise ValueError(
                "bounds='auto' derives the box from the plant's ultimate gain and period, and this plant's phase "
                "never reaches -180 degrees (no dead time, and a low order): pass bounds as a (2, 3) array"
            )
        if encoding == "gains":
            kp, ki, kd = AUTO_GAINS
            upper = np.stack([kp * ku, ki * ku / tu, kd * ku * tu], axis=-1)
            lower = np.zeros_like(upper)
        else:
            scale = np.stack([ku, tu, tu], axis=-1)
            lower = scale * np.array([f[0] for f in AUTO_LOG_TIME])
            upper = scale * np.array([f[1] for f in AUTO_LOG_TIME])
    else:
        try:
            box = np.asarray(bounds, float)
        except (TypeError, ValueError):
            raise ValueError(f"bounds must be 'auto' or a (2, 3) array (lower; upper); got {bounds!r}") from None
        runs = np.shape(plant.delay)[0]
        # sweep passes one box per run (runs, 2, 3), expanded from one per delay.
        if box.shape != (2, 3) and box.shape != (runs, 2, 3):
            raise ValueError(f"bounds must be 'auto' or a (2, 3) array (lower; upper); got shape {box.shape}")
        if not np.all(np.isfinite(box)):
            raise ValueError("bounds must be finite")
        lower, upper = np.broadcast_to(box[..., 0, :], (runs, 3)), np.broadcast_to(box[..., 1, :], (runs, 3))
        if np.any(lower > upper):
            bad = np.flatnonzero(np.any(lower > upper, axis=1))[0]
            raise ValueError(
                f"bounds must have lower <= upper in every gene; got lower {lower[bad]}, upper {upper[bad]}"
            )
        if encoding == "log-time" and np.any(lower <= 0):
            low = lower.min(axis=0)
            raise ValueError(f"bounds of encoding 'log-time' are (Kp, Ti, Td) and must be > 0; got lower {low}")
    if encoding == "gains":
        return lower, upper, lower, upper
    return np.log(lower), np.log(upper), lower, upper


def warm_start(plant, delay_model: DelayModel = EXACT):
    """Classical controllers for the initial population: Ziegler-Nichols
    (closed loop) and, for FOPDT and SOPDT plants, IMC at ``tau_c`` of
    :data:`WARM_START_TAU` times the delay. ``(runs, members, 3)`` gains."""
    members = [np.asarray(rules.ziegler_nichols_closed_loop(plant, delay_model=delay_model))]
    if isinstance(plant, (FOPDT, SOPDT)):
        delay = np.asarray(plant.delay, float)
        members += [np.asarray(rules.imc(plant, tau_c=tau * delay)) for tau in WARM_START_TAU]
    return np.stack(members, axis=-2)


def warm_members(plant, encoding, population, delay_model):
    """The :func:`warm_start` controllers usable in every run (finite, positive
    gains), as chromosomes ``(runs, members, 3)`` of at most ``population``
    members; None when there are none."""
    starts = warm_start(plant, delay_model)
    usable = np.all(np.isfinite(starts) & (starts > 0), axis=(0, 2))
    if not np.any(usable):
        return None
    return encode(starts[:, usable], encoding)[:, :population]


# ---------------------------------------------------------------- the study


def fitness_function(plant, picks, loop: Loop, encoding, constraint_names, bounds, target: Target, load_weights):
    """The GA's objective of chromosomes ``(runs, members, genes)``: the
    picked index of the target's response(s), penalised where a constraint
    fails. Each response is simulated once: the step constraints, which
    bound the setpoint step response, are measured on the very response
    whose index is the setpoint objective. ``loop``: how the loop is
    simulated, its options those of ``target``."""
    with_response = needs_response(constraint_names)

    def pick(values):
        stacked = jnp.stack([getattr(values, name) for name in INDEX_NAMES], axis=-1)
        return jnp.take_along_axis(stacked, picks[:, None, None], axis=-1)[..., 0]

    def fitness(genes):  # (runs, members, genes) -> (runs, members)
        gains = decode(genes[..., :3], encoding)
        # numpy for a closed-over plant, which must stay concrete (see _compiled).
        members = jax.tree_util.tree_map(lambda v: v[:, None], plant)
        options = target.options
        if target.tune_setpoint_weight:
            options = options._replace(setpoint_weight=genes[..., 3])
        simulated = dataclasses.replace(loop, options=options)
        response = None
        if with_response:
            response = simulate(gains, members, loop=simulated, indices=True)
        if target.objective == "load":
            objective = None
        elif with_response:
            objective = pick(response.indices)
        else:
            objective = pick(evaluate(gains, members, loop=simulated))
        if target.objective != "setpoint":
            load = pick(evaluate(gains, members, loop=simulated, response="load"))
            if objective is None:
                objective = load
            else:
                # One loop: unstable in both responses or in neither.
                combined = objective + load_weights[:, None] * load
                unstable = (objective >= UNSTABLE_PENALTY) | (load >= UNSTABLE_PENALTY)
                objective = jnp.where(unstable, UNSTABLE_PENALTY, jnp.minimum(combined, UNSTABLE_PENALTY))
        if not constraint_names:
            return objective
        per_run = [bounds[:, None, i] for i in range(len(constraint_names))]
        return penalised(objective, gains, members, constraint_names, per_run, loop=simulated, response=response)

    return fitness


class _Programs(NamedTuple):
    """The jitted pieces of a tuning (see :func:`_compiled`)."""

    begin: Callable  # the GA's first generation
    generations: Callable  # a slice of the GA's generations
    join: Callable  # the slices' traces as one
    polish_start: Callable  # the refinement's box and starting state
    polish: Callable  # a slice of the refinement's steps
    polish_end: Callable  # its best gains and value


@functools.lru_cache(maxsize=32)
def _compiled(loop, config, encoding, optimizer, plant_key, constraint_names, target):
    """The jitted GA and refinement for one static setting.

    The exact delay model aligns its internal step to the delays, and
    actuator limits size their delay line from them, so those are part of
    the key (``plant_key``) and closed over; otherwise the rational models
    take the plant as an argument and do not compile again for new delays.
    The GA's generations and the refinement's steps run in slices of one
    program each (see :func:`_slices`), and progress is reported between
    them: a program that called back to report would hold its callback,
    and JAX's on-disk compilation cache keeps only programs without one.
    """
    fixed = None if plant_key is None else jax.tree_util.tree_unflatten(plant_key[0], map(np.asarray, plant_key[1]))

    def fitness_of(plant, picks, bounds, load_weights):
        plant = fixed if fixed is not None else plant
        return fitness_function(plant, picks, loop, encoding, constraint_names, bounds, target, load_weights)

    def genes_fitness(plant, picks, bounds, load_weights):
        fitness = fitness_of(plant, picks, bounds, load_weights)
        return lambda genes: fitness(genes[:, None, :])[:, 0]

    @jax.jit
    def begin(keys, plant, picks, params, initial, bounds, load_weights):
        fitness = fitness_of(plant, picks, bounds, load_weights)
        return evolve_start(keys, params, fitness, config, initial)

    @jax.jit
    def generations(state, step_keys, active, params, plant, picks, bounds, load_weights):
        fitness = fitness_of(plant, picks, bounds, load_weights)
        return evolve_generations(state, step_keys, params, fitness, config, active)

    @jax.jit
    def polish_start(start, lower, upper):
        box = Box.of(start, lower, upper)
        return box, descent_start(box, optimizer)

    @jax.jit
    def polish(carry, numbers, last, box, plant, picks, bounds, load_weights):
        fitness = genes_fitness(plant, picks, bounds, load_weights)
        carry, values = descent_steps(carry, numbers, box, fitness, optimizer)
        # The last point's values, after the last slice only: a branch of
        # this program, not a program of its own.
        final = lax.cond(
            last,
            box.objective(fitness),
            lambda u: jnp.full(u.shape[:1], jnp.inf, u.dtype),
            carry.u,
        )
        return carry, values, final

    @jax.jit
    def polish_end(carry, values, box, final):
        refined = descent_finish(carry, jnp.concatenate(values), box, final)
        return refined.gains, refined.value

    return _Programs(begin, generations, jax.jit(join_traces), polish_start, polish, polish_end)


# Slices per GA or refinement, at most: each a dispatch (and, reporting
# progress, a wait), each the same program.
_SLICES = 20


def _slices(count: int) -> tuple[int, list[tuple[int, int]]]:
    """``range(count)`` as consecutive ``(start, stop)`` slices run by one
    compiled program of ``length`` steps: ``(length, slices)``. At most
    ``_SLICES`` slices of at least ``count / _SLICES`` steps; the shortest
    length that divides ``count``, if one is at most twice that, else that
    length with a shorter last slice, which the program runs padded with
    steps that change nothing (a count like 199, prime, had run as one
    slice: progress reported once, at the end)."""
    if not count:
        return 1, []
    least = -(-count // _SLICES)
    length = next((d for d in range(least, 2 * least + 1) if count % d == 0), least)
    return length, [(start, min(start + length, count)) for start in range(0, count, length)]


def _padded_slice(rows, length: int):
    """``rows`` (a host array) padded to ``length`` rows by repeating its
    last, and the mask of the rows that count."""
    fill = np.repeat(rows[-1:], length - rows.shape[0], axis=0)
    return np.concatenate([rows, fill]), np.arange(length) < rows.shape[0]


def _report_progress(reporter: Reporter, stage: str, computed, done: int, total: int):
    """``done`` of ``total`` once ``computed`` is: the calls before only queue work."""
    if reporter.reports:
        jax.block_until_ready(computed)
    reporter.report(stage, done, total)


def _indices_of(indices):
    names = []
    for name in indices:
        if not isinstance(name, str) or name.lower() not in INDEX_NAMES:
            raise ValueError(f"index must be one of {', '.join(n.upper() for n in INDEX_NAMES)}; got {name!r}")
        names.append(name.lower())
    return names


class Study(NamedTuple):
    """A tuning's checked settings (see ``pidjax.tuning.settings``), as every run of a
    batch shares them."""

    loop: Loop
    goal: Goal
    ga: GA
    refine: Refine | None
    # The GA's box, or for a sweep one box per run expanded from its boxes per delay.
    bounds: object


def _study(loop, goal, search) -> Study:
    """The settings of ``tune``, ``sweep`` and ``pareto``, checked."""
    for name, value, kind in (("loop", loop, Loop), ("goal", goal, Goal)):
        if not isinstance(value, kind):
            raise ValueError(f"{name} must be a pidjax.{kind.__name__}; got {value!r}")
    ga, refine = check_search(search)
    return Study(loop, goal, ga, refine, ga.bounds)


class _Prepared(NamedTuple):
    """A batch ready to run: the static key of its compilation, its per-run
    arrays (float64, numpy), and what the report needs."""

    compiled: tuple
    seeds: list
    plant: tuple
    picks: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    initial: np.ndarray | None
    constraints: np.ndarray
    load_weights: np.ndarray
    box: tuple
    constraint_names: tuple
    target: Target


def _prepare(plant, names, seeds, study: Study) -> _Prepared:
    """Every check and every host-side array of the flat batch: ``plant``
    fields, ``names`` and ``seeds`` ``(runs,)``."""
    loop, goal, ga = study.loop, study.goal, study.ga
    constraint_names, constraint_bounds = check_constraints(goal.constraints, len(names))
    target = _check_target(goal, loop.options)
    check_direct_term(plant, target.options)
    if "mks" in constraint_names and not target.options.has_filter:
        raise ValueError(
            "constraints['mks'] bounds |C S|, which is infinite for an ideal derivative: give "
            "Loop.options a filter_time"
        )
    lower, upper, box_lower, box_upper = search_box(study.bounds, ga.encoding, plant, loop.delay_model)
    # The GA checked its own configuration when it was made.
    check_box(lower, upper)
    runs = len(names)
    initial = warm_members(plant, ga.encoding, ga.population, loop.delay_model) if ga.warm_start else None
    if target.tune_setpoint_weight:
        # The setpoint weight, a fourth gene; the classical controllers start
        # at the weight of their own rules, 1.
        lower = np.concatenate([lower, np.full((runs, 1), SETPOINT_WEIGHT_RANGE[0])], axis=1)
        upper = np.concatenate([upper, np.full((runs, 1), SETPOINT_WEIGHT_RANGE[1])], axis=1)
        box_lower = np.concatenate([box_lower, lower[:, 3:]], axis=1)
        box_upper = np.concatenate([box_upper, upper[:, 3:]], axis=1)
        if initial is not None:
            initial = np.concatenate([initial, np.ones(initial.shape[:2] + (1,))], axis=2)
    plant_key = None
    if isinstance(loop.delay_model, Exact) or target.options.has_limits or target.options.sampled:
        # Their kernels size the delay line from the delays: concrete ones.
        leaves, structure = jax.tree_util.tree_flatten(plant)
        plant_key = (structure, tuple(tuple(np.asarray(v, float).tolist()) for v in leaves))
    optimizer = study.refine.optimizer if study.refine is not None else None
    optimizer = DEFAULT_OPTIMIZER if optimizer is None else optimizer
    # The options are the target's: not twice in the key.
    compiled = (
        dataclasses.replace(loop, options=None),
        ga.config(),
        ga.encoding,
        optimizer,
        plant_key,
        constraint_names,
        target,
    )
    return _Prepared(
        compiled,
        list(seeds),
        tuple(np.asarray(v, float) for v in jax.tree_util.tree_leaves(plant)),
        np.asarray([INDEX_NAMES.index(n) for n in names]),
        lower,
        upper,
        initial,
        np.asarray(constraint_bounds, float),
        np.full((runs,), goal.load_weight),
        (box_lower, box_upper),
        constraint_names,
        target,
    )


def _search(prepared: _Prepared, structure, study: Study, reporter: Reporter, device):
    """The GA and the refinement of a prepared batch on ``device`` (the
    default one for None), in the precision asked for: the best genes (the
    GA's where the refinement found nothing lower), the GA's value and
    theirs, and the GA's trace."""
    with jax.enable_x64(study.ga.precision != "float32"):
        dtype = jnp.result_type(float)
        runs = prepared.picks.size
        # Seeds above 2**32 keep their own keys (a float32 context folds them).
        with jax.enable_x64(True):
            keys = jnp.stack([jax.random.PRNGKey(s) for s in prepared.seeds])
        params = GAParams(
            jnp.asarray(prepared.lower, dtype),
            jnp.asarray(prepared.upper, dtype),
            jnp.full((runs,), study.ga.selection_pressure, dtype),
            jnp.full((runs,), study.ga.non_uniform_shape, dtype),
        )
        initial = None if prepared.initial is None else jnp.asarray(prepared.initial, dtype)
        plant = jax.tree_util.tree_unflatten(structure, [jnp.asarray(v, dtype) for v in prepared.plant])
        constraints = jnp.asarray(prepared.constraints, dtype)
        load_weights = jnp.asarray(prepared.load_weights, dtype)
        per_run = (keys, plant, jnp.asarray(prepared.picks), params, initial, constraints, load_weights)
        if device is not None:
            per_run = jax.device_put(per_run, device)
        keys, plant, picks, params, initial, constraints, load_weights = per_run
        programs = _compiled(*prepared.compiled)
        fitness_args = (plant, picks, constraints, load_weights)
        state, first, step_keys = programs.begin(*per_run)
        # Sliced on the host: slicing a device array is a program per slice.
        step_keys = np.asarray(step_keys)
        traces = []
        length, slices = _slices(study.ga.generations - 1)
        for start, stop in slices:
            slice_keys, active = _padded_slice(step_keys[start:stop], length)
            state, trace = programs.generations(state, slice_keys, active, params, *fitness_args)
            traces.append(trace)
            _report_progress(reporter, "GA", state.generation, 1 + stop, study.ga.generations)
        best, ga_value, trace = state.best, state.best_fitness, programs.join(first, *traces)
        value = ga_value
        if study.refine is not None:
            box, carry = programs.polish_start(best, params.lower, params.upper)
            (length, slices), values = _slices(study.refine.steps), []
            for k, (start, stop) in enumerate(slices):
                numbers, active = _padded_slice(np.arange(start, stop), length)
                numbers = np.where(active, numbers, -1)
                carry, slice_values, final = programs.polish(carry, numbers, k == len(slices) - 1, box, *fitness_args)
                values.append(slice_values)
                _report_progress(reporter, "refinement", carry.u, stop, study.refine.steps)
            refined, refined_value = programs.polish_end(carry, tuple(values), box, final)
            # The refinement starts at the GA's best and evaluates it again, in
            # box coordinates and a batch of its own: finding nothing better,
            # it returns that point at a value that may be a round-off above
            # the GA's, and the GA's point and value stand.
            better = np.asarray(refined_value) < np.asarray(ga_value)
            best = np.where(better[:, None], refined, best)
            value = np.where(better, refined_value, ga_value)
        # Without the generations that padded the last slice (they repeat its last).
        trace = GATrace(*(np.asarray(t, np.float64)[:, : study.ga.generations] for t in trace))
        return best, ga_value, value, trace


def _report(plant, names, seeds, study: Study, prepared: _Prepared, best, ga_value, value, trace) -> list[Tuning]:
    """The float64 report of every run: of float32 gains it would be
    float32 arithmetic."""
    runs, encoding, target = len(names), study.ga.encoding, prepared.target
    best = np.asarray(best, np.float64)
    gains = np.asarray(decode(best[:, :3], encoding))
    weights = best[:, 3] if target.tune_setpoint_weight else np.full(runs, target.options.setpoint_weight)
    ga_value, value = np.asarray(ga_value), np.asarray(value)
    found = ga_value < UNSTABLE_PENALTY
    loop = dataclasses.replace(study.loop, options=target.options)
    safe = np.where(found[:, None], gains, 0.0)
    indices, steps, margin = measure(safe, plant, loop, setpoint_weight=weights)
    load = measure_load(safe, plant, loop) if target.objective != "setpoint" else None
    delays = np.broadcast_to(np.asarray(plant.delay, float), (runs,))
    box_lower, box_upper = prepared.box

    def floats(group, i, keep):
        return {k: _scalar(v[i]) for k, v in group._asdict().items() if k in keep}

    results = []
    for i in range(runs):
        ok = bool(found[i])
        step = floats(steps, i, STEP_COLUMNS) if ok else None
        margin_values = floats(margin, i, MARGIN_COLUMNS) if ok else None
        met = _constraint_report(prepared.constraint_names, prepared.constraints[i], step, margin_values)
        status = "ok" if ok else "no stable candidate"
        if ok and met is not None and not all(c["met"] for c in met.values()):
            status = "constraints not met"
        results.append(
            Tuning(
                gains=tuple(float(g) for g in gains[i]) if ok else None,
                index=names[i].upper(),
                value=float(value[i]),
                ga_value=float(ga_value[i]),
                improvement=float(1 - value[i] / ga_value[i]) if ok and ga_value[i] != 0 else 0.0,
                indices=floats(indices, i, INDEX_NAMES + ("stable",)) if ok else None,
                step_metrics=step,
                margins=margin_values,
                trace=GATrace(*(t[i] for t in trace)),
                lower=tuple(float(v) for v in box_lower[i]),
                upper=tuple(float(v) for v in box_upper[i]),
                delay=float(delays[i]),
                seed=int(seeds[i]),
                encoding=encoding,
                status=status,
                constraints=met,
                objective=target.objective,
                setpoint_weight=float(weights[i]),
                load={k: float(load[k][i]) for k in LOAD_FIELDS} if ok and load is not None else None,
                options=target.options._replace(setpoint_weight=float(weights[i])),
            )
        )
    return results


def _run(plant, names, seeds, study: Study, reporter: Reporter, device=None) -> list[Tuning]:
    """Every run of the flat batch: ``plant`` fields, ``names`` and
    ``seeds`` ``(runs,)``. The box, the warm start and the report in float64
    whatever ``jax_enable_x64`` says; the GA and the refinement too unless
    ``GA.precision`` asks for float32, which is not safe in the paper's
    setting (short delays, the time-weighted indices:
    ``experiments/float32_safety.py``)."""
    with jax.enable_x64(True):
        prepared = _prepare(plant, names, seeds, study)
        best, ga_value, value, trace = _search(prepared, jax.tree_util.tree_structure(plant), study, reporter, device)
        return _report(plant, names, seeds, study, prepared, best, ga_value, value, trace)


REPORT_BLOCK = 64


def _padded(gains, plant):
    """``gains (n, 3)`` and ``plant`` padded to a multiple of
    :data:`REPORT_BLOCK` rows, so that reports of different sizes (a
    sweep's, a study's) share compilations; and the padding of a column."""
    n = gains.shape[0]
    plant = _check_plant(plant)
    size = -(-n // REPORT_BLOCK) * REPORT_BLOCK
    take = np.minimum(np.arange(size), n - 1)

    def pad(v):
        # Every field a full column, whatever the caller's, for one pytree shape.
        return np.broadcast_to(np.asarray(v, float), (n,))[take]

    return np.asarray(gains)[take], jax.tree_util.tree_map(pad, plant), pad


# The step measures and the control effort, as a report holds them.
_StepReport = collections.namedtuple("_StepReport", StepMetrics._fields + ("peak_control",))


def measure(gains, plant, loop: Loop, *, setpoint_weight=None):
    """Indices, step measures (with the control effort ``peak_control``, see
    :func:`pidjax.analysis.constraints.peak_control`) and margins of ``gains (n, 3)``
    on ``plant`` (fields ``(n,)`` or scalar) in ``loop``, as numpy;
    ``setpoint_weight`` ``(n,)`` in place of the options'."""
    n = gains.shape[0]
    options = loop.options or PIDOptions()
    gains, plant, pad = _padded(gains, plant)
    if setpoint_weight is not None:
        options = options._replace(setpoint_weight=pad(setpoint_weight))
    simulated = dataclasses.replace(loop, options=options)
    # One simulation for the indices and the step measures, as the fitness.
    response = simulate(gains, plant, loop=simulated, indices=True)
    groups = (
        response.indices,
        _StepReport(**response_measures(response, jnp.asarray(gains), plant, options)),
        margins(gains, plant, loop=simulated),
    )
    return tuple(type(g)(*(np.asarray(v)[:n] for v in g)) for g in groups)


def measure_load(gains, plant, loop: Loop) -> dict:
    """The indices of the unit load step response of ``gains (n, 3)`` in
    ``loop`` and its ``peak`` (the largest ``|y|``), numpy ``(n,)`` each."""
    n = gains.shape[0]
    gains, plant, _ = _padded(gains, plant)
    response = simulate(gains, plant, loop=loop, response="load", indices=True)
    indices = response.indices
    out = {name: np.asarray(getattr(indices, name))[:n] for name in INDEX_NAMES}
    out["peak"] = np.asarray(jnp.max(jnp.abs(response.output), axis=-1))[:n]
    return out


def _scalar(value):
    value = np.asarray(value)
    return bool(value) if value.dtype == bool else float(value)


def seed_list(seeds) -> list[int]:
    """A count ``N`` (seeds 0 to N - 1) or a sequence of seeds, as a list."""
    if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool):
        return list(range(check_integer("seeds", seeds, 1)))
    seeds = [check_integer("seeds", s, 0) for s in seeds]
    if not seeds:
        raise ValueError("seeds must be a count >= 1 or a non-empty list of seeds")
    return seeds


def _single(plant):
    """One checked plant, as the kernels take it, every leaf a float64 ``(1,)``."""
    plant = _check_plant(plant)
    if any(np.ndim(v) != 0 for v in jax.tree_util.tree_leaves(plant)):
        raise ValueError("plant must be one plant (scalar fields) for tune; use sweep for batches of plants or delays")
    return jax.tree_util.tree_map(lambda v: np.asarray(v, float)[None], plant)


def tune(
    plant,
    index: str = "ITAE",
    *,
    loop: Loop = DEFAULT_LOOP,
    goal: Goal = DEFAULT_GOAL,
    search=DEFAULT_SEARCH,
    seed: int = 0,
    progress: Callable | None = None,
) -> Tuning:
    """Tune a PID for one plant: the GA, then (by default) the gradient refinement.

    Args:
        plant: one plant: ``FOPDT``, ``SOPDT``, ``IPDT`` (scalar fields),
            ``TransferFunction`` or ``StateSpace`` (no batch axes).
        index: the index to minimise, one of MSE, IAE, ISE, ITAE, ITSE.
        loop: how the loop is simulated, :class:`pidjax.Loop` (the true
            dead time and the integrals of the continuous error by default;
            the paper's setting is ``pidjax.paper.LOOP``). Its options must
            hold one controller's (scalars); with actuator limits the GA
            tunes the saturating loop.
        goal: what is minimised besides ``index``, :class:`pidjax.Goal`:
            the response (setpoint, load or combined), constraints, a tuned
            setpoint weight.
        search: the stages, ``GA(...)`` alone or ``(GA(...), Refine(...))``
            (default: :class:`pidjax.GA` then :class:`pidjax.Refine` at
            their defaults); a run costs ``population * generations``
            evaluations plus the refinement's steps. The GA holds the search
            box (``GA.bounds``) and the search's arithmetic
            (``GA.precision``; the report is float64).
        seed: fixes the result bit for bit.
        progress: ``callable(stage, done, total)`` called after each slice
            of the GA's generations (stage ``"GA"``) and of the refinement's
            steps (``"refinement"``): up to 20 slices of each, of about a
            twentieth of the count or more (see the guide's notes on progress).

    Returns:
        :class:`Tuning`. When no candidate was ever stable, its ``gains`` are
        None and ``status`` says so.
    """
    study = _study(loop, goal, search)
    batch = _single(plant)
    (name,) = _indices_of([index])
    seed = check_integer("seed", seed, 0)
    return _run(batch, [name], [seed], study, Reporter(progress))[0]
