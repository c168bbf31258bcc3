"""Rational closed loops as numpy polynomials, for the scipy / python-control oracles."""

from __future__ import annotations

import control
import numpy as np
import scipy.signal

import pidjax


def plant_of(kind, delay):
    """The pidjax plant whose polynomials ``plant_polynomials(kind)`` gives."""
    return {
        "fopdt": pidjax.FOPDT(1.0, 1.0, delay),
        "sopdt": pidjax.SOPDT(1.0, 1.0, 0.5, delay),
        "ipdt": pidjax.IPDT(1.0, delay),
    }[kind]


def exact_loop(gains, delay, omega):
    """L(j omega) = C G e^{-j omega L} of the ideal PID on the FOPDT with K = T = 1."""
    s = 1j * omega
    return (gains[0] + gains[1] / s + gains[2] * s) / (s + 1) * np.exp(-s * delay)


def plant_polynomials(kind, gain=1.0, time_constant=1.0, time_constant_2=0.5):
    """(num, den), descending powers, of the rational part of a plant."""
    if kind == "fopdt":
        return np.array([gain]), np.array([time_constant, 1.0])
    if kind == "sopdt":
        return np.array([gain]), np.polymul([time_constant, 1.0], [time_constant_2, 1.0])
    if kind == "ipdt":
        return np.array([gain]), np.array([1.0, 0.0])
    raise ValueError(kind)


def delay_polynomials(model, delay, order=4):
    """(num, den) of the delay approximant: the paper's eq. 7, or python-control's Pade."""
    if delay == 0:
        return np.array([1.0]), np.array([1.0])
    if model == "dfr2":
        return np.array([0.0954 * delay**2, -0.49 * delay, 1.0]), np.array([0.0954 * delay**2, 0.49 * delay, 1.0])
    num, den = control.pade(delay, order)
    return np.asarray(num, float), np.asarray(den, float)


def controller_polynomials(gains, filter_time=None, b=1.0, c=1.0):
    """Feedback C(s) and setpoint C_r(s) numerators over a common denominator."""
    kp, ki, kd = gains
    if filter_time is None:
        den = np.array([1.0, 0.0])
        feedback = np.array([kd, kp, ki])
        setpoint = np.array([kd * c, kp * b, ki])
    else:
        tf = filter_time
        den = np.array([tf, 1.0, 0.0])
        feedback = np.array([kp * tf + kd, kp + ki * tf, ki])
        setpoint = np.array([kp * b * tf + kd * c, kp * b + ki * tf, ki])
    return feedback, setpoint, den


def _loop_polynomials(gains, plant_poly, delay_poly, filter_time, b=1.0, c=1.0):
    """The controller's (feedback, setpoint, denominator) polynomials, the
    delayed plant's (num, den), and the loop's characteristic polynomial."""
    n_c, n_r, d_c = controller_polynomials(gains, filter_time, b, c)
    n_p = np.polymul(plant_poly[0], delay_poly[0])
    d_p = np.polymul(plant_poly[1], delay_poly[1])
    characteristic = np.polyadd(np.polymul(d_c, d_p), np.polymul(n_c, n_p))
    return (n_c, n_r, d_c), n_p, characteristic


def closed_loop(gains, plant_poly, delay_poly, filter_time=None, b=1.0, c=1.0):
    """(num, den) of setpoint -> output: C_r P / (1 + C P)."""
    (_, n_r, _), n_p, den = _loop_polynomials(gains, plant_poly, delay_poly, filter_time, b, c)
    return np.trim_zeros(np.polymul(n_r, n_p), "f"), np.trim_zeros(den, "f")


def load_loop(gains, plant_poly, delay_poly, filter_time=None):
    """(num, den) of a load at the plant input -> output: P / (1 + C P)."""
    (_, _, d_c), n_p, den = _loop_polynomials(gains, plant_poly, delay_poly, filter_time)
    return np.trim_zeros(np.polymul(d_c, n_p), "f"), np.trim_zeros(den, "f")


def open_loop(gains, plant_poly, delay_poly, filter_time=None):
    n_c, _, d_c = controller_polynomials(gains, filter_time)
    return control.tf(
        np.polymul(n_c, np.polymul(*[plant_poly[0], delay_poly[0]])),
        np.polymul(d_c, np.polymul(plant_poly[1], delay_poly[1])),
    )


# The paper's samples: 15 s at 0.01 s. A rational kernel's sampled response
# agrees with scipy's at every sample to RTOL; the absolute floor ATOL only
# matters where the response itself passes through zero.
DT, N = 0.01, 1501
TIME = np.arange(N) * DT
RTOL, ATOL = 1e-6, 1e-9


def scipy_step(num, den):
    """scipy.signal's step response of ``num / den`` at ``TIME``."""
    _, y = scipy.signal.step(scipy.signal.lti(num, den), T=TIME)
    return y
