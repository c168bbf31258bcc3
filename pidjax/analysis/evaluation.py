"""Public entry points: argument checks, batching, and the jitted cores."""

from __future__ import annotations

import functools
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from fractions import Fraction
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pidjax._checks import check_choice, check_integer, check_plant_fields, check_positive_float, concrete
from pidjax.analysis.frequency import Margins, first_phase_crossover, nyquist_stable, sampled_margins
from pidjax.analysis.frequency import margins as _margins_one
from pidjax.analysis.frequency import ultimate as _ultimate_one
from pidjax.analysis.measures import Indices, StepMetrics, indices_from_sums, step_metrics_from_response
from pidjax.analysis.settings import DEFAULT_LOOP, RESPONSES, Loop, check_loop
from pidjax.models.controller import ANTIWINDUP_MODES, DISCRETE_METHODS, PIDOptions
from pidjax.models.delay import DelayModel, Exact, approximant, check_delay_model
from pidjax.models.linear import Realisation, has_direct_term, realise, unpadded
from pidjax.sim.dead_time import dead_time_block, delay_line_block
from pidjax.sim.digital import sampled_stable
from pidjax.sim.kernels import SIMULATORS
from pidjax.sim.linalg import expm
from pidjax.sim.loop import (
    PLANT_OPTIONS,
    LoopConfig,
    _map,
    batch_axes,
    per_member_plant,
    rational_closed_loop,
    whole_steps_tolerance,
)
from pidjax.sim.rational import loop_verdict

# Internal nodes per dead time for the exact model: the default accuracy. The
# integrals of a loop whose delays are whole numbers of steps take the cubic
# Hermite in-step model (fourth order): at 5 nodes per delay and per smallest
# time constant or filter time the worst index is 3e-5 off (ITAE at L = 0.01,
# Ziegler-Nichols, detuned, large-derivative and an ITAE-tuned controller), at
# 10 2e-7. A single delay that no substeps align takes a grid of its own for
# its integrals (see _delay_grid), and traced delays, several such delays or
# an explicit substeps one per member (see _member_grid_config). The sampled
# conventions keep the linear model on the sample grid (second order at
# whole steps), which at 10 nodes leaves ITAE about 1.5e-3 off (Ziegler-
# Nichols at L = 0.1) and at 20 4e-4.
POINTS_PER_DELAY = 10
HERMITE_POINTS = 5
INTEGRAL_POINTS_PER_DELAY = 20


def points_per_delay(integrals: bool) -> int:
    """The exact model's default internal nodes per dead time."""
    return INTEGRAL_POINTS_PER_DELAY if integrals else POINTS_PER_DELAY


# Substeps up to this many times the (linear model's) minimum are searched
# for one that makes every delay a whole number of internal steps: a delay
# with one more decimal than dt (0.337 s at dt = 0.01) is then aligned, at
# most 2.5 times the cost of the unaligned refinement and far more accurate
# (Ziegler-Nichols at L = 0.337, integrals: 6e-3 off at 4 substeps,
# unaligned; 2e-7 at 10, aligned, even with the linear in-step model).
ALIGNMENT_SEARCH = 10
UNALIGNED_REFINEMENT = 4
# Internal steps per fastest time scale for the sampled-data (limited) PID.
DIGITAL_POINTS = 20
MAX_SUBSTEPS = 2000
# The rational kernel's integration steps: at least this many per smallest
# delay (over the first FAST_DELAYS largest delays) and per smallest time
# constant; see rational_phases.
INTEGRAL_POINTS = 4
# The true dead time's integrals: internal steps per smallest time constant
# or filter time, which its second-order in-step model must resolve (at 4 per
# filter time of 0.01 s, L = 0.1, ITSE was 3e-3 off against a Pade-10 loop;
# the error falls with the square of the step).
DEAD_TIME_POINTS = 10
FAST_DELAYS = 100
# The fast stretch where the steps after it are at most half the smallest
# delay: they resolve the ringing that outlives the approximant's own fast
# dynamics (dfr2, L = 0.1, near the edge of stability: 2.7e-7 off after 25
# delays, 8.5e-8 after 100); at a step of a whole delay, after 25 delays,
# 6.2e-5 (L = 0.01).
RESOLVED_FAST_DELAYS = 25
SLOW_DELAYS = 5
# Steps per smallest delay after the fast stretch, at least, where a step
# spans several samples (see rational_phases).
COARSE_POINTS_PER_DELAY = 2
COARSE_UNITS = 8
# At most this many steps per sample: a delay or time constant below
# 4 dt / 1024 (4e-5 s at dt = 0.01) is not resolved. The squares stay exact;
# |e| may then miss sign changes inside a step.
MAX_RATIONAL_STEPS = 1024
# Internal steps per scan step of the exact model, at most: enough to hide the
# fixed cost of a scan step, few enough that the unrolled block compiles fast.
MAX_BLOCK = 10
VERDICT_POINTS = 128
# Members simulated together, by path; see _chunked. The rational kernel's
# at 128: at 512 its working set outgrows the cache (dfr2, L = 0.1, both
# cores, one comparison: 512 ran the integrals at two thirds and the sampled
# indices at a third of the throughput at 128).
CHUNK = {"rational": 128, "dead_time": 256, "digital": 1024}
MARGIN_POINTS = 4096
# A batch of concrete delays in the exact model runs as one kernel per
# internal step size, up to this many kernels (each compiles separately).
MAX_DELAY_GROUPS = 8
# Members per thread at least: smaller shares cost more in dispatch than they save.
MIN_THREAD_BATCH = 512
# The default delay model, one immutable value.
EXACT = Exact()


class Trajectory(NamedTuple):
    """Sampled closed-loop step response.

    ``output``, ``control`` and ``error`` are ``(..., n_samples)``; the
    control signal omits the impulses of an ideal derivative. ``indices``:
    the response's :class:`Indices` in the convention ``simulate`` was asked
    for, from the same simulation, else None.
    """

    time: jnp.ndarray
    output: jnp.ndarray
    control: jnp.ndarray
    error: jnp.ndarray
    stable: jnp.ndarray
    indices: Indices | None = None


# ---------------------------------------------------------------- validation


def _check_plant(plant):
    """The checked plant as the kernels take it (see :func:`pidjax.models.linear.realise`)."""
    plant = realise(plant)
    if isinstance(plant, Realisation):
        # Checked as it was realised.
        return plant
    # Made by _replace or traced when it was made, a family's plant may not
    # have been checked yet.
    check_plant_fields("plant", plant._asdict(), plant.time_constant_fields)
    return plant


def _check_options(options):
    if options is None:
        return PIDOptions()
    if not isinstance(options, PIDOptions):
        raise ValueError(f"options must be a pidjax.PIDOptions; got {type(options).__name__}")
    check_choice("options.antiwindup", options.antiwindup, ANTIWINDUP_MODES)
    check_choice("options.integral_method", options.integral_method, DISCRETE_METHODS)
    check_choice("options.derivative_method", options.derivative_method, DISCRETE_METHODS)
    numeric = {
        "filter_time": options.filter_time,
        "tracking_time": options.tracking_time,
        "setpoint_weight": options.setpoint_weight,
        "derivative_setpoint_weight": options.derivative_setpoint_weight,
    }
    if isinstance(options.output_limits, (tuple, list)):
        numeric.update({f"output_limits[{k}]": v for k, v in enumerate(options.output_limits)})
    known = {}
    for name, value in numeric.items():
        # None means "none" for the filter and tracking times only.
        known[name] = None if value is None and not name.startswith("output") else concrete(value)
        c = known[name]
        if c is not None and (not np.issubdtype(c.dtype, np.number) or np.iscomplexobj(c)):
            raise ValueError(f"options.{name} must be real numbers; got {value!r}")
    for name in ("filter_time", "tracking_time"):
        c = known[name]
        if c is not None and not (np.all(np.isfinite(c)) and np.all(c > 0)):
            raise ValueError(f"options.{name} must be > 0 and finite (or None); got {numeric[name]}")
    for name in ("setpoint_weight", "derivative_setpoint_weight"):
        c = known[name]
        if c is not None and not np.all(np.isfinite(c)):
            raise ValueError(f"options.{name} must be finite; got {c}")
    _check_sampling(options, known["filter_time"])
    if options.output_limits is not None:
        try:
            low, high = options.output_limits
        except (TypeError, ValueError):
            raise ValueError("options.output_limits must be None or a pair (u_min, u_max)") from None
        low_c, high_c = concrete(low), concrete(high)
        if low_c is not None and high_c is not None:
            if np.any(np.isnan(low_c)) or np.any(np.isnan(high_c)) or np.any(low_c >= high_c):
                raise ValueError(f"options.output_limits must have u_min < u_max; got ({low}, {high})")
    return options


