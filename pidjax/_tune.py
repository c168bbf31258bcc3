"""Tuning: GA runs over delays x indices x seeds in one compiled call, the
optional gradient refinement, and a report of every result."""

from __future__ import annotations

import collections
import contextlib
import functools
import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from . import rules
from ._api import (
    _check_options,
    _check_pade_order,
    _check_plant,
    _check_sampling,
    evaluate,
    margins,
    simulate,
)
from ._api import ultimate as _ultimate
from ._checkpoint import Checkpoint, fingerprint
from ._checks import check_choice, check_integer
from ._constraints import check_constraints, needs_response, penalised, response_measures
from ._constraints import report as _constraint_report
from ._controller import PIDOptions
from ._delay import DELAY_MODELS
from ._distributed import check_same_sweep, gather_chunks, share
from ._ga import GAConfig, GAParams, GATrace, _check, _check_config, _evolve
from ._measures import CONVENTIONS, INDEX_NAMES, UNSTABLE_PENALTY, StepMetrics
from ._plants import FOPDT, IPDT, SOPDT
from ._refine import check_settings
from ._refine import refine as _refine
from ._results import (
    LOAD_FIELDS,
    MARGIN_COLUMNS,
    STEP_COLUMNS,
    SweepTable,
    Tuning,
)

ENCODINGS = ("log-time", "gains")
"""How a chromosome codes the controller.

``"log-time"``: ``(log Kp, log Ti, log Td)`` with ``Ti = Kp / Ki`` and
``Td = Kd / Kp``; a box in (Kp, Ti, Td), all positive. The optima of the
time-weighted indices cancel the plant's lag with the integral zero
(``Ti`` close to the time constant), a narrow valley in (Kp, Ki) that is an
axis-aligned one here. ``"gains"``: ``(Kp, Ki, Kd)`` themselves in a linear
box, the paper's chromosome.
"""

OBJECTIVES = ("setpoint", "load", "combined")
"""What ``tune`` and ``sweep`` minimise, the ``index`` of: ``"setpoint"``
the unit setpoint step response (the paper's); ``"load"`` the response to a
unit step load disturbance at the plant input (see :func:`pidjax.evaluate`'s
``step``); ``"combined"`` the setpoint response's index plus ``load_weight``
times the load response's."""
# The setpoint weight's range when it is tuned, a fourth gene.
SETPOINT_WEIGHT_RANGE = (0.0, 1.0)
SWEEP_CHUNK = 1024
"""Runs per compiled call of :func:`sweep` by default."""
PRECISIONS = ("float64", "float32")
"""The GA's and the refinement's arithmetic in :func:`tune`, :func:`sweep`
and :func:`pidjax.pareto`: float64 by default, whatever ``jax_enable_x64`` says (the
time-weighted indices of a float32 loop at short delays or long horizons are
off by percents to orders of magnitude, see the README's Precision); the
report is float64 either way."""
# The load index's weight in "combined", at most: a weighted index of a
# stable loop must stay far below CONSTRAINT_PENALTY, or it would rank
# below the infeasible controllers.
MAX_LOAD_WEIGHT = 1e3

# bounds="auto": multiples of the plant's ultimate gain Ku and period Tu.
AUTO_LOG_TIME = ((0.01, 1.0), (0.05, 50.0), (0.001, 1.0))  # Kp / Ku, Ti / Tu, Td / Tu
AUTO_GAINS = (1.0, 2.0, 0.25)  # upper Kp / Ku, Ki / (Ku / Tu), Kd / (Ku Tu); lower 0
# IMC closed-loop time constants of the warm start, in units of the delay.
WARM_START_TAU = (0.25, 0.5, 1.0, 2.0)
_OPERATORS = tuple(name for name in GAConfig._fields if name not in ("population", "generations"))


class Goal(NamedTuple):
    """What the study minimises, static and hashable: the objective, whether
    the setpoint weight is a gene, and the controller's options (scalars)."""

    objective: str
    tune_setpoint_weight: bool
    options: PIDOptions


