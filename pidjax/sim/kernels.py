"""The closed-loop kernels by ``LoopConfig.path``."""

from __future__ import annotations

from pidjax.sim.dead_time import simulate_dead_time
from pidjax.sim.digital import simulate_digital
from pidjax.sim.rational import simulate_rational

SIMULATORS = {
    "rational": simulate_rational,
    "dead_time": simulate_dead_time,
    "digital": simulate_digital,
}
