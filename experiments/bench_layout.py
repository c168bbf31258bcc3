"""Two layouts of the same population time loop in JAX, timed against each other.

Every member runs ``x <- E x + g`` (4 states) for 1501 steps from ``x = 0`` and
accumulates ``sum (1 - x[0])**2``:

* A: ``jax.vmap`` over a one-member ``lax.scan`` whose step is ``E @ x + g``;
* B: one ``lax.scan`` over the whole population laid out batch-last, ``E`` of
  shape (4, 4, B), the product unrolled into ``sum_j E[i, j] * x[j] + g[i]``;
* C: B over sequential chunks of the population with ``jax.lax.map``.

Each variant gets its inputs already in its own layout, so no transpose is timed.

    python experiments/bench_layout.py [--quick] [--float32]
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from _bench import check_repeats, load_average, parser, table, timed, write_report

NAME = "bench_layout"
SEED = 0
STEPS = 1501
N_STATE = 4
# Spectral radii are drawn from this range: stable, some slowly decaying.
RADII = (0.5, 0.99)


def system(size):
    """Random stable ``E`` (size, 4, 4) and ``g`` (size, 4)."""
    rng = np.random.default_rng(SEED)
    m = rng.normal(size=(size, N_STATE, N_STATE))
    radius = np.max(np.abs(np.linalg.eigvals(m)), axis=-1)
    e = m * (rng.uniform(*RADII, size) / radius)[:, None, None]
    g = 0.1 * rng.normal(size=(size, N_STATE))
    return e, g


def vmapped(e, g):
    """A: ``e`` (B, 4, 4), ``g`` (B, 4)."""

    def one(e, g):
        def step(carry, _):
            x, total = carry
            x = e @ x + g
            return (x, total + (1.0 - x[0]) ** 2), None

        zero = jnp.zeros((), g.dtype)
        (_, total), _ = jax.lax.scan(step, (jnp.zeros_like(g), zero), None, length=STEPS)
        return total

    return jax.vmap(one)(e, g)


def batch_last(e, g):
    """B: ``e`` (4, 4, B), ``g`` (4, B)."""

    def step(carry, _):
        x, total = carry
        x = jnp.stack([sum(e[i, j] * x[j] for j in range(N_STATE)) + g[i] for i in range(N_STATE)])
        return (x, total + (1.0 - x[0]) ** 2), None

    (_, total), _ = jax.lax.scan(step, (jnp.zeros_like(g), jnp.zeros_like(g[0])), None, length=STEPS)
    return total


def chunked(e, g, chunk):
    """C: B on ``chunk`` members at a time; the last chunk is padded with copies of the last member."""
    size = g.shape[-1]
    n_chunks = -(-size // chunk)
    pad = n_chunks * chunk - size
    e = jnp.concatenate([e, jnp.repeat(e[..., -1:], pad, axis=-1)], axis=-1)
    g = jnp.concatenate([g, jnp.repeat(g[..., -1:], pad, axis=-1)], axis=-1)
    e = jnp.moveaxis(e.reshape(N_STATE, N_STATE, n_chunks, chunk), 2, 0)
    g = jnp.moveaxis(g.reshape(N_STATE, n_chunks, chunk), 1, 0)
    return jax.lax.map(lambda args: batch_last(*args), (e, g)).reshape(-1)[:size]


def main():
    p = parser(__doc__.split("\n\n")[0], NAME)
    args = p.parse_args()
    check_repeats(p, args)
    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    sizes, chunks = ((1000,), (512,)) if args.quick else ((1000, 10_000), (512, 1024))
    dtype = np.float32 if args.float32 else np.float64
    # Float32 sums of 1501 terms agree only to a few ulps times the step count.
    rtol = 1e-4 if args.float32 else 1e-9
    load = load_average()
    print(f"{STEPS} steps, {np.dtype(dtype).name}, median of {args.repeats} calls after a warm-up")
    print(f"load average at start (1, 5, 15 min): {load}")

    rows = []
    for size in sizes:
        e, g = (jnp.asarray(v, dtype) for v in system(size))
        e_last, g_last = jnp.moveaxis(e, 0, -1), jnp.moveaxis(g, 0, -1)
        variants = {"A vmap(scan)": (jax.jit(vmapped), (e, g)), "B batch-last": (jax.jit(batch_last), (e_last, g_last))}
        for chunk in chunks:
            variants[f"C chunks of {chunk}"] = (jax.jit(partial(chunked, chunk=chunk)), (e_last, g_last))
        baseline = None
        for name, (fn, inputs) in variants.items():
            timing = timed(lambda fn=fn, inputs=inputs: fn(*inputs).block_until_ready(), args.repeats)
            total = np.asarray(timing.pop("value"))
            if baseline is None:
                baseline = {"total": total, "median_s": timing["median_s"]}
            rel = float(np.max(np.abs(total - baseline["total"]) / np.abs(baseline["total"])))
            row = {
                "size": size,
                "variant": name,
                **timing,
                "members_per_s": size / timing["median_s"],
                "speedup_vs_a": baseline["median_s"] / timing["median_s"],
                "max_rel_diff_vs_a": rel,
                "allclose_vs_a": bool(np.allclose(total, baseline["total"], rtol=rtol, atol=0.0)),
            }
            print(f"  N={size} {name}: {timing['median_s'] * 1e3:.1f} ms")
            rows.append(row)

    print()
    print(
        table(
            ["N", "variant", "median ms", "compile s", "members/s", "speed-up vs A", "max rel diff vs A", "allclose"],
            [
                [
                    r["size"],
                    r["variant"],
                    f"{r['median_s'] * 1e3:.1f}",
                    f"{r['compile_s']:.2f}",
                    f"{r['members_per_s']:,.0f}",
                    f"{r['speedup_vs_a']:.2f}",
                    f"{r['max_rel_diff_vs_a']:.1e}",
                    r["allclose_vs_a"],
                ]
                for r in rows
            ],
        )
    )
    agree = all(r["allclose_vs_a"] for r in rows)
    print(f"all variants agree with A (rtol {rtol:g}): {agree}")
    write_report(
        args,
        NAME,
        load,
        np.dtype(dtype).name,
        {
            "steps": STEPS,
            "states": N_STATE,
            "seed": SEED,
            "spectral_radii": RADII,
            "sizes": sizes,
            "chunks": chunks,
            "rtol": rtol,
        },
        all_agree=agree,
        rows=rows,
    )
    if not agree:
        raise SystemExit("variants disagree")


if __name__ == "__main__":
    main()
