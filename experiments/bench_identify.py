"""Identification's speed: ``pidjax.identify`` of a noisy step test against
scipy's Levenberg-Marquardt on the same model, in the same run.

The record: ``2 e^{-0.7 s} / (1.5 s + 1)`` from rest, a unit step at 2 s,
``--samples`` samples over 20 s, white noise of 0.02. pidjax's first call
compiles (cold, in this process); the warm time is the median of
``--repeats`` further calls on fresh noise of the same length. The baseline
is ``scipy.optimize.least_squares(method="lm")`` on the FOPDT's closed-form
step response (the same four parameters: gain, time constant, delay and the
output's level), started from the two-point estimate, with its default
finite-difference Jacobian. Both estimates are printed beside the truth.
Other models (``--models sopdt ipdt ifopdt``) report pidjax alone.

    python experiments/bench_identify.py [--samples 1000] [--repeats 20] [--models fopdt sopdt]
"""

from __future__ import annotations

import statistics
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from _bench import load_average, parser, table, write_report  # noqa: E402

import pidjax  # noqa: E402

TRUTH = {"gain": 2.0, "time_constant": 1.5, "delay": 0.7}


def step_record(samples, seed, kind="fopdt"):
    t = np.linspace(0.0, 20.0, samples)
    u = np.where(t >= 2.0, 1.0, 0.0)
    tau = np.maximum(t - 2.0 - TRUTH["delay"], 0.0)
    k, time_constant = TRUTH["gain"], TRUTH["time_constant"]
    y = 3.0 + k * -np.expm1(-tau / time_constant)
    if kind == "integrating":
        y = 3.0 + 0.3 * tau
    return t, u, y + 0.02 * np.random.default_rng(seed).standard_normal(samples)


def scipy_fit(t, u, y):
    """The baseline: scipy's LM on the closed form, from the two-point estimate."""
    from scipy.optimize import least_squares

    step_time = t[np.argmax(u > 0)]
    level, final = y[t < step_time].mean(), y[-len(y) // 10 :].mean()
    fraction = (y - level) / (final - level)
    after = t >= step_time
    t28 = t[after][np.argmax(fraction[after] >= 0.283)] - step_time
    t63 = t[after][np.argmax(fraction[after] >= 0.632)] - step_time
    time_constant = 1.5 * (t63 - t28)
    start = [final - level, time_constant, max(t63 - time_constant, 0.0), level]

    def residual(p):
        gain, tc, delay, offset = p
        tau = np.maximum(t - step_time - delay, 0.0)
        return offset + gain * -np.expm1(-tau / tc) - y

    return least_squares(residual, start, method="lm").x


def main():
    p = parser(__doc__.splitlines()[0], "identify")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--models", nargs="+", default=["fopdt"], choices=["fopdt", "sopdt", "ipdt", "ifopdt"])
    p.set_defaults(repeats=20)
    args = p.parse_args()
    load = load_average()
    rows, report = [], {}
    for model in args.models:
        kind = "integrating" if model in ("ipdt", "ifopdt") else "fopdt"
        start = time.perf_counter()
        first = pidjax.identify(*step_record(args.samples, 0, kind), model)
        cold = time.perf_counter() - start
        warm = []
        for seed in range(1, args.repeats + 1):
            record = step_record(args.samples, seed, kind)
            start = time.perf_counter()
            fit = pidjax.identify(*record, model)
            warm.append(time.perf_counter() - start)
        entry = {"cold_s": cold, "warm_median_s": statistics.median(warm), "warm_s": warm}
        entry["parameters"] = fit.parameters
        if model == "fopdt":
            baseline = []
            for seed in range(1, args.repeats + 1):
                record = step_record(args.samples, seed)
                start = time.perf_counter()
                estimate = scipy_fit(*record)
                baseline.append(time.perf_counter() - start)
            entry["scipy_median_s"] = statistics.median(baseline)
            names = ("gain", "time_constant", "delay")
            entry["scipy_parameters"] = dict(zip(names, map(float, estimate[:3]), strict=True))
            entry["ratio_pidjax_to_scipy"] = entry["warm_median_s"] / entry["scipy_median_s"]
        report[model] = entry
        scipy_ms = f"{entry['scipy_median_s'] * 1e3:.1f}" if model == "fopdt" else "-"
        ratio = f"{entry['ratio_pidjax_to_scipy']:.2f}" if model == "fopdt" else "-"
        rows.append([model, f"{cold:.2f}", f"{entry['warm_median_s'] * 1e3:.1f}", scipy_ms, ratio, first.converged])
        print(fit)
        if model == "fopdt":
            print(f"scipy: {entry['scipy_parameters']}; truth {TRUTH}")
    print(f"\n{args.samples} samples; warm: median of {args.repeats} calls on fresh noise")
    print(table(["model", "cold s", "warm ms", "scipy lm ms", "ratio", "converged"], rows))
    write_report(args, "identify", load, "float64", {"samples": args.samples}, results=report)


if __name__ == "__main__":
    main()
