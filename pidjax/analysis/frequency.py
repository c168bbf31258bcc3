"""Frequency-domain analysis of one loop: response, stability verdict, margins.

Everything here is written for one controller on one plant and vmapped at the
public boundary. Frequencies are sampled on a logarithmic grid that spans the
plant's, the delay's and the controller's corner frequencies; crossings found
on the grid are refined by bisection on the exact response.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from pidjax.models.controller import INTEGRAL_NOW, derivative_form
from pidjax.models.delay import approximant, delay_phase, delay_response
from pidjax.models.linear import direct_term
from pidjax.sim.digital import sampled_plant
from pidjax.sim.linalg import solve

# Above the top of the grid the loop gain must be below one; the delay's phase
# then no longer matters to the Nyquist count.
_TOP_DELAY_PHASE = 60.0
_BISECTIONS = 48
# Reported for a loop that touches -1 (infinite sensitivity).
MS_CAP = 1e12


# pi / 2 in three parts of at most 33 significant bits (fdlibm's), so that
# k * part is exact for |k| < 2**20, and the kernels' minimax coefficients for
# sin and cos on [-pi/4, pi/4] (fdlibm's __kernel_sin and __kernel_cos).
_HALF_PI_PARTS = (1.57079632673412561417e00, 6.07710050630396597660e-11, 2.02226624871116645580e-21)
_SIN_COEFFICIENTS = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
_COS_COEFFICIENTS = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)


def _polynomial(coefficients, x):
    result = coefficients[-1]
    for c in reversed(coefficients[:-1]):
        result = c + x * result
    return result


def sincos(x):
    """``(cos x, sin x)`` from one shared range reduction, for float64 ``|x|``
    below about 1.6e6 (the Nyquist grid's delay phase stays under 6e5).

    XLA's float64 cos and sin each reduce the argument on their own and take
    several times longer; here the reduction modulo pi / 2 is Cody-Waite's in
    three parts and both kernels are polynomials, accurate to a few units of
    the last place (tested against numpy). Other dtypes use jnp's.
    """
    if x.dtype != jnp.float64:
        return jnp.cos(x), jnp.sin(x)
    quarter = jnp.round(x * (2.0 / jnp.pi))
    r = x
    for part in _HALF_PI_PARTS:
        r = r - quarter * part
    r2 = r * r
    sine = r + r * r2 * _polynomial(_SIN_COEFFICIENTS, r2)
    cosine = 1.0 - 0.5 * r2 + r2 * r2 * _polynomial(_COS_COEFFICIENTS, r2)
    turn = jnp.bitwise_and(quarter.astype(jnp.int64), 3)
    cos = jnp.where(turn == 0, cosine, jnp.where(turn == 1, -sine, jnp.where(turn == 2, -cosine, sine)))
    sin = jnp.where(turn == 0, sine, jnp.where(turn == 1, cosine, jnp.where(turn == 2, -sine, -cosine)))
    return cos, sin


def controller_response(gains, opts, s, has_filter: bool):
    kp, ki, kd = gains[0], gains[1], gains[2]
    if has_filter:
        derivative = kd * s / (opts["filter_time"] * s + 1.0)
    else:
        derivative = kd * s
    return kp + ki / s + derivative


def loop_response(gains, plant, opts, omega, delay_model, pade_order, has_filter):
    """L(j omega) = C G e^{-sL} (or its approximant) at real frequencies."""
    s = 1j * omega
    return (
        controller_response(gains, opts, s, has_filter)
        * plant.rational_response(s)
        * delay_response(plant.delay, s, delay_model, pade_order)
    )


def _time_scales(plant):
    scales = [jnp.asarray(getattr(plant, name)) for name in plant.time_constant_fields]
    delay = jnp.asarray(plant.delay)
    fast = delay if not scales else jnp.minimum(jnp.min(jnp.stack(scales)), jnp.where(delay > 0, delay, jnp.inf))
    slow = jnp.maximum(delay, jnp.max(jnp.stack(scales))) if scales else delay
    return fast, slow


def frequency_grid(gains, plant, opts, n_points: int, delay_model: str, has_filter: bool):
    """Log grid from well below every corner to well above the last crossover."""
    kp, ki, kd = jnp.abs(gains[0]), jnp.abs(gains[1]), jnp.abs(gains[2])
    fast, slow = _time_scales(plant)
    tiny = 1e-30
    corners_low = jnp.stack(
        [
            1.0 / jnp.maximum(slow, tiny),
            jnp.where((ki > 0) & (kp > 0), ki / jnp.maximum(kp, tiny), jnp.inf),
            jnp.where(ki > 0, ki, jnp.inf),
        ]
    )
    low = 1e-3 * jnp.min(corners_low)
    delay = jnp.asarray(plant.delay)
    if delay_model == "exact":
        high = jnp.where(delay > 0, _TOP_DELAY_PHASE / jnp.maximum(delay, tiny), 1e3 / jnp.maximum(fast, tiny))
    else:
        high = 1e3 / jnp.maximum(fast, tiny)
    # Proportional and derivative action can push the crossover far out.
    gain_scale = jnp.maximum(1.0, kp + kd / jnp.maximum(fast, tiny))
    high = jnp.maximum(high, 10.0 * gain_scale / jnp.maximum(fast, tiny))
    if delay_model == "exact":
        high = jnp.minimum(high, 1e4 * _TOP_DELAY_PHASE / jnp.maximum(delay, tiny))
    if has_filter:
        high = jnp.maximum(high, 100.0 / jnp.maximum(jnp.asarray(opts["filter_time"]), tiny))
    return jnp.exp(jnp.linspace(jnp.log(low), jnp.log(high), n_points))


def loop_limits(gains, plant, opts, delay_model, pade_order, has_filter):
    """``(echo, limit)``: the loop at infinite frequency. ``direct``, the
    loop's limit without its delay, is an ideal derivative's ``Kd lim s
    G(s) = Kd C B`` or a filtered PID's ``(Kp + Kd / filter_time) D`` (0 for
    a strictly proper plant). Behind a true dead time ``L -> direct
    e^{-j omega L}`` circles the origin: ``echo = |direct|``, the neutral
    chain's gain, stable only below 1, and ``limit = 0``. On a rational
    model (times its direct term), or without a delay, ``L`` tends to the
    real ``limit``, and ``echo = 0``."""
    direct = direct_loop_gain(gains, plant, opts, has_filter)
    zero = jnp.zeros_like(direct)
    if delay_model == "exact":
        delayed = jnp.asarray(plant.delay) > 0
        return jnp.where(delayed, jnp.abs(direct), zero), jnp.where(delayed, zero, direct)
    return zero, direct * approximant(delay_model, pade_order).d


def direct_loop_gain(gains, plant, opts, has_filter: bool):
    """The loop's real limit at infinite frequency without its delay (see :func:`loop_limits`)."""
    if has_filter:
        return (gains[0] + gains[2] / opts["filter_time"]) * direct_term(plant)
    _, b, c = plant.state_space()
    return gains[2] * (c @ b)


