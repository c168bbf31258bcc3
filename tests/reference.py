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


def linear_dead_time_reference(
    gains, num, den, delay, horizon, steps_per_delay, filter_time=None, load=False, setpoint_weight=1.0
):
    """The PID loop of any proper plant ``num / den`` (a direct term needs a
    filter) behind a true dead time, by the
    classical Runge-Kutta scheme on a grid that holds the delay: ``(time, y,
    integrals)`` with ``y (batch, nodes)`` at every node (its right limits)
    and the integrals (ISE, IAE, ITAE, ITSE) over ``[0, horizon]``.

    The plant is scipy's controllable realisation; the controller's output
    ``w`` (plus the load ``d``) enters it ``delay`` later, and ``w`` at the
    delayed stage times is stored from earlier steps, at the nodes (both
    one-sided limits: the setpoint step and the derivative's jumps fall on
    nodes) and at the midpoints (from the cubic Hermite interpolant of the
    state, fourth order like the scheme). An ideal derivative needs a plant
    of relative degree two or more (else the loop is neutral); its setpoint
    impulse ``Kd delta(t)`` moves the state by ``B Kd`` at ``t = delay``.
    The direct term ``D`` adds ``D`` times the delayed drive to the output,
    which then jumps at multiples of the delay: each step's integrals run
    from the right limit at its start to the left limit at its end.
    The integrals: Simpson's rule per step on the same interpolant, ``|e|``
    on 64 trapezoids split at the roots where it changes sign in the step.
    ``setpoint_weight``: ``b``, the setpoint's weight in the proportional term.
    """
    import scipy.signal

    gains = np.atleast_2d(np.asarray(gains, float))
    kp, ki, kd = (gains[:, i][None] for i in range(3))
    a, b, c, d = scipy.signal.tf2ss(num, den)
    b, c, direct = b[:, 0], c[0], float(d[0, 0])
    n = a.shape[0]
    if filter_time is None and abs(c @ b) > 1e-14 * np.max(np.abs(c)) * np.max(np.abs(b)) and np.any(kd != 0):
        raise ValueError("an ideal derivative needs a plant of relative degree two or more")
    if direct and filter_time is None:
        raise ValueError("a direct term needs a derivative filter")
    m = int(steps_per_delay)
    h = delay / m
    n_steps = int(round(horizon / h))
    if abs(n_steps * h - horizon) > 1e-9 * horizon:
        raise ValueError("horizon must be a whole number of steps delay / steps_per_delay")
    setpoint = 0.0 if load else 1.0
    batch = gains.shape[0]
    size = n + 1 + (filter_time is not None)

    def control(state, delayed):
        y = c @ state[:n] + direct * delayed
        u = kp * (setpoint_weight * setpoint - y) + ki * state[n]
        if filter_time is None:
            u = u - kd * (c @ a @ state[:n])
        else:
            u = u + kd * (setpoint - y - state[n + 1]) / filter_time
        return u[0] + (1.0 - setpoint)

    def rhs(state, drive):
        y = c @ state[:n] + direct * drive
        out = [a @ state[:n] + np.outer(b, drive), setpoint - y[None]]
        if filter_time is not None:
            out.append(((setpoint - y - state[n + 1]) / filter_time)[None])
        return np.concatenate(out)

    zero = np.zeros(batch)
    w_left, w_right, w_mid = [zero], [control(np.zeros((size, batch)), zero)], []

    def past(store, k):
        return store[k] if k >= 0 else zero

    state = np.zeros((size, batch))
    ys, y_lefts, y_mids = [c @ state[:n]], [c @ state[:n]], []
    for k in range(n_steps):
        d0, dm, d1 = past(w_right, k - m), past(w_mid, k - m), past(w_left, k + 1 - m)
        k1 = rhs(state, d0)
        k2 = rhs(state + 0.5 * h * k1, dm)
        k3 = rhs(state + 0.5 * h * k2, dm)
        k4 = rhs(state + h * k3, d1)
        left = state + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        slope_end = rhs(left, d1)
        middle = 0.5 * (state + left) + h / 8.0 * (k1 - slope_end)
        w_mid.append(control(middle, dm))
        y_mids.append(c @ middle[:n] + direct * dm)
        w_left.append(control(left, d1))
        y_lefts.append(c @ left[:n] + direct * d1)
        state = left.copy()
        if k + 1 == m and filter_time is None and setpoint:
            state[:n] += np.outer(b, kd[0])
        d_right = past(w_right, k + 1 - m)
        w_right.append(control(state, d_right))
        ys.append(c @ state[:n] + direct * d_right)
    y = np.stack(ys, axis=1)
    y_left = np.stack(y_lefts, axis=1)
    y_mid = np.stack(y_mids, axis=1)
    time = np.arange(n_steps + 1) * h
    e0, e1, em = setpoint - y[:, :-1], setpoint - y_left[:, 1:], setpoint - y_mid
    t0, tm = time[:-1], time[:-1] + 0.5 * h

    def simpson(f0, fm, f1):
        return np.sum(h / 6.0 * (f0 + 4 * fm + f1), axis=1)

    integrals = {
        "ise": simpson(e0**2, em**2, e1**2),
        "itse": simpson(t0 * e0**2, tm * em**2, (t0 + h) * e1**2),
    }
    # |e| from the quadratic through the three values, split where it changes sign.
    changes = (np.sign(e0) != np.sign(em)) | (np.sign(em) != np.sign(e1))
    iae, itae = (
        simpson(np.abs(e0), np.abs(em), np.abs(e1)),
        simpson(t0 * np.abs(e0), tm * np.abs(em), (t0 + h) * np.abs(e1)),
    )
    rows, cols = np.nonzero(changes)
    if rows.size:
        s = np.linspace(0.0, 1.0, 65)
        lag0, lagm, lag1 = 2 * (s - 0.5) * (s - 1), -4 * s * (s - 1), 2 * s * (s - 0.5)
        values = e0[rows, cols, None] * lag0 + em[rows, cols, None] * lagm + e1[rows, cols, None] * lag1
        times = time[cols, None] + h * s
        f, g = values[:, :-1], values[:, 1:]
        cross = f * g < 0
        root = np.where(cross, f / np.where(cross, f - g, 1.0), 0.0)
        width = h / 64
        piece = np.where(
            cross, 0.5 * width * (np.abs(f) * root + np.abs(g) * (1 - root)), 0.5 * width * (np.abs(f) + np.abs(g))
        )
        timed = np.where(
            cross,
            0.5 * width * (times[:, :-1] * np.abs(f) * root + times[:, 1:] * np.abs(g) * (1 - root)),
            0.5 * width * (times[:, :-1] * np.abs(f) + times[:, 1:] * np.abs(g)),
        )
        old_iae = h / 6.0 * (np.abs(e0) + 4 * np.abs(em) + np.abs(e1))[rows, cols]
        old_itae = (
            h
            / 6.0
            * (
                t0[cols] * np.abs(e0[rows, cols])
                + 4 * tm[cols] * np.abs(em[rows, cols])
                + (t0[cols] + h) * np.abs(e1[rows, cols])
            )
        )
        np.add.at(iae, rows, piece.sum(axis=1) - old_iae)
        np.add.at(itae, rows, timed.sum(axis=1) - old_itae)
    integrals.update(iae=iae, itae=itae)
    return time, y, integrals


