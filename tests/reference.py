"""Independent references for the closed loop, used only by the tests.

The dead-time reference integrates the paper's loop, ideal PID and
``K exp(-Ls) / (Ts + 1)``, in output form rather than in state space. With
``v = T y + K Kd y(t - L)`` the neutral equation becomes retarded,
``v' = -y + K (Kp e(t - L) + Ki z(t - L))``, ``y = (v - K Kd y(t - L)) / T``,
and the setpoint impulse ``Kd delta(t)`` becomes a jump of ``K Kd`` in ``v`` at
``t = L``. The trapezoidal rule on a grid that holds the delay exactly, with
both one-sided limits of ``y`` kept at every node, integrates it to second
order; nothing here is shared with pidjax.
"""

from __future__ import annotations

import math

import numpy as np


def _dead_time_steps(gains, gain, time_constant, delay, h, n_steps, load):
    """The scheme, step by step: yields ``(y_right(t_i), y_left(t_{i+1}))``
    for i = 0 ... n_steps - 1, ``(batch,)`` each; ``delay`` a whole number of
    steps ``h``. Only the last delay's nodes are kept."""
    setpoint = 0.0 if load else 1.0
    kp, ki, kd = gains[:, 0], gains[:, 1], gains[:, 2]
    k, t = float(gain), float(time_constant)
    m = int(round(delay / h))
    if abs(m * h - delay) > 1e-12 or m < 1:
        raise ValueError("delay must be a whole number of internal steps")
    batch = gains.shape[0]
    # Rings of the last m + 1 nodes: y's one-sided limits and the integral z.
    ring_left, ring_right, ring_z = (np.zeros((m + 1, batch)) for _ in range(3))
    v_right = np.zeros(batch)

    def forcing(j, side):
        """The delayed drive at node j on the given side; zero before t = 0."""
        if j < 0 or (j == 0 and side == "left"):
            y_d, z_d, r_d = np.zeros(batch), np.zeros(batch), 0.0
        else:
            slot = j % (m + 1)
            y_d, z_d, r_d = (ring_left if side == "left" else ring_right)[slot], ring_z[slot], 1.0
        return k * (kp * (setpoint * r_d - y_d) + ki * z_d + (1.0 - setpoint) * r_d), y_d

    f_start, _ = forcing(-m, "right")
    for i in range(n_steps):
        f_end, yd_end = forcing(i + 1 - m, "left")
        y_now = ring_right[i % (m + 1)]
        rhs_now = -y_now + f_start
        # Trapezoid for v with y(t_{i+1}) = (v - K Kd y_d) / T solved exactly.
        v_left = (v_right + 0.5 * h * (rhs_now + f_end + k * kd * yd_end / t)) / (1.0 + 0.5 * h / t)
        y_left = (v_left - k * kd * yd_end) / t
        z_next = ring_z[i % (m + 1)] + 0.5 * h * ((setpoint - y_now) + (setpoint - y_left))
        v_right = v_left + (setpoint * k * kd if i + 1 == m else 0.0)
        slot = (i + 1) % (m + 1)
        ring_left[slot], ring_z[slot] = y_left, z_next
        f_start, yd_start = forcing(i + 1 - m, "right")
        yield y_now, y_left
        ring_right[slot] = (v_right - k * kd * yd_start) / t


def dead_time_reference(gains, gain, time_constant, delay, dt, n_samples, nodes_per_step, load=False):
    """Sampled right-continuous outputs ``y(k dt)`` of a batch of controllers.

    ``delay`` and ``dt`` must both be whole multiples of the internal step
    ``dt / nodes_per_step``. With ``load`` the loop responds to a unit step
    added to the controller output ahead of the delay, the setpoint at 0:
    the forcing gains ``K d(t - L)`` and there is no setpoint impulse.
    """
    gains = np.atleast_2d(np.asarray(gains, float))
    n_steps = (n_samples - 1) * nodes_per_step
    steps = _dead_time_steps(gains, gain, time_constant, delay, dt / nodes_per_step, n_steps + 1, load)
    right = [y_right.copy() for i, (y_right, _) in enumerate(steps) if i % nodes_per_step == 0]
    return np.stack(right, axis=1)