def _count(poles):
    """A count of poles as an integer: a family's, or a realisation's float leaf."""
    return jnp.round(poles).astype(jnp.int32)


def nyquist_stable(gains, plant, opts, *, has_filter, n_points):
    """Closed-loop stability of the true dead-time loop from the Nyquist count.

    With m integrators in the loop, ``F = 1 + L(j omega)`` starts at
    ``arg(kappa) - m pi / 2`` (kappa the sign of the low-frequency asymptote)
    and a stable loop ends, inside the right half plane, with no net winding;
    each pair of closed-loop poles in the right half plane costs -2 pi. The
    winding is counted from the crossings of the negative real axis, which
    needs no angle per frequency, so the number of unstable closed-loop poles is
    ``Z = P + [kappa < 0] - 2 round((start - arg F(low)) / 2 pi) - 2 (N+ - N-)``,
    ``P`` the open loop's own (the plant's poles in the right half plane).
    An ideal derivative on a plant of relative degree one, or a filtered PID
    on a plant with a direct term, adds a neutral chain of echoes, stable
    only while ``|Kd C B| < 1`` or ``|(Kp + Kd / filter_time) D| < 1`` (see
    :func:`loop_limits`); and the loop gain must be below one at the top of
    the grid, beyond which nothing can encircle -1. Without a delay that
    limit is real and the loop well posed where ``1 + limit > 0``.
    """
    omega = frequency_grid(gains, plant, opts, n_points, "exact", has_filter)
    kp, ki, kd = gains[0], gains[1], gains[2]
    if has_filter:
        tf = opts["filter_time"]
        roll_off = 1.0 / (1.0 + (omega * tf) ** 2)
        c_re = kp + kd * omega**2 * tf * roll_off
        c_im = kd * omega * roll_off - ki / omega
    else:
        c_re = kp + 0.0 * omega
        c_im = kd * omega - ki / omega
    g_re, g_im = plant.response_parts(omega)
    cg_re = c_re * g_re - c_im * g_im
    cg_im = c_re * g_im + c_im * g_re
    cos, sin = sincos(omega * plant.delay)
    loop_re = cg_re * cos + cg_im * sin
    loop_im = cg_im * cos - cg_re * sin
    f_re, f_im = 1.0 + loop_re, loop_im

    integrators = jnp.asarray(ki != 0, jnp.int32) + _count(plant.integrators)
    # Low-frequency asymptote L ~ kappa / (j omega)^m: the sign of kappa.
    quarter_turns = jnp.stack([jnp.asarray(1.0 + 0j), -1j, jnp.asarray(-1.0 + 0j), 1j])[integrators % 4]
    kappa = jnp.real((loop_re[0] + 1j * loop_im[0]) / quarter_turns)
    reference = jnp.where(integrators > 0, kappa < 0, f_re[0] < 0).astype(omega.dtype)
    start = jnp.arctan2(f_im[0], f_re[0])
    target = reference * jnp.pi - integrators * jnp.pi / 2
    branch = jnp.round((target - start) / (2 * jnp.pi))

    # One reduction reads the whole grid: XLA fuses F's trigonometry into each
    # reduction over it, so a second one would evaluate it all again.
    fraction = f_im[:-1] / jnp.where(f_im[:-1] == f_im[1:], 1.0, f_im[:-1] - f_im[1:])
    re_at_crossing = f_re[:-1] + fraction * (f_re[1:] - f_re[:-1])
    # Downward crossings (Im F from > 0 to <= 0) count +1, upward ones -1.
    above = (f_im > 0).astype(jnp.int32)
    crossing = jnp.where(re_at_crossing < 0, above[:-1] - above[1:], 0)
    # A pair with a non-finite point (the sum of both parts at both points is
    # finite exactly when they all are, or overflows, as bad) adds more than all
    # crossings together can take away, so the sum also says whether F is finite.
    finite_pair = jnp.isfinite(f_re[:-1] + f_im[:-1] + f_re[1:] + f_im[1:])
    total = jnp.sum(jnp.where(finite_pair, crossing, 2 * n_points))
    finite = total < n_points
    # Z = N + P: the open loop's own unstable poles add to the encirclements.
    unstable_poles = reference - 2 * branch - 2 * total + _count(plant.unstable)

    top_gain = loop_re[-1] ** 2 + loop_im[-1] ** 2
    echo, limit = loop_limits(gains, plant, opts, "exact", 0, has_filter)
    at_infinity = jnp.where(jnp.asarray(plant.delay) > 0, (top_gain < 1.0) & (echo < 1.0), 1.0 + limit > 0.0)
    return finite & (unstable_poles == 0) & at_infinity