def _check_goal(objective, load_weight, tune_setpoint_weight, options) -> tuple[Goal, float]:
    check_choice("objective", objective, OBJECTIVES)
    weight = np.asarray(load_weight) if isinstance(load_weight, (int, float, np.number, np.ndarray)) else None
    if weight is None or isinstance(load_weight, bool) or weight.ndim != 0 or weight.dtype.kind not in "iuf":
        raise ValueError(f"load_weight must be a number in (0, {MAX_LOAD_WEIGHT:g}]; got {load_weight!r}")
    load_weight = float(weight)
    if not 0 < load_weight <= MAX_LOAD_WEIGHT:
        raise ValueError(f"load_weight must be a number in (0, {MAX_LOAD_WEIGHT:g}]; got {load_weight!r}")
    if not isinstance(tune_setpoint_weight, (bool, np.bool_)):
        raise ValueError(f"tune_setpoint_weight must be True or False; got {tune_setpoint_weight!r}")
    if tune_setpoint_weight and objective == "load":
        raise ValueError(
            "tune_setpoint_weight=True needs objective 'setpoint' or 'combined': the setpoint weight does not "
            "change the response to a load"
        )
    options = _check_options(options)

    def scalar(name, value):
        if value is None:
            return None
        array = None if isinstance(value, jax.core.Tracer) else np.asarray(value)
        if array is None or array.ndim != 0:
            raise ValueError(f"options.{name} must be one number for tune and sweep; got {value!r}")
        return float(array)

    limits = options.output_limits
    fixed = options._replace(
        filter_time=scalar("filter_time", options.filter_time),
        setpoint_weight=scalar("setpoint_weight", options.setpoint_weight),
        derivative_setpoint_weight=scalar("derivative_setpoint_weight", options.derivative_setpoint_weight),
        output_limits=None if limits is None else tuple(scalar("output_limits", v) for v in limits),
        tracking_time=scalar("tracking_time", options.tracking_time),
    )
    if tune_setpoint_weight:
        # The gene replaces the options' weight: one compilation for any.
        fixed = fixed._replace(setpoint_weight=1.0)
    return Goal(objective, bool(tune_setpoint_weight), fixed), load_weight


SETPOINT_GOAL = Goal("setpoint", False, PIDOptions())


# ---------------------------------------------------------------- encodings


def decode(genes, encoding: str):
    """Gains ``(..., 3)`` of chromosomes in ``encoding`` (see :data:`ENCODINGS`)."""
    if encoding == "gains":
        return genes
    e = jnp.exp(genes)
    return jnp.stack([e[..., 0], e[..., 0] / e[..., 1], e[..., 0] * e[..., 2]], axis=-1)


def _encode(gains, encoding):
    """Chromosomes of positive-gain controllers, numpy."""
    if encoding == "gains":
        return gains
    kp, ki, kd = gains[..., 0], gains[..., 1], gains[..., 2]
    return np.stack([np.log(kp), np.log(kp / ki), np.log(kd / kp)], axis=-1)


def _box(bounds, encoding, plant, delay_model, pade_order):
    """The gene box ``(runs, 3)`` each, and the box in the encoding's units."""
    if isinstance(bounds, str):
        if bounds != "auto":
            raise ValueError(f"bounds must be 'auto' or a (2, 3) array (lower; upper); got {bounds!r}")
        delay = np.asarray(plant.delay, float)
        if np.any(delay <= 0) or np.any(np.asarray(plant.gain, float) <= 0):
            raise ValueError(
                "bounds='auto' derives the box from the plant's ultimate gain and period, which need a positive "
                "delay and gain; pass bounds as a (2, 3) array for this plant"
            )
        ku, tu = (np.asarray(v) for v in _ultimate(plant, delay_model=delay_model, pade_order=pade_order))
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


def _per_delay_box(bounds, n_delays, runs_per_delay):
    """A sweep's ``bounds``: one ``(2, 3)`` box for all, or ``(delays, 2, 3)``
    one per delay, as one box per run (delay-major, like the grid)."""
    try:
        box = np.asarray(bounds, float)
    except (TypeError, ValueError):
        raise ValueError(
            f"bounds must be 'auto', a (2, 3) array (lower; upper) or ({n_delays}, 2, 3), one per delay; got {bounds!r}"
        ) from None
    if box.shape == (2, 3):
        return box
    if box.shape != (n_delays, 2, 3):
        raise ValueError(
            f"bounds must be 'auto', a (2, 3) array (lower; upper) or ({n_delays}, 2, 3), one per delay; "
            f"got shape {box.shape}"
        )
    return np.repeat(box, runs_per_delay, axis=0)


def warm_start(plant, delay_model: str = "exact", pade_order: int = 4):
    """Classical controllers for the initial population: Ziegler-Nichols
    (closed loop) and, for FOPDT and SOPDT plants, IMC at ``tau_c`` of
    :data:`WARM_START_TAU` times the delay. ``(runs, members, 3)`` gains."""
    members = [np.asarray(rules.ziegler_nichols_closed_loop(plant, delay_model=delay_model, pade_order=pade_order))]
    if isinstance(plant, (FOPDT, SOPDT)):
        delay = np.asarray(plant.delay, float)
        members += [np.asarray(rules.imc(plant, tau_c=tau * delay)) for tau in WARM_START_TAU]
    return np.stack(members, axis=-2)