def dead_time_integrals(gains, gain, time_constant, delay, horizon, nodes_per_delay, load=False):
    """ISE, IAE, ITAE and ITSE over ``[0, horizon]`` of the same loop, by the
    trapezoidal rule on every internal step of the scheme above, with the
    one-sided limits of ``y`` at each node (so that the jumps at multiples of
    the delay are not smeared) and ``|e|`` split at the secant's root where
    a step's ends differ in sign: second order in the step, for a Richardson
    extrapolation over two steps (see :func:`extrapolated`). ``horizon`` must
    be a whole number of internal steps ``delay / nodes_per_delay``.

    Returns a dict of ``(batch,)`` arrays.
    """
    setpoint = 0.0 if load else 1.0
    gains = np.atleast_2d(np.asarray(gains, float))
    h = delay / int(nodes_per_delay)
    n_steps = int(round(horizon / h))
    if abs(n_steps * h - horizon) > 1e-9 * horizon:
        raise ValueError("horizon must be a whole number of internal steps")
    sums = {name: np.zeros(gains.shape[0]) for name in ("ise", "iae", "itae", "itse")}
    for i, (y_right, y_left) in enumerate(_dead_time_steps(gains, gain, time_constant, delay, h, n_steps, load)):
        e0, e1 = setpoint - y_right, setpoint - y_left
        t0, t1 = i * h, (i + 1) * h
        sums["ise"] += 0.5 * h * (e0 * e0 + e1 * e1)
        sums["itse"] += 0.5 * h * (t0 * e0 * e0 + t1 * e1 * e1)
        crossing = e0 * e1 < 0
        root = np.where(crossing, h * e0 / np.where(crossing, e0 - e1, 1.0), 0.0)
        split_iae = 0.5 * (np.abs(e0) * root + np.abs(e1) * (h - root))
        sums["iae"] += np.where(crossing, split_iae, 0.5 * h * (np.abs(e0) + np.abs(e1)))
        split_itae = 0.5 * root * t0 * np.abs(e0) + 0.5 * (h - root) * t1 * np.abs(e1)
        sums["itae"] += np.where(crossing, split_itae, 0.5 * h * (t0 * np.abs(e0) + t1 * np.abs(e1)))
    return sums


def extrapolated(coarse, fine):
    """Richardson extrapolation of second-order results at steps ``h`` and ``h / 2``."""
    return {name: (4.0 * fine[name] - coarse[name]) / 3.0 for name in coarse}


def rational_integrals(num, den, horizon, setpoint=1.0, panel=1e-3, fast=(0.0, 1e-3)):
    """ISE, IAE, ITAE and ITSE over ``[0, horizon]`` of ``e = setpoint - y``,
    ``y`` the step response of ``num / den`` (descending powers, proper).

    ``y`` in closed form from the eigenvalues of a realisation (distinct
    poles, as the loops of the tests have); ``|e|`` split at its roots, found
    by bisection on a grid of ``panel`` (``fast = (until, panel)``: finer
    panels before ``until``); each piece by 12-point Gauss-Legendre on
    panels of at most the grid's. No time stepping at all.
    """
    import scipy.optimize
    import scipy.signal

    a, b, c, d = scipy.signal.tf2ss(num, den)
    # x' = A x + B, x(0) = 0: x(t) = V (exp(w t) - 1) / w V^-1 B (w != 0).
    w, v = np.linalg.eig(a)
    coefficients = np.linalg.solve(v, b[:, 0])
    row = (c[0] @ v) * coefficients

    def error(t):
        t = np.asarray(t, float)
        growth = np.where(np.abs(w) > 0, np.expm1(np.multiply.outer(t, w)) / np.where(w == 0, 1, w), t[..., None])
        return setpoint - (np.real(growth @ row) + d[0, 0])

    until = min(fast[0], horizon)
    grid = np.concatenate(
        [
            np.linspace(0.0, until, int(np.ceil(until / fast[1])) + 1),
            np.linspace(until, horizon, int(np.ceil((horizon - until) / panel)) + 1),
        ]
    )
    grid = np.unique(grid)
    values = error(grid)
    changes = np.flatnonzero(values[:-1] * values[1:] < 0)
    # A change of sign within round-off of a grid point (the load error
    # starts at 0) may not survive a scalar evaluation: that root is a cut.
    brackets = [(grid[i], grid[i + 1]) for i in changes if error(grid[i]) * error(grid[i + 1]) < 0]
    roots = [scipy.optimize.brentq(error, lo, hi, xtol=1e-15, rtol=1e-15) for lo, hi in brackets]
    cuts = np.unique(np.concatenate([grid, roots]))
    nodes, weights = np.polynomial.legendre.leggauss(12)
    starts, widths = cuts[:-1], np.diff(cuts)
    t = starts[:, None] + 0.5 * widths[:, None] * (nodes[None] + 1.0)
    weight = 0.5 * widths[:, None] * weights[None]
    e = error(t)
    return {
        "ise": float(np.sum(weight * e * e)),
        "iae": float(np.sum(weight * np.abs(e))),
        "itae": float(np.sum(weight * t * np.abs(e))),
        "itse": float(np.sum(weight * t * e * e)),
    }


# The default discretisation's accuracy on the indices, against the reference.
INDEX_RTOL = 5e-3


def reference_nodes(delay, dt=0.01):
    """An even number of reference steps per sample of ``dt``, >= 40 per dead time."""
    n = max(4, math.ceil(40 * dt / delay))
    return n + n % 2