class Margins(NamedTuple):
    """Classical margins of the loop ``L = C G e^{-Ls}``.

    Attributes:
        gain_margin: multiplicative gain margin at the phase crossover whose
            margin is closest to 1 (python-control's choice); ``inf`` if the
            phase never crosses -180 degrees.
        phase_margin: degrees, at the gain crossover with the smallest |margin|;
            ``inf`` without gain crossover.
        delay_margin: extra dead time (s) that destabilises the loop,
            ``min(phase margin / crossover frequency)``; ``inf`` without crossover.
        ms: maximum sensitivity ``max |1 / (1 + L)|``.
        mt: peak of the complementary sensitivity ``max |L / (1 + L)|``.
        mks: peak of the noise-to-control gain ``max |C / (1 + L)|``: ``inf``
            with an ideal derivative (``|C|`` grows without bound), finite
            with a derivative filter (at high frequency ``Kp + Kd /
            filter_time``, over ``1 - rho`` behind the dead time of a plant
            with a direct term, see :func:`loop_limits`).
        critical_kp: ``Kp * gain_margin``, the proportional gain at which the
            loop oscillates when the whole controller is scaled (0 without
            proportional action): the paper's "stability margin" SM, which is
            not python-control's stability margin ``min |1 + L| = 1 / Ms``.
        gain_crossover_frequency: rad/s, 0 when there is none.
        phase_crossover_frequency: rad/s, 0 when there is none.
        stable: closed-loop stability verdict.

    A loop the verdict calls unstable has no margin left: its
    ``gain_margin``, ``phase_margin``, ``delay_margin`` and ``critical_kp``
    are 0, and ``ms``, ``mt`` and ``mks`` are ``inf`` (an unstable closed
    loop's sensitivities are unbounded); its crossover frequencies are still
    those of ``L``.
    """

    gain_margin: jnp.ndarray
    phase_margin: jnp.ndarray
    delay_margin: jnp.ndarray
    ms: jnp.ndarray
    critical_kp: jnp.ndarray
    mt: jnp.ndarray
    mks: jnp.ndarray
    gain_crossover_frequency: jnp.ndarray
    phase_crossover_frequency: jnp.ndarray
    stable: jnp.ndarray