def warm_members(plant, encoding, population, delay_model, pade_order):
    """The :func:`warm_start` controllers usable in every run (finite, positive
    gains), as chromosomes ``(runs, members, 3)`` of at most ``population``
    members; None when there are none."""
    starts = warm_start(plant, delay_model, pade_order)
    usable = np.all(np.isfinite(starts) & (starts > 0), axis=(0, 2))
    if not np.any(usable):
        return None
    return _encode(starts[:, usable], encoding)[:, :population]


# ---------------------------------------------------------------- progress


_PROGRESS: list[Callable | None] = [None]
_PROGRESS_LOCK = threading.Lock()


def _check_progress(progress):
    if progress is not None and not callable(progress):
        raise ValueError("progress must be None or a callable (stage, done, total)")


@contextlib.contextmanager
def _reporting(progress):
    """``progress`` receives the ticks of every run started inside."""
    _check_progress(progress)
    _PROGRESS[0] = progress
    try:
        yield
    finally:
        _PROGRESS[0] = None


def _report_progress(stage, done, total):
    # Chunks on several devices report from their own threads: one at a time.
    callback = _PROGRESS[0]
    if callback is not None:
        with _PROGRESS_LOCK:
            callback(str(stage), int(done), int(total))


def _tick(stage: int, done, total: int):
    # One shared host function, so that the compiled study does not depend
    # on which progress callable (if any) is installed.
    jax.debug.callback(lambda d: _report_progress(("GA", "refinement")[stage], d, total), done)


# ---------------------------------------------------------------- the study


def _fitness_fn(plant, picks, settings, encoding, constraint_names, bounds, goal: Goal, load_weights):
    """The GA's objective of chromosomes ``(runs, members, genes)``: the
    picked index of the goal's response(s), penalised where a constraint
    fails. Each response is simulated once: the step constraints, which
    bound the setpoint step response, are measured on the very response
    whose index is the setpoint objective."""
    sampling = {k: settings[k] for k in ("delay_model", "pade_order", "dt", "horizon")}
    with_response = needs_response(constraint_names)

    def pick(values):
        stacked = jnp.stack([getattr(values, name) for name in INDEX_NAMES], axis=-1)
        return jnp.take_along_axis(stacked, picks[:, None, None], axis=-1)[..., 0]

    def fitness(genes):  # (runs, members, genes) -> (runs, members)
        gains = decode(genes[..., :3], encoding)
        # numpy for a closed-over plant, which must stay concrete (see _compiled).
        members = type(plant)(*(v[:, None] for v in plant))
        options = goal.options._replace(setpoint_weight=genes[..., 3]) if goal.tune_setpoint_weight else goal.options
        response = None
        if with_response:
            response = simulate(gains, members, options=options, convention=settings["convention"], **sampling)
        if goal.objective == "load":
            objective = None
        elif with_response:
            objective = pick(response.indices)
        else:
            objective = pick(evaluate(gains, members, options=options, **settings))
        if goal.objective != "setpoint":
            load = pick(evaluate(gains, members, options=options, step="load", **settings))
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
        return penalised(
            objective,
            gains,
            members,
            constraint_names,
            per_run,
            delay_model=sampling["delay_model"],
            pade_order=sampling["pade_order"],
            options=options,
            response=response,
        )

    return fitness


@functools.lru_cache(maxsize=32)
def _compiled(settings_items, config, encoding, steps, optimizer, plant_key, constraint_names, goal):
    """The jitted GA and refinement for one static setting.

    The exact delay model aligns its internal step to the delays, and
    actuator limits size their delay line from them, so those are part of
    the key (``plant_key``) and closed over; otherwise the rational models
    take the plant as an argument and do not compile again for new delays.
    """
    settings = dict(settings_items)
    fixed = None if plant_key is None else plant_key[0](*(np.asarray(v) for v in plant_key[1]))

    @jax.jit
    def study(keys, plant, picks, params, initial, bounds, load_weights):
        plant = fixed if fixed is not None else plant
        fitness = _fitness_fn(plant, picks, settings, encoding, constraint_names, bounds, goal, load_weights)
        state, trace = _evolve(
            keys, params, fitness, config, initial, on_generation=lambda g: _tick(0, g, config.generations)
        )
        return state.best, state.best_fitness, trace

    @jax.jit
    def polish(start, plant, picks, lower, upper, bounds, load_weights):
        plant = fixed if fixed is not None else plant
        fitness = _fitness_fn(plant, picks, settings, encoding, constraint_names, bounds, goal, load_weights)
        return _refine(
            lambda genes: fitness(genes[:, None, :])[:, 0],
            start,
            lower,
            upper,
            optimizer=optimizer,
            steps=steps,
            on_step=lambda i: _tick(1, i, steps),
        )

    return study, polish