def sampled_limited_reference(
    gains, plant, delay, h, n_steps, limits, filter_time, tracking_time=None, load=False, weights=(1.0, 1.0)
):
    """The sampled-data PID with actuator limits (the definition in
    ``pidjax.sim.digital``) on the rational plant ``(A, B, C, D)`` behind a
    true dead time ``delay``, written out step by step: ``(y, integrals)``
    with ``y`` the output read at each step's start and the integrals (ISE,
    IAE, ITAE, ITSE) of the continuous output over ``n_steps`` steps.

    Each step holds the controller's output; the plant receives it
    ``delay`` later, so its input changes a fraction of a step into the
    step, where the output ``C x + D v`` jumps. Where no whole step
    separates them the loop is algebraic: ``w = A - g sat(w)`` is solved by
    bisection. Between steps the plant is propagated by scipy's matrix
    exponential, and each part of a step is integrated by Simpson's rule on
    128 panels (``|e|`` split at its sign changes by linear interpolation):
    nothing here is shared with pidjax's kernel. ``tracking_time`` is the
    back-calculation's (``None``: clamping); ``weights`` the setpoint's in
    the proportional and the derivative term, ``(b, c)``.
    """
    import scipy.linalg

    a, b, c, d = (np.atleast_2d(np.asarray(m, float)) for m in plant)
    b, c, d = b[:, 0], c[0], float(d[0, 0])
    n = a.shape[0]
    kp, ki, kd = (float(v) for v in gains)
    low, high = limits
    b_weight, c_weight = weights
    level = 0.0 if load else 1.0
    ratio = delay / h
    whole = math.floor(ratio + 1e-9)
    fraction = max(ratio - whole, 0.0) if abs(ratio - round(ratio)) > 1e-9 else 0.0
    ahead = whole + (fraction > 0)
    decay = filter_time / (filter_time + h)
    slope = kd / (filter_time + h)

    def propagation(tau):
        z = np.zeros((n + 1, n + 1))
        z[:n, :n], z[:n, n] = a * tau, b * tau
        e = scipy.linalg.expm(z)
        return e[:n, :n], e[:n, n]

    panels = 128
    parts = [(fraction * h, 0.0), ((1.0 - fraction) * h, fraction * h)]
    nodes = [[propagation(length * s) for s in np.linspace(0.0, 1.0, panels + 1)] for length, _ in parts]
    weights = np.ones(panels + 1)
    weights[1:-1:2], weights[2:-1:2] = 4.0, 2.0

    def part_sums(x, v, length, start, part_nodes):
        if length <= 0:
            return np.zeros(4), x
        e = np.array([level - (c @ (phi @ x + gamma * v) + d * v) for phi, gamma in part_nodes])
        t = start + length * np.linspace(0.0, 1.0, panels + 1)
        w = weights * length / (3 * panels)
        ise, itse = w @ e**2, w @ (t * e**2)
        # |e| by trapezoids split at the sign changes: second order in the panel.
        f, g = e[:-1], e[1:]
        cross = f * g < 0
        root = np.where(cross, f / np.where(cross, f - g, 1.0), 0.0)
        width = length / panels
        tf, tg = t[:-1] * np.abs(f), t[1:] * np.abs(g)
        iae = 0.5 * width * np.where(cross, np.abs(f) * root + np.abs(g) * (1 - root), np.abs(f) + np.abs(g))
        itae = 0.5 * width * np.where(cross, tf * root + tg * (1 - root), tf + tg)
        phi, gamma = part_nodes[-1]
        return np.array([ise, iae.sum(), itae.sum(), itse]), phi @ x + gamma * v

    inputs = {}
    x = np.zeros(n)
    integral = derivative = previous = 0.0
    outputs, sums = [], np.zeros(4)
    for k in range(n_steps):
        known = c @ x + d * (inputs.get(k - ahead, 0.0) if ahead else 1.0 - level)
        drive = kp * b_weight * level + integral + decay * derivative + slope * (c_weight * level - previous)
        drive -= (kp + slope) * known
        gain = (kp + slope) * d if ahead == 0 else 0.0
        span = abs(gain) * max(abs(low), abs(high)) + 1.0
        lo, hi = drive - span, drive + span
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if mid + gain * min(max(mid, low), high) < drive else (lo, mid)
        w = 0.5 * (lo + hi)
        u = min(max(w, low), high)
        y = known + (d * u if ahead == 0 else 0.0)
        error = level - y
        derivative = decay * derivative + slope * ((c_weight * level - y) - previous)
        previous = c_weight * level - y
        inputs[k] = u + 1.0 - level
        if tracking_time is None:
            pushing = u != w and np.sign(ki * error) == np.sign(w - u)
            integral += 0.0 if pushing else h * ki * error
        else:
            integral += h * (ki * error + (u - w) / tracking_time)
        outputs.append(y)
        start = k * h
        v_old, v_new = inputs.get(k - whole - 1, 0.0), inputs.get(k - whole, 0.0)
        first, x = part_sums(x, v_old, parts[0][0], start, nodes[0])
        second, x = part_sums(x, v_new, parts[1][0], start + parts[1][1], nodes[1])
        sums += first + second
    return np.array(outputs), dict(zip(("ise", "iae", "itae", "itse"), sums, strict=True))
