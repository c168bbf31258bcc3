"""Classical tuning rules, each returning parallel gains (Kp, Ki, Kd)."""

from __future__ import annotations

import jax.numpy as jnp

from ._api import ultimate


def ziegler_nichols_closed_loop(plant, *, delay_model: str = "exact", pade_order: int = 4):
    """Ziegler-Nichols ultimate-gain PID: ``Kp = 0.6 Ku``, ``Ti = Tu / 2``, ``Td = Tu / 8``.

    Ku and Tu are taken at the phase crossover of the plant with the chosen
    delay model (the paper used its DFR approximant, ``delay_model="dfr2"``).

    Returns:
        ``(..., 3)`` gains (Kp, Ki = Kp / Ti, Kd = Kp Td), batched like the plant.

    References:
        J. G. Ziegler and N. B. Nichols, "Optimum settings for automatic
        controllers", Trans. ASME 64 (1942) 759-768.
    """
    ku, tu = ultimate(plant, delay_model=delay_model, pade_order=pade_order)
    kp = 0.6 * ku
    return jnp.stack([kp, kp / (tu / 2.0), kp * tu / 8.0], axis=-1)


RULES = {"ziegler_nichols_closed_loop": ziegler_nichols_closed_loop}