def _negative_axis_crossings(values):
    """Per grid interval: whether ``values`` cross the negative real axis
    there (the imaginary part changes sign where the real part is negative)."""
    imag = jnp.imag(values)
    return (jnp.sign(imag[1:]) != jnp.sign(imag[:-1])) & (jnp.real(values[1:] + values[:-1]) < 0)


def _bisect(fn, lo, hi, mask):
    """Root of ``fn`` on each [lo, hi] (log-frequency bisection), where ``mask``."""
    f_lo = fn(lo)

    def body(_, bounds):
        lo, hi, f_lo = bounds
        mid = jnp.sqrt(lo * hi)
        f_mid = fn(mid)
        left = jnp.sign(f_mid) == jnp.sign(f_lo)
        return jnp.where(left, mid, lo), jnp.where(left, hi, mid), jnp.where(left, f_mid, f_lo)

    lo, hi, _ = lax.fori_loop(0, _BISECTIONS, body, (lo, jnp.where(mask, hi, lo), f_lo))
    return jnp.sqrt(lo * hi)


def _interpolate(values, fraction):
    """Linear interpolation on each grid interval at ``fraction`` in [0, 1]."""
    return values[:-1] + fraction * (values[1:] - values[:-1])


def _crossing_fraction(f):
    """Where the linear interpolant of ``f`` vanishes on each grid interval."""
    denominator = f[:-1] - f[1:]
    return jnp.clip(f[:-1] / jnp.where(denominator == 0, 1.0, denominator), 0.0, 1.0)