def _indices_of(indices):
    names = []
    for name in indices:
        if not isinstance(name, str) or name.lower() not in INDEX_NAMES:
            raise ValueError(f"index must be one of {', '.join(n.upper() for n in INDEX_NAMES)}; got {name!r}")
        names.append(name.lower())
    return names


_SHARED = (
    "delay_model",
    "convention",
    "pade_order",
    "population",
    "generations",
    "bounds",
    "encoding",
    "warm_start",
    "refine",
    "refine_steps",
    "optimizer",
    "operators",
    "selection_pressure",
    "non_uniform_shape",
    "dt",
    "horizon",
    "constraints",
    "objective",
    "load_weight",
    "tune_setpoint_weight",
    "options",
    "precision",
)


def _shared(arguments):
    """The settings ``tune`` and ``sweep`` pass on to ``_run`` unchanged."""
    return {name: arguments[name] for name in _SHARED}


def _run(plant, names, seeds, *, precision, **settings):
    """Every run of the flat batch (see :func:`_batch`) in float64 whatever
    ``jax_enable_x64`` says, or with the GA in float32 where ``precision``
    asks: float32 is not safe in the paper's setting (short delays, the
    time-weighted indices: ``experiments/float32_safety.py``)."""
    check_choice("precision", precision, PRECISIONS)
    with jax.enable_x64(True):
        return _batch(plant, names, seeds, float32=precision == "float32", **settings)


def _batch(
    plant,
    names,
    seeds,
    *,
    float32,
    delay_model,
    convention,
    pade_order,
    population,
    generations,
    bounds,
    encoding,
    warm_start,
    refine,
    refine_steps,
    optimizer,
    operators,
    selection_pressure,
    non_uniform_shape,
    dt,
    horizon,
    constraints,
    objective,
    load_weight,
    tune_setpoint_weight,
    options,
    device=None,
):
    """Every run of the flat batch: ``plant`` fields, ``names`` and ``seeds``
    ``(runs,)``; the GA and the refinement on ``device`` (the default one
    for None), the report on the default device."""
    check_choice("delay_model", delay_model, DELAY_MODELS)
    check_choice("convention", convention, CONVENTIONS)
    check_choice("encoding", encoding, ENCODINGS)
    pade_order = _check_pade_order(pade_order)
    dt, horizon, _ = _check_sampling(dt, horizon)
    operators = dict(operators or {})
    unknown = sorted(set(operators) - set(_OPERATORS))
    if unknown:
        raise ValueError(f"operators: unknown operator {unknown[0]!r}; known: {', '.join(_OPERATORS)}")
    config = GAConfig(population=population, generations=generations, **operators)
    _check_config(config)
    for flag, value in (("refine", refine), ("warm_start", warm_start)):
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{flag} must be True or False; got {value!r}")
    optimizer, refine_steps = check_settings(optimizer, refine_steps, "refine_steps")
    constraint_names, constraint_bounds = check_constraints(constraints, len(names))
    goal, load_weight = _check_goal(objective, load_weight, tune_setpoint_weight, options)

    lower, upper, box_lower, box_upper = _box(bounds, encoding, plant, delay_model, pade_order)
    _check(config, lower, upper, selection_pressure, non_uniform_shape)
    runs = len(names)
    initial = warm_members(plant, encoding, config.population, delay_model, pade_order) if warm_start else None
    if goal.tune_setpoint_weight:
        # The setpoint weight, a fourth gene; the classical controllers start
        # at the weight of their own rules, 1.
        lower = np.concatenate([lower, np.full((runs, 1), SETPOINT_WEIGHT_RANGE[0])], axis=1)
        upper = np.concatenate([upper, np.full((runs, 1), SETPOINT_WEIGHT_RANGE[1])], axis=1)
        box_lower = np.concatenate([box_lower, lower[:, 3:]], axis=1)
        box_upper = np.concatenate([box_upper, upper[:, 3:]], axis=1)
        if initial is not None:
            initial = np.concatenate([initial, np.ones(initial.shape[:2] + (1,))], axis=2)
    # Seeds above 2**32 keep their own keys (a float32 context folds them).
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    # The GA and the refinement in the precision asked for; the box, the
    # warm start and the report in float64 (the caller's _run holds it).
    with jax.enable_x64(not float32):
        dtype = jnp.result_type(float)
        if initial is not None:
            initial = jnp.asarray(np.asarray(initial), dtype)
        params = GAParams(
            jnp.asarray(lower, dtype),
            jnp.asarray(upper, dtype),
            jnp.full((runs,), selection_pressure, dtype),
            jnp.full((runs,), non_uniform_shape, dtype),
        )
        settings = (
            ("convention", convention),
            ("delay_model", delay_model),
            ("dt", dt),
            ("horizon", horizon),
            ("pade_order", pade_order),
        )
        fields = tuple(jnp.asarray(v, dtype) for v in plant)
        plant_key = None
        if delay_model == "exact" or goal.options.has_limits:
            # Their kernels size the delay line from the delays: concrete ones.
            plant_key = (type(plant), tuple(tuple(np.asarray(v, float).tolist()) for v in plant))
        steps = refine_steps if refine else 0
        study, polish = _compiled(settings, config, encoding, steps, optimizer, plant_key, constraint_names, goal)
        constraint_array = jnp.asarray(constraint_bounds, dtype)
        load_weights = jnp.full((runs,), load_weight, dtype)
        picks = jnp.asarray([INDEX_NAMES.index(n) for n in names])
        traced_plant = type(plant)(*fields)
        per_run = (keys, traced_plant, picks, params, initial, constraint_array, load_weights)
        if device is not None:
            per_run = jax.device_put(per_run, device)
        keys, traced_plant, picks, params, initial, constraint_array, load_weights = per_run
        best, ga_value, trace = study(*per_run)
        value = ga_value
        if refine:
            refined = polish(best, traced_plant, picks, params.lower, params.upper, constraint_array, load_weights)
            best, value = refined.gains, refined.value
    # The report in float64 whatever the GA's precision: of float32 gains it
    # would be float32 arithmetic.
    best = np.asarray(best, np.float64)
    gains = np.asarray(decode(best[:, :3], encoding))
    weights = best[:, 3] if goal.tune_setpoint_weight else np.full(runs, goal.options.setpoint_weight)
    ga_value, value = np.asarray(ga_value), np.asarray(value)
    found = ga_value < UNSTABLE_PENALTY
    common = {"delay_model": delay_model, "pade_order": pade_order, "dt": dt, "horizon": horizon}
    common["options"] = goal.options
    safe = np.where(found[:, None], gains, 0.0)
    indices, steps, margin = measure(safe, plant, convention=convention, setpoint_weight=weights, **common)
    load = measure_load(safe, plant, convention=convention, **common) if goal.objective != "setpoint" else None
    trace = GATrace(*(np.asarray(t, np.float64) for t in trace))
    delays = np.broadcast_to(np.asarray(plant.delay, float), (runs,))
    results = []

    def floats(group, i, keep):
        return {k: _scalar(v[i]) for k, v in group._asdict().items() if k in keep}

    for i in range(runs):
        ok = bool(found[i])
        step = floats(steps, i, STEP_COLUMNS) if ok else None
        margin_values = floats(margin, i, MARGIN_COLUMNS) if ok else None
        met = _constraint_report(constraint_names, constraint_bounds[i], step, margin_values)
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
                step=step,
                margins=margin_values,
                trace=GATrace(*(t[i] for t in trace)),
                lower=tuple(float(v) for v in box_lower[i]),
                upper=tuple(float(v) for v in box_upper[i]),
                delay=float(delays[i]),
                seed=int(seeds[i]),
                encoding=encoding,
                status=status,
                constraints=met,
                objective=goal.objective,
                setpoint_weight=float(weights[i]),
                load={k: float(load[k][i]) for k in LOAD_FIELDS} if ok and load is not None else None,
            )
        )
    return results