def _check_sampling(options, filter_time):
    """The sample time a static positive number, and a derivative form that
    the filter allows."""
    ts = options.sample_time
    if ts is not None and (
        isinstance(ts, bool) or not isinstance(ts, (int, float, np.integer, np.floating)) or not 0 < ts < math.inf
    ):
        raise ValueError(f"options.sample_time must be None or a number > 0 (s), not traced; got {ts!r}")
    method = options.derivative_method
    if method == "backward":
        return
    if options.filter_time is None:
        raise ValueError(
            f"options.derivative_method {method!r} needs a derivative filter (options.filter_time > 0): "
            "without one the sampled derivative rings or is not causal; use 'backward'"
        )
    if method == "forward" and ts is not None:
        _check_forward_derivative(filter_time, ts, "sample_time")


def _check_forward_derivative(filter_time, step, step_name, note=""):
    """The forward derivative's pole ``1 - step / filter_time`` inside the
    unit circle: ``filter_time > step / 2``."""
    if filter_time is not None and np.any(filter_time <= step / 2):
        raise ValueError(
            f"options.derivative_method 'forward' needs filter_time > {step_name} / 2 = {step / 2:g} (its pole "
            f"1 - {step_name} / filter_time is outside the unit circle otherwise); got filter_time {filter_time}" + note
        )


def check_direct_term(plant, options: PIDOptions):
    """ValueError where a plant's direct term meets a controller that cannot
    take it: an ideal derivative (the loop ``Kd s D`` is improper). A traced
    direct term cannot be checked: the callers that trace one check the
    concrete plant first."""
    if not has_direct_term(plant, traced=False):
        return
    if options.filter_time is None:
        raise ValueError(
            "plant has a direct term D != 0 (a proper plant): with an ideal derivative the loop Kd s D is "
            "improper; give the derivative a filter, options.filter_time > 0 (--filter-time)"
        )


def _check_gains(gains):
    # Lists and scalars are float64 or the default float, never narrower.
    dtype = getattr(gains, "dtype", None)
    if dtype is not None and jnp.issubdtype(dtype, jnp.floating) and dtype.itemsize < 4:
        # The kernels compute in the gains' precision, at least single.
        raise ValueError(f"gains must be float32 or float64 (or integers); got dtype {dtype}")
    values = concrete(gains)
    if values is not None:
        if not np.issubdtype(values.dtype, np.number) or np.iscomplexobj(values):
            raise ValueError(f"gains must be real numbers; got dtype {values.dtype}")
        if values.ndim == 0 or values.shape[-1] != 3:
            raise ValueError(f"gains must have shape (..., 3) in the order (Kp, Ki, Kd); got shape {values.shape}")
        if not np.all(np.isfinite(values)):
            raise ValueError("gains must be finite")
    else:
        if jnp.ndim(gains) == 0 or jnp.shape(gains)[-1] != 3:
            raise ValueError(f"gains must have shape (..., 3); got shape {jnp.shape(gains)}")
    gains = jnp.asarray(gains)
    if not jnp.issubdtype(gains.dtype, jnp.floating):
        gains = gains.astype(jnp.result_type(float))
    return gains


# ------------------------------------------------------------------ batching


def _option_leaves(options: PIDOptions, dtype):
    leaves = {
        "setpoint_weight": options.setpoint_weight,
        "derivative_setpoint_weight": options.derivative_setpoint_weight,
    }
    if options.filter_time is not None:
        leaves["filter_time"] = options.filter_time
    if options.output_limits is not None:
        leaves["u_min"], leaves["u_max"] = options.output_limits
    if options.tracking_time is not None:
        leaves["tracking_time"] = options.tracking_time
    return {k: jnp.asarray(v, dtype) for k, v in leaves.items()}


def _field(value, dtype):
    known = concrete(value)
    return jnp.asarray(value, dtype) if known is None else np.asarray(known, dtype)


def flat_batch(gains, plant, options):
    """Broadcast everything to one flat batch; returns the pieces and the shape."""
    gains = _check_gains(gains)
    dtype = gains.dtype
    # Concrete fields stay numpy, so that under jax.jit (which stages even
    # operations on constants) the delay still shapes the static configuration.
    plant = jax.tree_util.tree_map(lambda v: _field(v, dtype), plant)
    opts = _option_leaves(options, dtype)
    leaves = jax.tree_util.tree_leaves(plant)
    shapes = [gains.shape[:-1], *(jnp.shape(v) for v in leaves), *(jnp.shape(v) for v in opts.values())]
    try:
        batch_shape = np.broadcast_shapes(*shapes)
    except ValueError:
        raise ValueError(
            f"gains of shape {gains.shape} do not broadcast with the plant and options batch shapes {shapes[1:]}"
        ) from None
    size = int(np.prod(batch_shape, dtype=int))
    flat_gains = jnp.broadcast_to(gains, (*batch_shape, 3)).reshape(size, 3)

    def flatten(v):
        if v.ndim == 0:
            return v
        if isinstance(v, np.ndarray):
            return np.broadcast_to(v, batch_shape).reshape(size)
        return jnp.broadcast_to(v, batch_shape).reshape(size)

    plant = jax.tree_util.tree_map(flatten, plant)
    opts = {k: flatten(v) for k, v in opts.items()}
    return flat_gains, plant, opts, batch_shape


def _batched(fn, gains, plant, opts):
    return jax.vmap(fn, in_axes=batch_axes((gains, plant, opts)))(gains, plant, opts)


# ------------------------------------------------------------- configuration


def _whole(ratios, tolerance) -> bool:
    """Whether every ratio is a whole number, to ``tolerance`` relative."""
    return bool(np.all(np.abs(ratios - np.round(ratios)) <= tolerance * np.maximum(1.0, ratios)))


def _aligned_substeps(delays, dt, aligned_minimum, minimum, tolerance):
    """Substeps for the exact model: if possible at least ``aligned_minimum``
    and such that every delay is a whole number of internal steps, else at
    least ``minimum``.

    Then the jumps of an ideal derivative's echoes fall on internal nodes and
    the scheme is second order (fourth with the integrals' Hermite model);
    inside a step they are smeared over it (first order), so without such a
    choice within ``ALIGNMENT_SEARCH`` times ``minimum`` the step is made
    ``UNALIGNED_REFINEMENT`` times finer than ``minimum`` instead.
    """
    ratios = np.unique(np.asarray(delays, float)) / dt
    for n in range(aligned_minimum, ALIGNMENT_SEARCH * minimum + 1):
        if _whole(ratios * n, tolerance):
            return n
    return UNALIGNED_REFINEMENT * minimum


def _exact_substeps(positive_delays, dt, integrals=False, time_scale=None, direct=False):
    """Default substeps of the exact model for these (positive) delays; for
    the integrals, and for the samples of a plant with a direct term (whose
    output's jumps set off the filter's transients a delay later), also as
    many per ``time_scale`` (the smallest time constant or filter time,
    which the delayed signal's in-step model must resolve):
    ``HERMITE_POINTS`` where the delays can be whole numbers of steps,
    ``INTEGRAL_POINTS_PER_DELAY`` and ``DEAD_TIME_POINTS`` where they cannot."""
    smallest = float(np.min(positive_delays))

    def least(per_delay, per_scale):
        n = math.ceil(per_delay * dt / smallest)
        if (integrals or direct) and time_scale is not None:
            n = max(n, math.ceil(per_scale * dt / time_scale))
        return max(1, n)

    minimum = least(points_per_delay(integrals), DEAD_TIME_POINTS)
    aligned_minimum = least(HERMITE_POINTS, HERMITE_POINTS) if integrals else minimum
    tolerance = whole_steps_tolerance(positive_delays.dtype)
    return _aligned_substeps(positive_delays, dt, aligned_minimum, minimum, tolerance)


def _least_power_of_two(x) -> float:
    """The least power of two at least ``x`` (> 0), below 1 too."""
    return 2.0 ** math.ceil(math.log2(x) - 1e-9)


def _power_of_two_steps(points_per_scale) -> int:
    """The least power of two at least ``points_per_scale`` (and 1)."""
    return int(_least_power_of_two(max(points_per_scale, 1.0)))