def margins(gains, plant, opts, *, delay_model, pade_order, has_filter, n_points, stable, peaks=True):
    """Margins of one loop, see :class:`Margins`; without ``peaks`` Mt and
    Mks are left out (NaN), for callers that read neither.

    Crossings are located on the grid, the relevant one is chosen from linear
    interpolation, and only that one is refined by bisection.
    """

    def response(w):
        return loop_response(gains, plant, opts, w, delay_model, pade_order, has_filter)

    def robustness(loop, omega):
        return _robustness_peaks(gains, opts, loop, omega, response, echo, limit, n_points, has_filter)

    omega = frequency_grid(gains, plant, opts, n_points, delay_model, has_filter)
    echo, limit = loop_limits(gains, plant, opts, delay_model, pade_order, has_filter)
    return margins_of_response(gains, response, omega, echo, limit, robustness, stable, peaks, n_points)


def margins_of_response(gains, response, omega, echo, limit, robustness, stable, peaks, n_points, nyquist=False):
    """:func:`margins` of the loop whose frequency response is ``response``
    on the grid ``omega``, with its limits ``echo`` and ``limit`` at
    infinite frequency (see :func:`loop_limits`; None for a grid that ends
    at the top of the loop's frequencies, a sampled loop's Nyquist
    frequency, ``nyquist`` True) and its Mt and Mks from
    ``robustness(loop, omega)``."""
    log_omega = jnp.log(omega)
    loop = response(omega)
    inf = jnp.asarray(jnp.inf, omega.dtype)

    # Phase crossovers: Im L changes sign where Re L < 0.
    imag = jnp.imag(loop)
    crossing = _negative_axis_crossings(loop)
    fraction = _crossing_fraction(imag)
    gm_estimate = jnp.where(crossing, -1.0 / jnp.minimum(_interpolate(jnp.real(loop), fraction), -1e-300), inf)
    pick = jnp.argmin(jnp.abs(jnp.log(gm_estimate)))
    has_phase_crossover = crossing[pick]
    w_phase = _bisect(lambda w: jnp.imag(response(w)), omega[pick], omega[pick + 1], has_phase_crossover)
    gain_margin = jnp.where(has_phase_crossover, 1.0 / jnp.abs(response(w_phase)), inf)
    phase_crossover = jnp.where(has_phase_crossover, w_phase, 0.0)
    # The echoes behind a true delay (of an ideal derivative, or through a
    # plant's direct term) cross -180 degrees at ever higher frequencies
    # with |L| -> echo.
    # The double where keeps the gradient finite at Kd = 0, where 1 / echo is not.
    if echo is not None:
        gm_echo = jnp.where(echo > 0, 1.0 / jnp.where(echo > 0, echo, 1.0), inf)
        use_echo = jnp.abs(jnp.log(gm_echo)) < jnp.abs(jnp.log(gain_margin))
        gain_margin = jnp.where(use_echo, gm_echo, gain_margin)
        phase_crossover = jnp.where(use_echo, omega[-1], phase_crossover)
    if nyquist:
        # A sampled loop's response is real at its Nyquist frequency, where
        # the grid ends: a phase crossover there where it is negative, which
        # the sign of Im L beside it (round-off) does not reveal.
        edge = jnp.real(loop[-1])
        gm_edge = jnp.where(edge < 0, -1.0 / jnp.minimum(edge, -1e-300), inf)
        use_edge = jnp.abs(jnp.log(gm_edge)) < jnp.abs(jnp.log(gain_margin))
        gain_margin = jnp.where(use_edge, gm_edge, gain_margin)
        phase_crossover = jnp.where(use_edge, omega[-1], phase_crossover)

    # Gain crossovers: |L| crosses 1.
    magnitude = jnp.log(jnp.abs(loop))
    crossing = jnp.sign(magnitude[1:]) != jnp.sign(magnitude[:-1])
    fraction = _crossing_fraction(magnitude)
    w_estimate = jnp.exp(_interpolate(log_omega, fraction))
    phase_estimate = jnp.degrees(_interpolate(jnp.unwrap(jnp.angle(loop)), fraction))
    pm_estimate = jnp.where(crossing, jnp.remainder(phase_estimate, 360.0) - 180.0, inf)
    dm_estimate = jnp.where(crossing, jnp.remainder(jnp.radians(pm_estimate), 2 * jnp.pi) / w_estimate, inf)

    def refine(index):
        found = crossing[index]
        w = _bisect(lambda w: jnp.log(jnp.abs(response(w))), omega[index], omega[index + 1], found)
        pm = jnp.remainder(jnp.degrees(jnp.angle(response(w))), 360.0) - 180.0
        return found, w, pm

    found, gain_crossover, phase_margin = refine(jnp.argmin(jnp.abs(pm_estimate)))
    phase_margin = jnp.where(found, phase_margin, inf)
    gain_crossover = jnp.where(found, gain_crossover, 0.0)
    found_d, w_d, pm_d = refine(jnp.argmin(dm_estimate))
    delay_margin = jnp.where(found_d, jnp.remainder(jnp.radians(pm_d), 2 * jnp.pi) / w_d, inf)

    # Maximum sensitivity: grid maximum polished by golden-section search.
    sensitivity = 1.0 / jnp.abs(1.0 + loop)
    top = jnp.argmax(sensitivity)
    lo = omega[jnp.maximum(top - 1, 0)]
    hi = omega[jnp.minimum(top + 1, n_points - 1)]
    ms = jnp.maximum(sensitivity[top], _golden_max(lambda w: 1.0 / jnp.abs(1.0 + response(w)), lo, hi))
    if echo is not None:
        ms = jnp.maximum(ms, jnp.where(echo < 1, 1.0 / (1.0 - jnp.minimum(echo, 1.0 - 1e-12)), inf))
        # The supremum may lie at infinite frequency, where L tends to the real
        # limit of a rational model (or of a loop without a delay).
        at_infinity = jnp.abs(1.0 + limit)
        ms = jnp.maximum(ms, 1.0 / jnp.maximum(at_infinity, 1e-300))
    ms = jnp.where(jnp.isfinite(ms), ms, MS_CAP)

    # An unstable loop has no margin left, and its closed-loop sensitivities
    # are unbounded in the right half plane: read off L's crossings and peaks
    # on the imaginary axis, its margins would look like a stable loop's (a
    # positive delay margin beside a negative phase margin, a finite Ms).
    mt = mks = jnp.asarray(jnp.nan, omega.dtype)
    if peaks:
        mt, mks = robustness(loop, omega)
        mt, mks = jnp.where(stable, mt, inf), jnp.where(stable, mks, inf)
    gain_margin = jnp.where(stable, gain_margin, 0.0)
    return Margins(
        gain_margin=gain_margin,
        phase_margin=jnp.where(stable, phase_margin, 0.0),
        delay_margin=jnp.where(stable, delay_margin, 0.0),
        ms=jnp.where(stable, ms, inf),
        critical_kp=jnp.where(gains[0] == 0, 0.0, gains[0] * gain_margin),
        mt=mt,
        mks=mks,
        gain_crossover_frequency=gain_crossover,
        phase_crossover_frequency=phase_crossover,
        stable=stable,
    )


