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

import numpy as np


def dead_time_reference(gains, gain, time_constant, delay, dt, n_samples, nodes_per_step, load=False):
    """Sampled right-continuous outputs ``y(k dt)`` of a batch of controllers.

    ``delay`` and ``dt`` must both be whole multiples of the internal step
    ``dt / nodes_per_step``. With ``load`` the loop responds to a unit step
    added to the controller output ahead of the delay, the setpoint at 0:
    the forcing gains ``K d(t - L)`` and there is no setpoint impulse.
    """
    setpoint = 0.0 if load else 1.0
    gains = np.atleast_2d(np.asarray(gains, float))
    kp, ki, kd = gains[:, 0], gains[:, 1], gains[:, 2]
    k, t = float(gain), float(time_constant)
    h = dt / nodes_per_step
    m = int(round(delay / h))
    if abs(m * h - delay) > 1e-12 or m < 1:
        raise ValueError("delay must be a whole number of internal steps")
    n_nodes = (n_samples - 1) * nodes_per_step + 1
    batch = gains.shape[0]
    y_left = np.zeros((n_nodes, batch))
    y_right = np.zeros((n_nodes, batch))
    z = np.zeros((n_nodes, batch))
    v_right = np.zeros(batch)

    def delayed(j, side):
        """(y, z, setpoint) at node j on the given side; zero before t = 0."""
        if j < 0 or (j == 0 and side == "left"):
            return np.zeros(batch), np.zeros(batch), 0.0
        return (y_left if side == "left" else y_right)[j], z[j], 1.0

    def forcing(j, side):
        y_d, z_d, r_d = delayed(j, side)
        return k * (kp * (setpoint * r_d - y_d) + ki * z_d + (1.0 - setpoint) * r_d), y_d

    f_start, yd_start = forcing(-m, "right")
    for i in range(n_nodes - 1):
        f_end, yd_end = forcing(i + 1 - m, "left")
        y_now = y_right[i]
        rhs_now = -y_now + f_start
        # Trapezoid for v with y(t_{i+1}) = (v - K Kd y_d) / T solved exactly.
        v_left = (v_right + 0.5 * h * (rhs_now + f_end + k * kd * yd_end / t)) / (1.0 + 0.5 * h / t)
        y_left[i + 1] = (v_left - k * kd * yd_end) / t
        z[i + 1] = z[i] + 0.5 * h * ((setpoint - y_now) + (setpoint - y_left[i + 1]))
        v_right = v_left + (setpoint * k * kd if i + 1 == m else 0.0)
        f_start, yd_start = forcing(i + 1 - m, "right")
        y_right[i + 1] = (v_right - k * kd * yd_start) / t
    return y_right[::nodes_per_step].T