def _time_scales(plant, options):
    """The smallest concrete plant time constant and filter time, or None."""
    candidates = [getattr(plant, name) for name in plant.time_constant_fields]
    if options.filter_time is not None:
        candidates.append(options.filter_time)
    scales = [float(np.min(v)) for v in map(concrete, candidates) if v is not None]
    return min(scales) if scales else None


def _steps_per_sample(points_per_sample):
    """The least power of two at least ``points_per_sample`` (and 1), at most
    ``MAX_RATIONAL_STEPS``."""
    return _power_of_two_steps(min(points_per_sample, MAX_RATIONAL_STEPS))


def delay_points(delay_model: str, pade_order: int) -> int:
    """Rational integration steps per delay in the fast stretch:
    ``INTEGRAL_POINTS`` per order of the approximant. Its step response
    changes sign up to about once per order within a delay, and each
    returns at every pass around the loop (Pade 4, a load step, L = 0.01:
    IAE 6e-4 off at 4 steps per delay, 3e-6 at 16; at L = 0.1 on a grid of
    0.025 s, 8e-4 at 4, 7e-5 at 8, 1e-6 at 16; dfr2 at L = 1 on a grid of
    0.25 s, 4e-4 at 4 and 2e-9 at 8). None for the exact model (order 0),
    whose positive delays never take the rational kernel."""
    return INTEGRAL_POINTS * pade_order


def _fast_steps(delay, dt, points, coarse=False):
    """Rational integration steps per sample that resolve a delay's own fast
    dynamics: ``points`` per delay (see :func:`delay_points`); ``coarse``:
    fewer than one where that is enough (see :func:`rational_phases`)."""
    return (_coarse_steps if coarse else _steps_per_sample)(points * dt / delay)


def _coarse_steps(points_per_sample):
    """As :func:`_steps_per_sample`, but a power of two below 1 (a step of
    several samples) where fewer than one point per sample is asked."""
    if points_per_sample >= 1:
        return _steps_per_sample(points_per_sample)
    steps = _least_power_of_two(points_per_sample)
    return 1 if steps >= 1 else steps


def _stretch(samples, steps):
    """``samples`` at ``steps`` per sample, as stretches of whole steps: a
    step of ``1 / steps`` samples leaves the last few samples at one step each."""
    if steps >= 1:
        return ((samples, steps),)
    per = round(1 / steps)
    whole = samples // per * per
    return tuple((count, k) for count, k in ((whole, steps), (samples - whole, 1)) if count)