def _robustness_peaks(gains, opts, loop, omega, response, echo, limit, n_points, has_filter):
    """Mt and Mks of one loop (see :class:`Margins`) from its grid ``loop``,
    with their limits at infinite frequency: for Mt the echoes' ``echo / (1
    - echo)`` behind a true delay and ``|limit / (1 + limit)|`` of the
    ideal derivative's (or a plant's direct term's) real limit of L on a
    rational model; for Mks ``Kp + Kd / filter_time`` with a filter (over
    ``1 - echo`` or ``|1 + limit|``), infinity with an ideal derivative."""

    def noise_gain(v, w):
        return controller_response(gains, opts, 1j * w, has_filter) / (1.0 + v)

    mt, mks = _peaks(loop, omega, (lambda v, w: v / (1.0 + v), noise_gain), response, n_points)
    inf = jnp.asarray(jnp.inf, omega.dtype)
    mt = jnp.maximum(mt, jnp.where(echo < 1, echo / (1.0 - jnp.minimum(echo, 1.0 - 1e-12)), inf))
    mt = jnp.maximum(mt, jnp.abs(limit / jnp.where(1.0 + limit == 0, 1e-300, 1.0 + limit)))
    mt = jnp.where(jnp.isfinite(mt), mt, MS_CAP)
    if has_filter:
        # C -> Kp + Kd / filter_time, over 1 + L at infinite frequency: the
        # echoes' circle of radius ``echo`` (a plant's direct term behind a
        # true delay) or the rational model's real ``limit``.
        k_inf = jnp.abs(gains[0] + gains[2] / opts["filter_time"])
        mks = jnp.maximum(mks, jnp.where(echo < 1, k_inf / (1.0 - jnp.minimum(echo, 1.0 - 1e-12)), inf))
        mks = jnp.maximum(mks, k_inf / jnp.maximum(jnp.abs(1.0 + limit), 1e-300))
    else:
        mks = jnp.where(gains[2] != 0, inf, mks)
    return mt, jnp.where(jnp.isnan(mks), inf, mks)