def _check_devices(devices):
    """``devices`` of :func:`sweep` as a list of devices (this process's own)."""
    available = jax.local_devices()
    if devices is None:
        return available
    if isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        if not 1 <= devices <= len(available):
            raise ValueError(f"devices must be from 1 to {len(available)} (jax.local_devices()); got {devices}")
        return available[: int(devices)]
    try:
        chosen = list(devices)
    except TypeError:
        raise ValueError(f"devices must be None, a count or a list of jax devices; got {devices!r}") from None
    if not chosen or not all(isinstance(d, jax.Device) for d in chosen):
        raise ValueError(f"devices must be None, a count or a non-empty list of jax devices; got {devices!r}")
    return chosen


REPORT_BLOCK = 64


def _padded(gains, plant):
    """``gains (n, 3)`` and ``plant`` padded to a multiple of
    :data:`REPORT_BLOCK` rows, so that reports of different sizes (a
    sweep's, a study's) share compilations; and the padding of a column."""
    n = gains.shape[0]
    size = -(-n // REPORT_BLOCK) * REPORT_BLOCK
    take = np.minimum(np.arange(size), n - 1)

    def pad(v):
        # Every field a full column, whatever the caller's, for one pytree shape.
        return np.broadcast_to(np.asarray(v, float), (n,))[take]

    return np.asarray(gains)[take], type(plant)(*(pad(v) for v in plant)), pad


# The step measures and the control effort, as a report holds them.
_StepReport = collections.namedtuple("_StepReport", StepMetrics._fields + ("peak_control",))


def measure(gains, plant, *, delay_model, convention, pade_order, dt, horizon, options=None, setpoint_weight=None):
    """Indices, step measures (with the control effort ``peak_control``, see
    :func:`pidjax._constraints.peak_control`) and margins of ``gains (n, 3)``
    on ``plant`` (fields ``(n,)`` or scalar), as numpy; ``setpoint_weight``
    ``(n,)`` in place of the options'."""
    n = gains.shape[0]
    options = options or PIDOptions()
    gains, plant, pad = _padded(gains, plant)
    if setpoint_weight is not None:
        options = options._replace(setpoint_weight=pad(setpoint_weight))
    common = {"delay_model": delay_model, "pade_order": pade_order, "dt": dt, "horizon": horizon, "options": options}
    # One simulation for the indices and the step measures, as the fitness.
    response = simulate(gains, plant, convention=convention, **common)
    groups = (
        response.indices,
        _StepReport(**response_measures(response, jnp.asarray(gains), plant, options)),
        margins(gains, plant, delay_model=delay_model, pade_order=pade_order, options=options),
    )
    return tuple(type(g)(*(np.asarray(v)[:n] for v in g)) for g in groups)


def measure_load(gains, plant, *, delay_model, convention, pade_order, dt, horizon, options=None) -> dict:
    """The indices of the unit load step response of ``gains (n, 3)`` and its
    ``peak`` (the largest ``|y|``), numpy ``(n,)`` each."""
    n = gains.shape[0]
    gains, plant, _ = _padded(gains, plant)
    common = {"delay_model": delay_model, "pade_order": pade_order, "dt": dt, "horizon": horizon, "options": options}
    response = simulate(gains, plant, step="load", convention=convention, **common)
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
    _check_plant(plant)
    values = [np.asarray(v, float) for v in plant]
    if any(v.ndim != 0 for v in values):
        raise ValueError("plant must be one plant (scalar fields) for tune; use sweep for batches of delays")
    return values


def tune(
    plant,
    index: str = "ITAE",
    *,
    delay_model: str = "exact",
    convention: str = "integral",
    population: int = 100,
    generations: int = 300,
    seed: int = 0,
    bounds="auto",
    encoding: str = "log-time",
    warm_start: bool = True,
    refine: bool = True,
    refine_steps: int = 200,
    optimizer: optax.GradientTransformation | None = None,
    operators: dict | None = None,
    selection_pressure: float = 0.08,
    non_uniform_shape: float = 3.0,
    pade_order: int = 4,
    dt: float = 0.01,
    horizon: float = 15.0,
    constraints: dict | None = None,
    objective: str = "setpoint",
    load_weight: float = 1.0,
    tune_setpoint_weight: bool = False,
    options: PIDOptions | None = None,
    precision: str = "float64",
    progress: Callable | None = None,
) -> Tuning:
    """Tune a PID for one plant: the GA, then (by default) the gradient refinement.

    Args:
        plant: one ``FOPDT``, ``SOPDT`` or ``IPDT`` (scalar fields).
        index: the index to minimise, one of MSE, IAE, ISE, ITAE, ITSE.
        delay_model, convention, pade_order, dt, horizon: as in :func:`evaluate`
            (the paper's setting is ``pidjax.paper.PAPER_MODE``).
        population, generations: the GA's size; ``generations`` counts
            evaluated populations, so a run costs ``population * generations``
            evaluations (plus ``refine_steps`` gradient steps).
        seed: fixes the result bit for bit.
        bounds: ``"auto"``, a box from the plant's ultimate gain Ku and period
            Tu (with the chosen delay model; see :data:`AUTO_LOG_TIME` and
            :data:`AUTO_GAINS`), or a ``(2, 3)`` array ``[lower, upper]`` in
            the encoding's units.
        encoding: ``"log-time"`` (default) or ``"gains"``, see :data:`ENCODINGS`.
        warm_start: place classical controllers (:func:`warm_start`) in the
            initial population in place of uniform draws; False is GAOT's
            purely uniform initialisation.
        refine: descend from the GA's best with ``optimizer`` (Adam, rate
            1e-3 in box coordinates, by default) for ``refine_steps`` steps,
            keeping the best point visited, inside the box.
        operators: GAOT operator counts by :class:`GAConfig` field name.
        selection_pressure, non_uniform_shape: q of the selection and b of
            the non-uniform mutations.
        constraints: bounds the controller must meet, by name (see
            :data:`pidjax.CONSTRAINTS`), e.g. ``{"ms": 1.4, "overshoot": 5}``.
            The GA and the refinement minimise the index among controllers
            that meet them all, ranking the others below by their summed
            relative violation (:data:`pidjax.CONSTRAINT_PENALTY`); the
            result reports each constraint's value.
        objective: ``"setpoint"`` (default, the paper's), ``"load"`` or
            ``"combined"``: which step response's ``index`` is minimised, see
            :data:`OBJECTIVES`. load_weight: the load index's weight in
            ``"combined"``.
        tune_setpoint_weight: search the setpoint weight ``b`` as a fourth
            gene, in :data:`SETPOINT_WEIGHT_RANGE`, jointly with the gains
            (it changes only the setpoint response).
        options: the controller's structure (:class:`pidjax.PIDOptions`,
            scalar fields): a derivative filter, setpoint weights, actuator
            limits (the GA then tunes the saturating loop). Default: the
            paper's ideal PID.
        precision: ``"float64"`` (default, whatever ``jax_enable_x64``
            says) or ``"float32"``, the GA's and the refinement's arithmetic
            (see :data:`PRECISIONS`); ``value`` and ``ga_value`` are theirs,
            the report (indices, step measures, margins) is float64.
        progress: ``callable(stage, done, total)`` called as generations
            (stage ``"GA"``) and refinement steps (``"refinement"``) finish.

    Returns:
        :class:`Tuning`. When no candidate was ever stable, its ``gains`` are
        None and ``status`` says so.
    """
    fields = _single(plant)
    (name,) = _indices_of([index])
    seed = check_integer("seed", seed, 0)
    batch = type(plant)(*(v[None] for v in fields))
    with _reporting(progress):
        return _run(batch, [name], [seed], **_shared(locals()))[0]


def _on_devices(run_chunk, pending, devices) -> list:
    """``run_chunk(k, device)`` of every pending chunk, one program per
    device at once from threads, each device taking the next chunk as it
    finishes one. A failure (or an interrupt) stops every device after its
    chunk in hand, and the first error is raised."""
    queue = iter(pending)
    lock, stop = threading.Lock(), threading.Event()

    def worker(device):
        out = []
        while not stop.is_set():
            with lock:
                k = next(queue, None)
            if k is None:
                break
            try:
                out.append(run_chunk(k, device))
            except BaseException:
                stop.set()
                raise
        return out

    with ThreadPoolExecutor(len(devices)) as pool:
        futures = [pool.submit(worker, d) for d in devices[: len(pending)]]
        try:
            return [done for future in futures for done in future.result()]
        except BaseException:
            stop.set()
            raise


def sweep(
    delays,
    indices=INDEX_NAMES,
    seeds=1,
    *,
    plant=None,
    delay_model: str = "exact",
    convention: str = "integral",
    population: int = 100,
    generations: int = 300,
    bounds="auto",
    encoding: str = "log-time",
    warm_start: bool = True,
    refine: bool = True,
    refine_steps: int = 200,
    optimizer: optax.GradientTransformation | None = None,
    operators: dict | None = None,
    selection_pressure: float = 0.08,
    non_uniform_shape: float = 3.0,
    pade_order: int = 4,
    dt: float = 0.01,
    horizon: float = 15.0,
    constraints: dict | None = None,
    objective: str = "setpoint",
    load_weight: float = 1.0,
    tune_setpoint_weight: bool = False,
    options: PIDOptions | None = None,
    precision: str = "float64",
    chunk: int | None = None,
    checkpoint=None,
    devices=None,
    distributed: bool = False,
    progress: Callable | None = None,
) -> SweepTable:
    """Tune every delay x index x seed; all runs advance together in one compiled GA.

    Args:
        delays: dead times (s).
        indices: index names to minimise (all five by default).
        seeds: a count ``N`` (seeds 0 to N - 1) or a sequence of seeds.
        plant: the plant whose delay is replaced by each of ``delays``
            (``FOPDT(1, 1)``, the paper's, by default).
        bounds: as in :func:`tune`, or a ``(len(delays), 2, 3)`` array, one
            box per delay (as the paper chose its boxes).
        chunk: runs per compiled call, at most (default
            :data:`SWEEP_CHUNK`): the memory a sweep needs grows with the
            chunk, not with the sweep. Chunks of one sweep share a compilation
            (with the exact delay model, or actuator limits, each compiles
            for its own delays). The same chunk gives the same bits; another
            chunk size may round a run's index sums differently (about
            1e-14), which can, rarely, steer its GA elsewhere.
        checkpoint: a folder; each finished chunk is written there at once
            (atomically), and a sweep started again with the same arguments
            loads the finished chunks and runs only the rest, with the
            results an uninterrupted sweep gives. A folder of a different
            sweep raises ValueError. A custom ``optimizer`` is not recorded:
            resume with the same one.
        devices: where the chunks go: None (every device of this process,
            ``jax.local_devices()``), a count (the first ones) or a list of
            devices. Each device runs one whole chunk at a time, the next
            pending one as it finishes, so the table is bit for bit the one
            device's: the chunk, not the device count, fixes the results. A
            sweep of R runs keeps n devices busy when ``chunk <= R / n``.
        distributed: True shares the sweep among the processes of a
            ``jax.distributed`` job: every process calls ``sweep`` with the
            same arguments, takes every P-th chunk (process p the chunks p,
            p + P, ...) on its own devices, and all of them return the whole
            table, the one a single process gives on a host alike (the
            report splits its work by :func:`pidjax.available_cores`).
            Different arguments, or a failure in any process, raise in every
            process. With a checkpoint, each process writes its own chunks
            (a folder all hosts share lets another process count resume
            them). Only in a job where every process calls it: one process
            alone would wait for the others. False (default): this process
            runs the whole sweep.
        progress: ``callable(stage, done, total)`` called as each chunk's
            generations and refinement steps finish; chunks running at once
            on several devices call it one at a time, their counts
            interleaved.
        The rest: as in :func:`tune`, shared by every run.

    Returns:
        :class:`SweepTable`, rows ordered by delay, then index, then seed.
    """
    template = FOPDT(1.0, 1.0, 0.0) if plant is None else plant
    if not isinstance(template, (FOPDT, SOPDT, IPDT)):
        raise ValueError(f"plant must be an FOPDT, SOPDT or IPDT; got {type(template).__name__}")
    fields = _single(template._replace(delay=0.0))
    try:
        delays = np.asarray(delays, float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"delays must be numbers; got {delays!r}") from None
    if delays.size == 0 or not np.all(np.isfinite(delays) & (delays >= 0)):
        raise ValueError(f"delays must be a non-empty list of finite delays >= 0; got {delays.tolist()}")
    names = _indices_of([indices] if isinstance(indices, str) else list(indices))
    if not names:
        raise ValueError("indices must name at least one index")
    seeds = seed_list(seeds)
    grid = [(d, n, s) for d in delays for n in names for s in seeds]
    if not isinstance(bounds, str):
        bounds = _per_delay_box(bounds, delays.size, len(grid) // delays.size)
    runs = len(grid)
    chunk = SWEEP_CHUNK if chunk is None else check_integer("chunk", chunk, 1)
    count, index = share(distributed)
    _check_progress(progress)
    settings = _shared(locals())
    described = {k: v for k, v in settings.items() if k not in ("optimizer", "bounds")}
    described.update(plant=[type(template).__name__, *map(float, fields)], grid=grid, chunk=chunk)
    described["bounds"] = bounds if isinstance(bounds, str) else np.asarray(bounds, float).tolist()
    digest = fingerprint(described)
    starts = list(range(0, runs, chunk))
    # This process's own checks; in a distributed job every process hears
    # of any failure before the first collective, so that none waits forever.
    store, failure = None, None
    try:
        devices = _check_devices(devices)
        if checkpoint is not None and not isinstance(checkpoint, (str, os.PathLike)):
            raise ValueError(f"checkpoint must be None or a folder path; got {checkpoint!r}")
        if checkpoint is not None:
            store = Checkpoint(checkpoint, digest, len(starts), runs)
    except ValueError as error:
        if count == 1:
            raise
        failure = error
    if count > 1:
        check_same_sweep(digest, failure)
    # This process's chunks: every count-th, dealt by chunk index, so that
    # each process knows its share without asking the others.
    mine = range(index, len(starts), count)
    # Every chunk runs at the full size (a short last one repeats its last
    # run), so that chunks share a compilation and a run's bits do not
    # depend on which device or process computed its chunk.
    size = min(chunk, runs)

    def run_chunk(k, device):
        take = np.minimum(np.arange(starts[k], starts[k] + size), runs - 1)
        part = dict(settings)
        if not isinstance(bounds, str) and np.ndim(bounds) == 3:
            part["bounds"] = np.asarray(bounds)[take]
        columns = [np.full(take.size, v) for v in fields]
        columns[template._fields.index("delay")] = np.array([grid[j][0] for j in take])
        names_, seeds_ = [grid[j][1] for j in take], [grid[j][2] for j in take]
        done = _run(type(template)(*columns), names_, seeds_, **part, device=device)[: min(chunk, runs - starts[k])]
        if store is not None:
            store.save(k, done)
        return k, done

    finished = {}
    try:
        with _reporting(progress):
            if store is not None:
                finished = {k: store.load(k) for k in mine}
            pending = [k for k in mine if finished.get(k) is None]
            if len(devices) == 1 or len(pending) <= 1:
                finished.update(run_chunk(k, devices[0]) for k in pending)
            else:
                finished.update(_on_devices(run_chunk, pending, devices))
    except Exception as error:
        if count == 1:
            raise
        failure = error
    if count > 1:
        finished = gather_chunks(finished, failure)
    results = [result for k in range(len(starts)) for result in finished[k]]
    return SweepTable(results)