def rational_phases(delays, plant, options, dt, n_samples, substeps, points, coarse=False):
    """The stretches of the rational kernel's integration grid, as
    ``((samples, steps per sample), ...)``.

    The exact integrals need no resolution, but splitting ``|e|`` at its sign
    changes needs steps that resolve the response (see ``pidjax.sim.quadrature``):
    at least ``INTEGRAL_POINTS`` steps per smallest time constant and per
    ``SLOW_DELAYS`` smallest delays throughout, and ``points`` per smallest
    delay over the first ``FAST_DELAYS`` largest delays (``RESOLVED_FAST_DELAYS``
    where the steps after them are at most half the smallest delay), where
    the delay's own fast dynamics live. Powers of two, so that a batch of many delays
    falls into few groups (see :func:`delay_groups`). ``substeps`` given:
    that many steps per sample throughout.

    ``coarse`` (the indices alone, no samples): where those rules ask for
    less than a step per sample, a step may span several samples, but
    spans at most half the smallest delay after the fast stretch: a stable
    loop behind a delay rings at a period of two delays or more, so that
    every sign change of ``|e|`` still has four steps or more per period.
    Only behind a positive delay: without one, nothing bounds the
    closed loop's speed but the gains.
    """
    intervals = n_samples - 1
    if substeps is not None:
        return ((intervals, check_integer("substeps", substeps, 1)),)
    scale = _time_scales(plant, options)
    base = 1 if scale is None else _steps_per_sample(INTEGRAL_POINTS * dt / scale)
    positive = delays[delays > 0] if delays is not None else np.zeros(0)
    if not positive.size:
        return ((intervals, base),)
    smallest = float(np.min(positive))
    # After the fast stretch a loop behind a short delay can still ring at a
    # period of a few delays (measured: 11 delays at L = 0.001, decaying over
    # 160): at least INTEGRAL_POINTS steps per SLOW_DELAYS delays throughout.
    base = max(base, _steps_per_sample(INTEGRAL_POINTS * dt / (SLOW_DELAYS * smallest)))
    fast = _fast_steps(smallest, dt, points, coarse)
    if coarse and base == 1:
        slow = [COARSE_POINTS_PER_DELAY * dt / smallest] + ([] if scale is None else [INTEGRAL_POINTS * dt / scale])
        base = min(1, _coarse_steps(max(slow)))
    fast_delays = RESOLVED_FAST_DELAYS if dt / base <= smallest / 2 else FAST_DELAYS
    fast_samples = min(intervals, math.ceil(fast_delays * float(np.max(positive)) / dt - 1e-9))
    if base < 1:
        # The fast stretch before steps of several samples in whole units
        # of a power of two samples, at least an eighth of the horizon: the
        # grid, and so the compiled kernel, is the same for every delay of a
        # unit, not one per delay.
        unit = 1 << max(0, math.ceil(math.log2(max(intervals / COARSE_UNITS, 1.0))))
        fast_samples = min(intervals, -(-fast_samples // unit) * unit)
    if fast <= base or fast_samples == 0:
        return _stretch(intervals, base)
    return _stretch(fast_samples, fast) + (_stretch(intervals - fast_samples, base) if intervals > fast_samples else ())


class _Delays(NamedTuple):
    """What the configuration needs of a batch's delays: the concrete ones
    (None when traced), the largest (or ``Loop.max_delay``), the smallest
    positive one (None when traced), the positive ones, and whether some or
    all are zero."""

    values: np.ndarray | None
    largest: float
    smallest: float | None
    positive: np.ndarray
    any_zero: bool
    all_zero: bool


def _delays_of(plant, loop, delay_model, options) -> _Delays:
    delays, max_delay = concrete(plant.delay), loop.max_delay
    if delays is None and max_delay is None and (delay_model == "exact" or options.has_limits or options.sampled):
        raise ValueError("Loop.max_delay must be given when plant.delay is traced (it sizes the delay buffer)")
    if delays is None:
        return _Delays(None, max_delay, None, np.zeros(0), False, False)
    positive = delays[delays > 0]
    largest = float(np.max(delays))
    if max_delay is not None:
        largest = max(largest, max_delay)
    smallest = float(np.min(positive)) if positive.size else 0.0
    return _Delays(delays, largest, smallest, positive, bool(np.any(delays == 0)), not positive.size)


def _internal_steps(path, plant, loop, options, found: _Delays, integrals) -> int:
    """Internal steps per sample of the dead-time and digital kernels: the
    loop's ``substeps``, or enough for the smallest delay and time scale."""
    dt, smallest = loop.dt, found.smallest
    if loop.substeps is not None:
        n_sub = loop.substeps
    elif smallest is None:
        raise ValueError("Loop.substeps must be given when plant.delay is traced")
    else:
        scales = [smallest] if smallest > 0 else []
        if path == "digital":
            # Time scales that are traced cannot shape the step; the others do.
            time_scale = _time_scales(plant, options)
            scales += [] if time_scale is None else [time_scale]
            n_sub = math.ceil(DIGITAL_POINTS * dt / min(scales)) if scales else 1
        else:
            scale = _time_scales(plant, options)
            n_sub = _exact_substeps(found.positive, dt, integrals, scale, has_direct_term(plant))
        n_sub = max(1, n_sub)
        if n_sub > MAX_SUBSTEPS:
            raise ValueError(
                f"dt = {dt} is too coarse for the smallest time scale {min(scales or [smallest])} s: it would need "
                f"{n_sub} internal steps per sample (at most {MAX_SUBSTEPS}); pass a smaller dt or substeps"
            )
    h = dt / n_sub
    if path == "dead_time" and smallest is not None and smallest > 0 and smallest < h * (1 - 1e-9):
        raise ValueError(
            f"substeps = {n_sub} gives an internal step {h} longer than the smallest delay {smallest}; "
            "the exact model needs at least one internal step per delay"
        )
    return n_sub


def _controller_steps(sample_time, dt, n_sub, explicit):
    """``(substeps, internal steps per controller sample)``: an internal
    step that divides both the sample grid's ``dt`` and the controller's
    sample time, at least as fine as ``n_sub`` steps per sample."""
    ratio = Fraction(sample_time / dt).limit_denominator(MAX_SUBSTEPS)
    if not math.isclose(float(ratio) * dt, sample_time, rel_tol=1e-9):
        raise ValueError(
            f"options.sample_time = {sample_time} and Loop.dt = {dt} must have a common internal step: their ratio "
            f"a fraction p / q with q <= {MAX_SUBSTEPS}; choose a dt that divides the sample time"
        )
    q = ratio.denominator
    if explicit and n_sub % q:
        raise ValueError(
            f"Loop.substeps = {n_sub} must be a multiple of {q} for the sample time {sample_time} on dt = {dt}"
        )
    n_sub = -(-n_sub // q) * q
    if n_sub > MAX_SUBSTEPS:
        raise ValueError(
            f"options.sample_time = {sample_time} on Loop.dt = {dt} needs {n_sub} internal steps per sample "
            f"(at most {MAX_SUBSTEPS}); choose a dt that divides the sample time"
        )
    return n_sub, n_sub * ratio.numerator // q


def loop_config(plant, loop, options, with_trajectory, load=False, integrals=False):
    """Static configuration of ``loop`` (a :class:`Loop`) with the checked
    ``options``: the paths needed for this batch of delays."""
    delay_model, pade_order = check_delay_model(loop.delay_model)
    dt, n_samples, substeps = loop.dt, loop.samples, loop.substeps
    found = _delays_of(plant, loop, delay_model, options)
    delays, largest, smallest, positive, any_zero, all_zero = found
    if options.has_limits or options.sampled:
        path = "digital"
    elif delay_model == "exact" and not all_zero:
        path = "dead_time"
    else:
        path = "rational"

    phases = ()
    if integrals and path != "rational":
        # Zero delays of the exact model take the rational path (see _run) on these phases.
        phases = rational_phases(None, plant, options, dt, n_samples, None, None)
    if path == "rational":
        n_sub = 1
        if integrals:
            points = delay_points(delay_model, pade_order)
            # The indices alone may take steps of several samples; samples need a step per sample.
            index_phases = rational_phases(delays, plant, options, dt, n_samples, substeps, points, True)
            phases = index_phases
            if with_trajectory:
                phases = rational_phases(delays, plant, options, dt, n_samples, substeps, points)
    else:
        n_sub = _internal_steps(path, plant, loop, options, found, integrals)
    controller_steps = 1
    if options.sampled:
        n_sub, controller_steps = _controller_steps(options.sample_time, dt, n_sub, loop.substeps is not None)
    h = dt / n_sub
    if options.has_limits and not options.sampled and options.derivative_method == "forward":
        # Unsampled, the controller's methods apply at the internal step.
        note = f"; h = Loop.dt / Loop.substeps = {h:g}, the internal step"
        _check_forward_derivative(concrete(options.filter_time), h, "h", note)
    buffer_length, aligned, common_steps, block, slots = _dead_time_layout(path, delays, positive, largest, h, n_sub)
    config = LoopConfig(
        path=path,
        delay_model=delay_model,
        pade_order=pade_order,
        dt=dt,
        n_samples=n_samples,
        substeps=n_sub,
        buffer_length=buffer_length,
        block=block,
        aligned=aligned,
        common_steps=common_steps,
        slots=slots,
        has_filter=options.has_filter,
        antiwindup=options.antiwindup,
        with_trajectory=with_trajectory,
        load=load,
        integrals=integrals,
        phases=phases,
        direct=has_direct_term(plant),
        controller_steps=controller_steps,
        sampled=options.sampled,
        integral_method=options.integral_method,
        derivative_method=options.derivative_method,
    )
    # A zero delay among positive ones in the exact model takes the rational
    # (delay-free) path for those entries.
    mixed = path == "dead_time" and any_zero
    if path == "rational" and integrals and index_phases != phases:
        # The samples from the sampled kernel (exact at every sample); the
        # indices on steps that span several samples.
        index_config = config._replace(with_trajectory=False, phases=index_phases)
        return config._replace(integrals=False, phases=(), index_grid=index_config), mixed
    if path == "dead_time" and integrals and not aligned:
        scale = _time_scales(plant, options)
        grid = None
        if substeps is None and not any_zero:
            grid = _delay_grid(positive, dt, n_samples, scale)
        if grid is not None:
            index_config = _delay_grid_config(config, grid, delays, positive, largest)
        else:
            index_config = _member_grid_config(config, _least_member_step(h, substeps, smallest, scale), largest)
        if not with_trajectory:
            return index_config, mixed
        # The samples stay on the sample grid; the indices come from the
        # delay's grid or each member's.
        config = config._replace(integrals=False, index_grid=index_config)
    return config, mixed


def _dead_time_layout(path, delays, positive, largest, h, n_sub):
    """The dead-time kernel's delay line at internal step ``h``, ``n_sub``
    steps per sample: ``(buffer_length, aligned, common_steps, block, slots)``."""
    if path == "rational":
        return 1, False, None, 1, 0
    # The digital kernel too keeps a line of past inputs.
    buffer_length = int(math.ceil(largest / h + 1e-9)) + 2
    if path != "dead_time" or delays is None or not positive.size:
        # A traced delay may be as short as one internal step: block 1.
        return buffer_length, False, None, 1, 0
    smallest = float(np.min(positive))
    steps = np.unique(positive).astype(float) / h
    tolerance = whole_steps_tolerance(positive.dtype)
    aligned = _whole(steps, tolerance)
    common_steps = int(round(float(steps[0]))) if aligned and delays.ndim == 0 else None
    block, slots = dead_time_block(int(math.floor(smallest / h * (1 + tolerance))), n_sub, MAX_BLOCK), 0
    if common_steps is not None:
        # A shared delay that is a whole number of not much shorter blocks
        # is read a block at a time, without per-member gathers.
        line_block = delay_line_block(common_steps, n_sub, MAX_BLOCK)
        if 2 * line_block >= block:
            block, slots = line_block, common_steps // line_block
    return buffer_length, aligned, common_steps, block, slots


def _delay_grid(positive, dt, n_samples, time_scale):
    """The internal grid of a single delay that no number of substeps near
    the default makes a whole number of steps: ``(h, whole_steps, tail)``
    with ``h = L / n`` (``HERMITE_POINTS`` per delay and per ``time_scale``,
    as for an aligned delay), the horizon ``whole_steps`` of them and a last
    ``tail`` of one; None for several delays.

    The echoes of an ideal derivative jump at whole multiples of the delay:
    on this grid they fall on nodes, and the integrals keep the Hermite
    model's fourth order, where a grid of the sample interval would smear
    every jump over a step (first order: ITAE 1.3e-2 off at L = 0.00997, dt
    = 0.01, even at 84 steps per delay).
    """
    values = np.unique(positive)
    if values.size != 1:
        return None
    delay = float(values[0])
    n = HERMITE_POINTS
    if time_scale is not None:
        n = max(n, math.ceil(HERMITE_POINTS * delay / time_scale))
    h = delay / n
    ratio = (n_samples - 1) * dt / h
    tolerance = whole_steps_tolerance(positive.dtype)
    whole = math.floor(ratio * (1 + tolerance))
    tail = max(0.0, ratio - whole)
    return h, whole, tail if tail > tolerance * max(1.0, ratio) else 0.0


def _delay_grid_config(config, grid, delays, positive, largest):
    """``config`` for the indices alone on the delay's grid (see :func:`_delay_grid`)."""
    h, whole, tail = grid
    layout = _dead_time_layout("dead_time", delays, positive, largest, h, 1)
    buffer_length, aligned, common_steps, block, slots = layout
    return config._replace(
        dt=h,
        n_samples=whole + 1,
        substeps=1,
        buffer_length=buffer_length,
        block=block,
        aligned=aligned,
        common_steps=common_steps,
        slots=slots,
        with_trajectory=False,
        integrals=True,
        tail=tail,
    )


def _least_member_step(h, substeps, smallest, time_scale):
    """The least internal step of members on grids of their own (see
    :func:`_member_grid_config`): the step ``dt / substeps`` asked for (a
    traced delay needs it); else ``HERMITE_POINTS`` per smallest delay and
    per ``time_scale``, as on an aligned grid."""
    if substeps is not None:
        return h
    return min(smallest, time_scale or smallest) / HERMITE_POINTS


def _member_grid_config(config, least, largest):
    """``config`` for the indices alone, each member on a grid of its own
    (``LoopConfig.grid``): delays that no grid of the batch divides."""
    # The kernel's steps (see LoopConfig.grid): a member's last part starts
    # within them, at h >= least.
    n_steps = int(math.ceil(config.horizon / least * (1 - 1e-9)))
    return config._replace(
        dt=least,
        n_samples=n_steps,
        substeps=1,
        buffer_length=int(math.ceil(largest / least + 1e-9)) + 2,
        block=1,
        aligned=True,
        common_steps=None,
        slots=0,
        with_trajectory=False,
        integrals=True,
        grid=(least, config.dt, config.n_samples),
    )


# --------------------------------------------------------------- the kernels


def _rational_stable(gains, plant, opts, cfg):
    """The rational kernel's verdict for one controller (see ``transition_verdict``).

    Not eigenvalues of the closed-loop matrix: LAPACK's per-matrix calls cost
    more than the whole simulation. Not a Routh table either: a nearly
    improper derivative (1 + Kd C B small) puts one pole orders of magnitude
    faster than the rest, and the Routh table of so stiff a polynomial loses
    the slow ones, while in ``exp(F dt)`` that pole is simply near zero.
    """
    loop = rational_closed_loop(gains, plant, opts, cfg)
    finite = jnp.all(jnp.isfinite(loop.f_matrix))
    transition = expm(jnp.where(finite, loop.f_matrix, 0.0) * cfg.dt)
    return loop_verdict(loop, transition, 0) & finite


def _stable(gains, plant, opts, cfg, n_points=VERDICT_POINTS):
    if cfg.sampled:
        return sampled_stable(gains, plant, opts, cfg)
    if cfg.delay_model == "exact":
        return nyquist_stable(gains, plant, opts, has_filter=cfg.has_filter, n_points=n_points)
    return _rational_stable(gains, plant, opts, cfg)


def _select(mask, when_true, when_false):
    """Per-member choice between two batch-first results."""

    def pick(x, y):
        return jnp.where(jnp.reshape(mask, mask.shape + (1,) * (jnp.ndim(x) - 1)), x, y)

    return jax.tree_util.tree_map(pick, when_true, when_false)


def _chunked(fn, gains, plant, opts, chunk, runs=1):
    """``fn`` over the flat batch in sequential chunks of ``chunk`` members.

    A time step touches a few dozen numbers per member; in chunks of one to
    a few hundred members (``CHUNK``) that working set stays in the CPU cache for
    the whole scan instead of streaming through memory at every step. A
    batch of ``runs`` of members that share a plant goes in chunks of whole
    runs, or of equal parts of one (see :func:`_chunked_runs`).
    """
    size = gains.shape[0]
    if runs > 1:
        return _chunked_runs(fn, gains, plant, opts, chunk, runs)
    if chunk is None or size <= chunk:
        return fn(gains, plant, opts)
    n_chunks = -(-size // chunk)
    padded = n_chunks * chunk

    def split(v):
        if jnp.ndim(v) == 0:
            # Shared scalars ride along, one copy per chunk, and stay scalars.
            return jnp.broadcast_to(v, (n_chunks,))
        # Padding repeats the last member, so it is as well-behaved as the batch.
        v = jnp.concatenate([v, jnp.repeat(v[-1:], padded - size, axis=0)])
        return jnp.reshape(v, (n_chunks, chunk, *v.shape[1:]))

    out = jax.lax.map(lambda args: fn(*args), jax.tree_util.tree_map(split, (gains, plant, opts)))
    return jax.tree_util.tree_map(lambda v: jnp.reshape(v, (padded, *v.shape[2:]))[:size], out)


def _chunked_runs(fn, gains, plant, opts, chunk, runs):
    """:func:`_chunked` of a batch whose consecutive ``runs`` members share a
    plant. Each chunk holds ``k`` whole runs of ``per`` members, or, for runs
    longer than a chunk, one equal part of one run (``k = 1``): its plant's
    leaves are then ``(k,)`` (a scalar for ``k = 1``), which the dead-time
    kernel sets up once a run and whose block map is one product per plant
    (see ``pidjax.sim.loop.plant_groups``)."""
    size = gains.shape[0]
    n_runs = size // runs
    parts = -(-runs // chunk)
    per = -(-runs // parts)
    k = min(max(1, chunk // runs), n_runs) if parts == 1 else 1
    n_chunks = -(-(n_runs * parts) // k)

    def pad(v, length, axis):
        # Padding repeats the last entry, so it is as well-behaved as the batch.
        extra = length - v.shape[axis]
        return jnp.concatenate([v, jnp.repeat(jnp.take(v, jnp.array([-1]), axis=axis), extra, axis=axis)], axis=axis)

    def split_members(v):
        if jnp.ndim(v) == 0:
            return jnp.broadcast_to(v, (n_chunks,))
        v = pad(jnp.reshape(v, (n_runs, runs, *v.shape[1:])), parts * per, 1)
        v = pad(jnp.reshape(v, (n_runs * parts, per, *v.shape[2:])), n_chunks * k, 0)
        return jnp.reshape(v, (n_chunks, k * per, *v.shape[2:]))

    def split_plant(v):
        if jnp.ndim(v) == 0:
            return jnp.broadcast_to(v, (n_chunks,))
        v = pad(jnp.repeat(v[::runs], parts), n_chunks * k, 0)
        return jnp.reshape(v, (n_chunks,) if k == 1 else (n_chunks, k))

    split = (
        split_members(gains),
        jax.tree_util.tree_map(split_plant, plant),
        jax.tree_util.tree_map(split_members, opts),
    )
    out = jax.lax.map(lambda args: fn(*args), split)

    def joined(v):
        v = jnp.reshape(v, (n_chunks * k, per, *v.shape[2:]))[: n_runs * parts]
        return jnp.reshape(jnp.reshape(v, (n_runs, parts * per, *v.shape[2:]))[:, :runs], (size, *v.shape[2:]))

    return jax.tree_util.tree_map(joined, out)


def _plant_rows(plant, size: int):
    """The batched plant leaves as ``(size, leaves)`` rows, one per member;
    None where the plant is shared or a leaf is traced."""
    leaves = [concrete(v) for v in jax.tree_util.tree_leaves(plant) if jnp.ndim(v)]
    if not leaves or any(v is None for v in leaves):
        return None
    return np.stack([np.reshape(v, size) for v in leaves], axis=1)


def _runs_of(rows) -> int:
    """The largest divisor of the batch for which every run of consecutive ``rows`` has one plant."""
    changes = np.flatnonzero(np.any(rows[1:] != rows[:-1], axis=1)) + 1
    return int(np.gcd.reduce(np.append(changes, rows.shape[0])))


def plant_runs(plant, size: int) -> int:
    """The length of the runs of consecutive members of a flat batch of
    ``size`` that share a plant: the largest divisor of ``size`` for which
    every run has one plant; 1 where the plant is traced or shared."""
    rows = _plant_rows(plant, size)
    return 1 if rows is None else _runs_of(rows)


def _plant_order(plant, size: int):
    """The members sorted by plant where that makes longer runs of a shared
    plant (see :func:`plant_runs`), as a broadcast of controllers against
    plants interleaves them; else None."""
    rows = _plant_rows(plant, size)
    if rows is None:
        return None
    _, which, counts = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
    if int(np.gcd.reduce(counts)) <= _runs_of(rows):
        return None
    return np.argsort(np.reshape(which, size), kind="stable")


def _laid_out(config, size, plant, opts):
    """The dispatch's ``(cfg, mixed)`` for a flat batch of ``size`` with the
    runs of its members that share a plant (see :func:`plant_runs`): on the
    dead-time kernel, whose plant set-up and block map they share, where
    the options the plant involves are shared by the batch."""
    cfg, mixed = config
    if cfg.path != "dead_time" or any(jnp.ndim(opts.get(name, 0.0)) for name in PLANT_OPTIONS):
        return config
    runs = plant_runs(plant, size)
    if runs == 1:
        return config
    if cfg.index_grid is not None:
        cfg = cfg._replace(index_grid=cfg.index_grid._replace(plant_runs=runs))
    return cfg._replace(plant_runs=runs), mixed


def _run(gains, plant, opts, cfg, mixed, judge=True):
    """The simulation of the flat batch and its stability verdict (None
    without ``judge``, for a second simulation of a batch already judged)."""

    def simulate_and_judge(g, p, o):
        result = SIMULATORS[cfg.path](g, p, o, cfg)
        if result.stable is not None or not judge:
            return result, result.stable
        # The verdict is a boolean: no gradient flows through it, so none is traced.
        frozen = jax.lax.stop_gradient((g, per_member_plant(p, g.shape[0]), o))
        return result, _batched(lambda *args: _stable(*args, cfg), *frozen)

    zero_delay = plant.delay == 0
    if mixed:
        # Zero delays still pass through the dead-time kernel, harmlessly as
        # long as its block, and their results are then replaced.
        plant_for_kernel = plant._replace(delay=jnp.where(zero_delay, cfg.block * cfg.dt / cfg.substeps, plant.delay))
    else:
        plant_for_kernel = plant
    result, stable = _chunked(simulate_and_judge, gains, plant_for_kernel, opts, CHUNK[cfg.path], cfg.plant_runs)
    if mixed:
        # Members without delay take the exact, delay-free rational path.
        zero_delay = jnp.broadcast_to(zero_delay, result.diverged.shape)
        no_delay_cfg = cfg._replace(path="rational", substeps=1)
        if cfg.grid:
            # The rational path's phases are in samples of the sample grid.
            no_delay_cfg = no_delay_cfg._replace(dt=cfg.grid[1], n_samples=cfg.grid[2], grid=())
        # Its own verdict is taken below; the dead-time kernel's result has none.
        direct = SIMULATORS["rational"](gains, plant, opts, no_delay_cfg)._replace(stable=None)
        result = _select(zero_delay, direct, result)
        if stable is not None:
            direct_stable = _batched(lambda g, p, o: _rational_stable(g, p, o, no_delay_cfg), gains, plant, opts)
            stable = jnp.where(zero_delay, direct_stable, stable)
    return result, stable


@partial(jax.jit, static_argnames=("cfg", "mixed", "convention"))
def _evaluate_flat(gains, plant, opts, cfg, mixed, convention):
    result, stable = _run(gains, plant, opts, cfg, mixed)
    ok = stable & ~result.diverged
    return _indices(result, cfg, convention, ok)


def _indices(result, cfg, convention, ok):
    return indices_from_sums(
        result.sums, result.first_error, result.last_error, cfg.n_samples, cfg.dt, convention, ok, cfg.horizon
    )


@partial(jax.jit, static_argnames=("cfg", "mixed"))
def _simulate_flat(gains, plant, opts, cfg, mixed):
    result, stable = _run(gains, plant, opts, cfg, mixed)
    return result.output, result.control, stable & ~result.diverged


@partial(jax.jit, static_argnames=("cfg", "mixed", "convention"))
def _simulate_indices_flat(gains, plant, opts, cfg, mixed, convention):
    """The response and its indices, from one simulation, or two where the
    indices take the delay's own grid (``cfg.index_grid``)."""
    result, stable = _run(gains, plant, opts, cfg, mixed)
    ok = stable & ~result.diverged
    if cfg.index_grid is None:
        return result.output, result.control, ok, _indices(result, cfg, convention, ok)
    on_grid, _ = _run(gains, plant, opts, cfg.index_grid, mixed, judge=False)
    indices = _indices(on_grid, cfg.index_grid, convention, stable & ~on_grid.diverged)
    return result.output, result.control, ok, indices


def _final_value(gains, plant, opts):
    """DC gain of the closed loop from setpoint to output."""
    kp, ki = gains[..., 0], gains[..., 1]
    b = opts["setpoint_weight"]
    # With an integrator in the plant and none in the PID, y settles where the
    # PID's output is zero, at b r.
    dc_gain = plant.dc_gain() if isinstance(plant, Realisation) else plant.gain
    loop_gain = dc_gain * kp
    without_integral = loop_gain * b / jnp.where(1.0 + loop_gain == 0, 1.0, 1.0 + loop_gain)
    without_integral = jnp.where(plant.integrators > 0, b + 0.0 * kp, without_integral)
    return jnp.where(ki != 0, 1.0, without_integral)


@partial(jax.jit, static_argnames=("cfg", "mixed", "rise_limits", "settling_band"))
def _step_metrics_flat(gains, plant, opts, cfg, mixed, rise_limits, settling_band):
    output, _, stable = _simulate_flat(gains, plant, opts, cfg, mixed)
    time = jnp.arange(cfg.n_samples, dtype=output.dtype) * cfg.dt
    final = _final_value(gains, plant, opts)
    return step_metrics_from_response(
        time, output, final, settling_band=settling_band, rise_limits=rise_limits, stable=stable
    )


@partial(jax.jit, static_argnames=("cfg", "peaks"))
def _margins_flat(gains, plant, opts, cfg, peaks):
    def one(g, p, o):
        stable = _stable(g, p, o, cfg, n_points=MARGIN_POINTS)
        if cfg.sampled:
            return sampled_margins(g, p, o, cfg, n_points=MARGIN_POINTS, stable=stable, peaks=peaks)
        return _margins_one(
            g,
            p,
            o,
            delay_model=cfg.delay_model,
            pade_order=cfg.pade_order,
            has_filter=cfg.has_filter,
            n_points=MARGIN_POINTS,
            stable=stable,
            peaks=peaks,
        )

    return _batched(one, gains, plant, opts)


# ------------------------------------------------------------------- public


def _reshape(tree, batch_shape):
    return jax.tree_util.tree_map(lambda v: jnp.reshape(v, (*batch_shape, *jnp.shape(v)[1:])), tree)


def checked_batch(gains, plant, loop):
    """The checked arguments of the public functions: the loop, its checked
    options, and the flat batch."""
    check_loop(loop)
    plant = _check_plant(plant)
    options = _check_options(loop.options)
    check_direct_term(plant, options)
    flat_gains, flat_plant, opts, batch_shape = flat_batch(gains, plant, options)
    return options, flat_gains, flat_plant, opts, batch_shape


def delay_groups(plant, options, dt, path, substeps, integrals=False, points=None):
    """Members that share an internal step, or None for a single kernel.

    One kernel must take the step of its smallest delay, so in a batch from
    0.01 s to 1 s every member would pay the ten substeps that 0.01 s needs.
    Grouped by the step each delay needs alone, the large delays run at one
    substep; each group runs a program of its own (see :func:`_dispatch`). The rational
    kernel's integrals are grouped alike, by their fine stretch's steps at
    ``points`` per delay (see :func:`delay_points`).
    """
    delays = concrete(plant.delay)
    grouped = path == "dead_time" or (path == "rational" and integrals)
    if not grouped or substeps is not None or delays is None or delays.ndim == 0:
        return None
    values, inverse = np.unique(delays, return_inverse=True)
    direct = has_direct_term(plant)

    def key(v):
        if v == 0:
            return 0
        if path == "rational":
            return _fast_steps(v, dt, points, coarse=True)
        n = _exact_substeps(np.array([v]), dt, integrals, scale, direct)
        if integrals and not _whole(np.array([v * n / dt]), whole_steps_tolerance(delays.dtype)):
            # Integrated on its own grid (see _delay_grid): a group of its own.
            return -float(v)
        return n

    scale = _time_scales(plant, options)
    keys = np.array([key(v) for v in values])[inverse]
    groups = [np.flatnonzero(keys == k) for k in np.unique(keys)]
    if len(groups) > MAX_DELAY_GROUPS:
        groups = _merged_groups(groups, np.reshape(delays, -1), plant, options)
    return groups if 1 < len(groups) <= MAX_DELAY_GROUPS else None


def _merged_groups(groups, delays, plant, options):
    """More groups than kernels of one call, merged: the zero delays' own,
    and the rest by the internal step their members need alone (which
    follows their delay and their own smallest time scale), in ranges of a
    factor ``2**width`` from the least, ``width`` the least whole number that
    leaves at most ``MAX_DELAY_GROUPS`` groups. A member then runs at most
    ``2**width`` times finer than alone, where one kernel for all would run
    every member at the step of the batch's shortest delay or time scale."""
    zero = [members for members in groups if delays[members[0]] == 0]
    rest = [members for members in groups if delays[members[0]] > 0]
    room = MAX_DELAY_GROUPS - len(zero)
    if room < 1:
        return groups
    scales = [concrete(getattr(plant, name)) for name in plant.time_constant_fields]
    if options.filter_time is not None:
        scales.append(concrete(options.filter_time))
    need = delays
    for value in scales:
        if value is not None:
            need = np.minimum(need, np.broadcast_to(value, delays.shape))
    least = np.log2([np.min(need[members]) for members in rest])
    width = 1
    while np.unique(np.floor((least - least.min()) / width)).size > room:
        width += 1
    ranges = np.floor((least - least.min()) / width)
    merged = [
        np.sort(np.concatenate([m for m, r in zip(rest, ranges, strict=True) if r == v])) for v in np.unique(ranges)
    ]
    return zero + merged


@jax.jit
def _assemble(outs, positions):
    """The threads' outputs in member order."""
    return jax.tree_util.tree_map(lambda *leaves: jnp.take(jnp.concatenate(leaves), positions, axis=0), *outs)


def available_cores() -> int:
    """CPU cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def _check_threads(threads):
    if threads is None:
        return available_cores()
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        raise ValueError(f"threads must be a positive integer or None (every available core); got {threads!r}")
    return int(threads)


_POOL: tuple[ThreadPoolExecutor, int] | None = None
_POOL_LOCK = threading.Lock()


def _pool(workers: int) -> ThreadPoolExecutor:
    """A shared pool of at least ``workers`` threads (a smaller one is replaced)."""
    global _POOL
    with _POOL_LOCK:
        if _POOL is None or _POOL[1] < workers:
            if _POOL is not None:
                _POOL[0].shutdown(wait=False)
            _POOL = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="pidjax"), workers
        return _POOL[0]


def _is_traced(tree) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(tree))


def _single_valued(tree, members):
    """Per leaf: whether it holds one concrete value over ``members``."""

    def one_value(v):
        value = concrete(v)
        return value is not None and (value.ndim == 0 or bool(np.all(value[members] == value[members[0]])))

    return jax.tree_util.tree_map(one_value, tree)


def _subset(tree, members, single):
    """The leaves of ``members``; a leaf of one value there (see
    :func:`_single_valued`) as a scalar, so that the kernel shares the plant's
    discretisation and, for a single delay, reads its delay line a block at a
    time."""
    return jax.tree_util.tree_map(
        lambda v, one: v if jnp.ndim(v) == 0 else (v[members[0]] if one else v[members]), tree, single
    )


def _dispatch(flat_fn, static, g, p, o, loop, options, with_trajectory, threads, load=False, integrals=False):
    """``flat_fn(g, p, o, cfg, mixed, *static)`` over the flat batch.

    Concrete delays of the exact model run as one kernel per internal step
    (see :func:`delay_groups`), each a program of its own. Outside a trace,
    a large batch is split into up to ``threads`` equal parts of at least
    ``MIN_THREAD_BATCH`` members, and the parts of every group run at once
    from a thread pool of up to ``threads`` workers: XLA runs each compiled
    loop on one core, and equal parts share one compilation. The workers run
    under the caller's float64 setting (JAX keeps a ``with
    jax.enable_x64(...)`` per thread).
    """

    def configure(plant):
        return loop_config(plant, loop, options, with_trajectory, load, integrals)

    size = g.shape[0]
    whole = configure(p)
    points = delay_points(*check_delay_model(loop.delay_model))
    groups = delay_groups(p, options, loop.dt, whole[0].path, loop.substeps, integrals, points)
    traced = _is_traced((g, p, o))
    workers = 1 if traced else min(threads, max(1, size // MIN_THREAD_BATCH))
    order = _plant_order(p, size) if whole[0].path == "dead_time" else None
    if groups is None and workers == 1 and order is None:
        return flat_fn(g, p, o, *_laid_out(whole, size, p, o), *static)
    groups = groups or [np.arange(size)]
    if order is not None:
        # Each group's members by plant (see _laid_out).
        rank = np.empty(size, int)
        rank[order] = np.arange(size)
        groups = [members[np.argsort(rank[members], kind="stable")] for members in groups]
    single = [(_single_valued(p, members), _single_valued(o, members)) for members in groups]

    def take(members, group):
        plant_single, option_single = single[group]
        plant = _subset(p, members, plant_single)
        if isinstance(plant, Realisation):
            # A group of low orders in a batch padded to a high one.
            plant = unpadded(plant)
        return g[members], plant, _subset(o, members, option_single)

    configs = tuple(
        configure(_subset(p, members, plant_single)) for members, (plant_single, _) in zip(groups, single, strict=True)
    )
    # Each worker takes an equal, padded share of every group.
    shares = [-(-len(members) // workers) for members in groups]
    assignments = []
    for w in range(workers):
        assigned = []
        for members, share in zip(groups, shares, strict=True):
            piece = members[w * share : (w + 1) * share]
            fill = piece[-1] if piece.size else members[-1]
            assigned.append(np.concatenate([piece, np.full(share - piece.size, fill, dtype=members.dtype)]))
        assignments.append(assigned)

    x64 = bool(jax.config.jax_enable_x64)
    # Every group of every worker's share, a program of its own: a group's
    # program is the one a call of that group alone runs (and compiles, or
    # loads from a cache, once for both), and on several cores the groups
    # compile and run at once.
    tasks = [(assigned[i], i) for assigned in assignments for i in range(len(groups))]

    def run(task):
        members, group = task
        taken = take(members, group)
        with jax.enable_x64(x64):
            return flat_fn(*taken, *_laid_out(configs[group], len(members), taken[1], taken[2]), *static)

    if traced or len(tasks) == 1:
        # A trace belongs to its thread.
        outs = [run(task) for task in tasks]
    else:
        outs = list(_pool(min(threads, len(tasks))).map(run, tasks))
    members = np.concatenate([members for members, _ in tasks])
    # Each member's first row; the padding rows repeat members computed elsewhere.
    _, positions = np.unique(members, return_index=True)
    return _assemble(tuple(outs), jnp.asarray(positions))


def _float64_unless_float32(fn):
    """Run ``fn`` in float64 when JAX's default is float32
    (``jax_enable_x64`` off) and nothing asks for float32: float32 is not safe
    in the paper's setting (the time-weighted indices at short delays or long
    horizons, see the documentation's precision notes). float32 gains, or a call traced in
    float32, keep float32 arithmetic; results come back in JAX's default
    dtype, so a caller without x64 still gets float32 arrays."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        given = getattr(args[0] if args else kwargs.get("gains"), "dtype", None)
        if jax.config.jax_enable_x64 or _is_traced((args, kwargs)) or given == np.float32:
            return fn(*args, **kwargs)
        with jax.enable_x64(True):
            out = fn(*args, **kwargs)
        return jax.tree.map(lambda v: v.astype(jnp.float32) if getattr(v, "dtype", None) == jnp.float64 else v, out)

    return wrapper


@_float64_unless_float32
def evaluate(
    gains,
    plant,
    *,
    loop: Loop = DEFAULT_LOOP,
    response: str = "setpoint",
    threads: int | None = None,
) -> Indices:
    """The five performance indices of the unit setpoint step response
    (or of a unit load step, see ``response``).

    Args:
        gains: ``(..., 3)`` array of (Kp, Ki, Kd) of the ideal parallel PID.
        plant: ``FOPDT``, ``SOPDT``, ``IPDT``, ``TransferFunction``,
            ``StateSpace`` or a list of plants (see :func:`pidjax.stack`); its
            batch axes broadcast with the gains' batch shape.
        loop: how the loop is simulated and its indices measured, a
            :class:`pidjax.Loop`: the delay model, the convention of the
            indices, the sample time and horizon, the controller's options,
            the internal steps.
        response: ``"setpoint"`` or ``"load"``, see :data:`pidjax.RESPONSES`.
        threads: how many parts a large batch is split into (each of at
            least 512 members), run at once on as many cores; by default every
            core this process may use (:func:`available_cores`). Results do not
            depend on it beyond round-off. Inside ``jax.jit`` or ``vmap`` the
            batch runs as one part.

    Returns:
        :class:`Indices`, each field of the broadcast batch shape. The
        arithmetic is float64 unless the gains are float32 (or the call is
        traced in float32), whatever ``jax_enable_x64`` says; with x64 off
        the results come back as float32 arrays (see the documentation's
        Precision). The same holds for :func:`simulate`,
        :func:`step_metrics` and :func:`margins`.
    """
    check_choice("response", response, RESPONSES)
    threads = _check_threads(threads)
    options, g, p, o, batch_shape = checked_batch(gains, plant, loop)
    integrals = loop.convention == "integral"
    args = (loop, options, False, threads, response == "load", integrals)
    return _reshape(_dispatch(_evaluate_flat, (loop.convention,), g, p, o, *args), batch_shape)


@_float64_unless_float32
def simulate(
    gains,
    plant,
    *,
    loop: Loop = DEFAULT_LOOP,
    response: str = "setpoint",
    indices: bool = False,
    threads: int | None = None,
) -> Trajectory:
    """Sampled step response (time, output, control, error) to the setpoint
    or, with ``response="load"``, to a unit load step; see :func:`evaluate`.
    The control is the controller's output, without the load. With
    ``indices=True`` the trajectory also holds the indices of the same
    simulation in the loop's convention (for ``"integral"`` the integrals of
    the continuous response, which its samples cannot give)."""
    check_choice("response", response, RESPONSES)
    if not isinstance(indices, (bool, np.bool_)):
        raise ValueError(f"indices must be True or False; got {indices!r}")
    threads = _check_threads(threads)
    options, g, p, o, batch_shape = checked_batch(gains, plant, loop)
    load = response == "load"
    found = None
    if not indices:
        flat = _dispatch(_simulate_flat, (), g, p, o, loop, options, True, threads, load)
        output, control, stable = _reshape(flat, batch_shape)
    else:
        integrals = loop.convention == "integral"
        static = (loop.convention,)
        flat = _dispatch(_simulate_indices_flat, static, g, p, o, loop, options, True, threads, load, integrals)
        output, control, stable, found = _reshape(flat, batch_shape)
    time = jnp.arange(loop.samples, dtype=output.dtype) * loop.dt
    setpoint = 0.0 if load else 1.0
    return Trajectory(time, output, control, setpoint - output, stable, found)


@_float64_unless_float32
def step_metrics(
    gains,
    plant,
    *,
    loop: Loop = DEFAULT_LOOP,
    settling_band: float = 0.05,
    rise_limits: tuple[float, float] = (0.0, 0.95),
    threads: int | None = None,
) -> StepMetrics:
    """Overshoot, settling, rise and peak time of the setpoint step response
    simulated as ``loop`` says, see :class:`StepMetrics`."""
    threads = _check_threads(threads)
    settling_band = check_positive_float("settling_band", settling_band)
    try:
        rise_limits = (float(rise_limits[0]), float(rise_limits[1]))
    except (TypeError, ValueError, IndexError):
        raise ValueError(f"rise_limits must be a pair (low, high); got {rise_limits!r}") from None
    if not 0 <= rise_limits[0] < rise_limits[1] <= 1:
        raise ValueError(f"rise_limits must satisfy 0 <= low < high <= 1; got {rise_limits}")
    options, g, p, o, batch_shape = checked_batch(gains, plant, loop)
    result = _dispatch(_step_metrics_flat, (rise_limits, settling_band), g, p, o, loop, options, True, threads)
    return _reshape(result, batch_shape)


@_float64_unless_float32
def margins(gains, plant, *, loop: Loop = DEFAULT_LOOP) -> Margins:
    """Gain, phase and delay margins, Ms and the paper's critical Kp of the
    continuous loop with ``loop``'s delay model and controller options (its
    sampling plays no part); see :class:`Margins`.

    Differentiable: Ms is a maximum over frequency, so its gradient is exact;
    the gain, phase and delay margins are differentiated at their crossover
    frequency held fixed, an approximation (the crossover itself moves).
    """
    return margins_of(gains, plant, loop, peaks=True)


def margins_of(gains, plant, loop: Loop, *, peaks: bool) -> Margins:
    """:func:`margins`; without ``peaks`` Mt and Mks are not computed (NaN),
    for callers that read neither: they cost as much again as the rest."""
    options, g, p, o, batch_shape = checked_batch(gains, plant, loop)
    if options.sampled:
        # The sampled loop's own margins, on the configuration its simulation runs.
        cfg, _ = loop_config(p, loop, options, with_trajectory=False)
        return _reshape(_margins_flat(g, p, o, cfg, peaks), batch_shape)
    delay_model, pade_order = check_delay_model(loop.delay_model)
    cfg = LoopConfig(
        path="rational",
        delay_model=delay_model,
        pade_order=pade_order,
        dt=0.01,
        n_samples=1,
        substeps=1,
        buffer_length=1,
        block=1,
        aligned=False,
        common_steps=None,
        slots=0,
        has_filter=options.has_filter,
        antiwindup=options.antiwindup,
        with_trajectory=False,
    )
    return _reshape(_margins_flat(g, p, o, cfg, peaks), batch_shape)


@_float64_unless_float32
def is_stable(gains, plant, *, loop: Loop = DEFAULT_LOOP):
    """Closed-loop stability of the linear loop (actuator limits ignored),
    with ``loop``'s delay model and controller options."""
    return margins_of(gains, plant, loop, peaks=False).stable


@partial(jax.jit, static_argnames=("delay_model", "pade_order"))
def _ultimate_flat(plant, delay_model, pade_order):
    fn = partial(_ultimate_one, delay_model=delay_model, pade_order=pade_order)
    return jax.vmap(fn, in_axes=(batch_axes(plant),))(plant)


@partial(jax.jit, static_argnames=("delay_model", "pade_order"))
def _crossover_flat(plant, delay_model, pade_order):
    fn = partial(first_phase_crossover, delay_model=delay_model, pade_order=pade_order, n_points=MARGIN_POINTS)
    return _map(fn, plant)


def _direct_limit(plant, delay_model, pade_order):
    """Per member, ``1 / |D|`` where the proportional loop's direct term
    limits Kp (see :func:`ultimate`), else infinity."""
    d = jnp.asarray(plant.d)
    delayed = jnp.asarray(plant.delay) > 0
    if delay_model == "exact":
        limited = delayed | (d < 0)
    else:
        limited = jnp.where(delayed, d * approximant(delay_model, pade_order).d < 0, d < 0)
    limited = limited & (d != 0)
    return jnp.where(limited, 1.0 / jnp.where(limited, jnp.abs(d), 1.0), jnp.inf)


def ultimate(plant, *, delay_model: DelayModel = EXACT):
    """Ultimate gain Ku and period Tu of the plant with the chosen delay model.

    Ku is the proportional gain that puts the loop on the edge of stability,
    ``1 / |G(j w_u)|`` at the phase crossover ``arg G(j w_u) = -180 deg``, and
    ``Tu = 2 pi / w_u``. The three families require a positive delay (and
    gain) so the crossover exists. A transfer function or state-space model
    takes its lowest-frequency crossover (an open-loop unstable plant's is
    the upper end of its stabilising proportional gains, not the lower; of a
    plant with two integrators, whose phase starts at -180 degrees, the first
    crossover above zero frequency), ``(inf, inf)`` where its phase never
    reaches -180 degrees. A plant with a direct term ``D`` can have a second
    limit, ``Kp |D| < 1``: behind a true dead time always (the neutral chain
    of echoes, see :class:`pidjax.StateSpace`), and where ``D`` times the
    delay model's direct term is negative (without a delay, ``D < 0``),
    because a closed-loop pole passes through infinity there. Ku is then the
    lower of the two, and Tu stays the first crossover's period (those
    roots have no period of their own).
    """
    delay_model, pade_order = check_delay_model(delay_model)
    plant = _check_plant(plant)
    if isinstance(plant, Realisation):
        _, flat, _, batch_shape = flat_batch(jnp.zeros(3), plant, PIDOptions())
        ku, tu = _crossover_flat(flat, delay_model, pade_order)
        if has_direct_term(plant, traced=False):
            ku = jnp.minimum(ku, _direct_limit(flat, delay_model, pade_order).astype(ku.dtype))
        return jnp.reshape(ku, batch_shape), jnp.reshape(tu, batch_shape)
    for field in ("delay", "gain"):
        value = concrete(getattr(plant, field))
        if value is not None and np.any(value <= 0):
            raise ValueError(f"plant.{field} must be > 0 for the ultimate gain to exist; got {value}")
    dtype = jnp.result_type(float)
    fields = [jnp.asarray(v, dtype) for v in plant]
    batch_shape = np.broadcast_shapes(*(f.shape for f in fields))
    size = int(np.prod(batch_shape, dtype=int))
    flat = type(plant)(*(f if f.ndim == 0 else jnp.broadcast_to(f, batch_shape).reshape(size) for f in fields))
    if all(f.ndim == 0 for f in flat):
        flat = type(plant)(*(jnp.reshape(f, (1,)) for f in flat))
        size = 1
    ku, tu = _ultimate_flat(flat, delay_model, pade_order)
    return jnp.reshape(ku, batch_shape), jnp.reshape(tu, batch_shape)