def _peaks(loop, omega, transfers, response, n_points):
    """``max |transfer(L, w)|`` over frequency for each of ``transfers``: the
    grid's maximum, polished by golden-section search between its
    neighbours. All of them from one reduction over the grid and one search
    (a lane each): XLA recomputes the grid's response in every reduction
    and every loop that reads it (measured: Mt and Mks searched apart made
    the margins of 64 controllers on dfr2 3.7 times slower)."""
    values = jnp.stack([jnp.abs(transfer(loop, omega)) for transfer in transfers])
    top = jnp.argmax(values, axis=1)
    lo = omega[jnp.maximum(top - 1, 0)]
    hi = omega[jnp.minimum(top + 1, n_points - 1)]

    def lanes(w):
        at = response(w)
        return jnp.stack([jnp.abs(transfer(at[k], w[k])) for k, transfer in enumerate(transfers)])

    polished = _golden_max(lanes, lo, hi)
    return tuple(jnp.maximum(jnp.max(values, axis=1), polished))


def _golden_max(fn, lo, hi):
    ratio = (jnp.sqrt(5.0) - 1.0) / 2.0
    lo, hi = jnp.log(lo), jnp.log(hi)

    def body(_, bounds):
        lo, hi = bounds
        a = hi - ratio * (hi - lo)
        b = lo + ratio * (hi - lo)
        left = fn(jnp.exp(a)) > fn(jnp.exp(b))
        return jnp.where(left, lo, a), jnp.where(left, b, hi)

    lo, hi = lax.fori_loop(0, 60, body, (lo, hi))
    return fn(jnp.exp(0.5 * (lo + hi)))


def ultimate(plant, *, delay_model, pade_order):
    """Ultimate gain and period: where the plant-and-delay phase reaches -180 deg."""
    delay = jnp.asarray(plant.delay)

    def phase(w):
        return plant.plant_phase(w) + delay_phase(delay, w, delay_model, pade_order) + jnp.pi

    fast, slow = _time_scales(plant)
    lo = jnp.asarray(1e-9, delay.dtype) / jnp.maximum(slow, 1e-30)
    hi = jnp.asarray(1e9, delay.dtype) / jnp.maximum(delay, 1e-30)
    w = _bisect(phase, lo, hi, jnp.asarray(True))
    s = 1j * w
    magnitude = jnp.abs(plant.rational_response(s) * delay_response(delay, s, delay_model, pade_order))
    return 1.0 / magnitude, 2 * jnp.pi / w


