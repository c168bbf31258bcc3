"""Performance indices written out plainly from sampled errors, for the tests."""

import numpy as np


def paper_indices(error, dt):
    t = np.arange(error.shape[-1]) * dt
    ise = np.sum(error**2, -1)
    return {
        "mse": ise / error.shape[-1],
        "iae": np.sum(np.abs(error), -1),
        "ise": ise,
        "itae": np.sum(t * np.abs(error), -1),
        "itse": np.sum(t * error**2, -1),
    }


def integral_indices(error, dt):
    t = np.arange(error.shape[-1]) * dt

    def trapezoid(f):
        return dt * (np.sum(f, -1) - 0.5 * (f[..., 0] + f[..., -1]))

    ise = trapezoid(error**2)
    return {
        "mse": ise / t[-1],
        "iae": trapezoid(np.abs(error)),
        "ise": ise,
        "itae": trapezoid(t * np.abs(error)),
        "itse": trapezoid(t * error**2),
    }