def first_phase_crossover(plant, *, delay_model, pade_order, n_points):
    """Ultimate gain and period of any plant from its frequency response: at
    the lowest frequency where ``G(j w) e^{-j w L}`` crosses the negative real
    axis (located on the grid of a unit proportional controller, refined by
    bisection); ``(inf, inf)`` where it never does."""
    gains = jnp.stack([jnp.ones((), jnp.asarray(plant.delay).dtype), 0.0, 0.0])

    def response(w):
        s = 1j * w
        return plant.rational_response(s) * delay_response(plant.delay, s, delay_model, pade_order)

    omega = frequency_grid(gains, plant, {}, n_points, delay_model, False)
    crossing = _negative_axis_crossings(response(omega))
    pick = jnp.argmax(crossing)
    found = crossing[pick]
    w = _bisect(lambda w: jnp.imag(response(w)), omega[pick], omega[pick + 1], found)
    inf = jnp.asarray(jnp.inf, omega.dtype)
    return jnp.where(found, 1.0 / jnp.abs(response(w)), inf), jnp.where(found, 2 * jnp.pi / w, inf)


def sampled_controller_response(gains, opts, omega, cfg):
    """``C(e^{j omega Ts})`` of the sampled PID (its feedback path), with the
    loop's integral and derivative methods (see :func:`pidjax.discretize`)."""
    ts = cfg.controller_period
    kp, ki, kd = gains[0], gains[1], gains[2]
    tf = jnp.asarray(opts["filter_time"]) if cfg.has_filter else jnp.zeros((), omega.dtype)
    decay, slope = derivative_form(cfg.derivative_method, kd, tf, ts)
    share = INTEGRAL_NOW[cfg.integral_method]
    back = jnp.exp(-1j * omega * ts)  # z^-1
    return kp + ki * ts * (share + (1.0 - share) * back) / (1.0 - back) + slope * (1.0 - back) / (1.0 - decay * back)


def sampled_loop_response(gains, plant, opts, omega, cfg):
    """``L(e^{j omega Ts}) = C(z) G(z)`` of the sampled loop: ``G`` the pulse
    transfer function of the plant behind its dead time from the held
    controller output to the sampled measurement, ``z^-m (C (zI - Phi)^-1
    (Gamma_old z^-1 + Gamma_new) + D z^-[f > 0])`` (see
    ``pidjax.sim.digital.sampled_plant``): exact at the samples, its
    margins those of the loop as it runs."""
    sp = sampled_plant(plant, cfg)
    n = sp.phi.shape[0]
    eye = jnp.eye(n, dtype=sp.phi.dtype)

    def one(frequency):
        back = jnp.exp(-1j * frequency * sp.ts)  # z^-1
        state = solve(eye / back - sp.phi, sp.gamma_old * back + sp.gamma_new)
        read = jnp.where(sp.fraction > 0, back, 1.0)
        return jnp.exp(-1j * frequency * sp.ts * sp.whole) * (sp.c @ state + sp.d * read)

    plant_response = jax.vmap(one)(omega)
    return sampled_controller_response(gains, opts, omega, cfg) * plant_response


def sampled_margins(gains, plant, opts, cfg, *, n_points, stable, peaks=True):
    """:func:`margins` of a loop with a sampled controller, from
    :func:`sampled_loop_response` on a log grid up to the Nyquist frequency
    ``pi / Ts``; Mks is that of the sampled controller (finite)."""
    ts = cfg.controller_period
    nyquist = jnp.pi / ts
    low = jnp.minimum(frequency_grid(gains, plant, opts, 2, cfg.delay_model, cfg.has_filter)[0], 1e-3 * nyquist)
    omega = jnp.exp(jnp.linspace(jnp.log(low), jnp.log(nyquist), n_points))

    def response(w):
        return sampled_loop_response(gains, plant, opts, jnp.atleast_1d(w), cfg).reshape(jnp.shape(w))

    def robustness(loop, omega):
        def noise_gain(v, w):
            return sampled_controller_response(gains, opts, w, cfg) / (1.0 + v)

        mt, mks = _peaks(loop, omega, (lambda v, w: v / (1.0 + v), noise_gain), response, n_points)
        return jnp.where(jnp.isfinite(mt), mt, MS_CAP), jnp.where(jnp.isfinite(mks), mks, MS_CAP)

    return margins_of_response(gains, response, omega, None, None, robustness, stable, peaks, n_points, nyquist=True)
