"""Semi-public names: the pieces behind the public API that the tests, the
experiments and other privileged callers (an optimiser of your own on
pidjax's fitness, a study of the kernels) use. They follow the code and may
change in any release; every other name outside :mod:`pidjax` is private.

- The evaluator's plan: :func:`checked_batch` (the public functions' checks
  and their flat batch), :func:`flat_batch`, :func:`loop_config` (the
  kernels' static configuration of a batch), :func:`delay_groups` and
  :func:`rational_phases` (how a batch is split and stepped).
- The kernels' pieces: :func:`simulate_rational` and the quadrature of the
  absolute-error integrals, :func:`absolute_integrals`.
- Identification's open-loop response, :func:`held_response` (exact for
  an input held between samples, behind a dead time).
- The tuner's pieces: :func:`fitness_function` (the GA's objective),
  :func:`search_box`, :func:`encode`, :data:`SETPOINT_TARGET` and the
  constraint penalty :func:`penalised`.
- The GA's operators (GAOT's), by name, and :func:`operator_rows`.
- The paper study's pieces: :data:`TRUE_LOOP`, :func:`paper_style_bounds`,
  :func:`bounds_study`, :func:`true_delay_check`,
  :func:`true_delay_reoptimised`, :func:`reconstruct_iterative_method`.
- Small helpers: :func:`delay_model_of` (a delay model by the command
  line's name and order), :func:`indices_from_response` (the indices of
  sampled errors), :func:`sincos` (the frequency analysis' cosine and sine),
  the command line's :func:`cli` (``pidjax ...`` with a list of arguments)
  and its progress reports, :class:`ProgressBar` on a terminal and
  :class:`ProgressLines` elsewhere.

White-box tests also patch constants of ``pidjax.analysis.evaluation`` (its
block, group and thread sizes) and the kernels of ``pidjax.sim``; those
are no interface at all.
"""

from pidjax._cli import ProgressBar, ProgressLines
from pidjax._cli import main as cli
from pidjax.analysis.constraints import penalised
from pidjax.analysis.evaluation import checked_batch, delay_groups, flat_batch, loop_config, rational_phases
from pidjax.analysis.frequency import sincos
from pidjax.analysis.measures import indices_from_response
from pidjax.identification.response import held_response
from pidjax.models.delay import delay_model_of
from pidjax.optim.ga import (
    CROSSOVERS,
    MUTATIONS,
    arithmetic_crossover,
    boundary_mutation,
    geometric_selection,
    heuristic_crossover,
    initial_population,
    multi_non_uniform_mutation,
    non_uniform_mutation,
    operator_rows,
    simple_crossover,
    uniform_mutation,
)
from pidjax.sim.quadrature import absolute_integrals
from pidjax.sim.rational import simulate_rational
from pidjax.studies.paper_beyond import (
    TRUE_LOOP,
    bounds_study,
    paper_style_bounds,
    true_delay_check,
    true_delay_reoptimised,
)
from pidjax.studies.paper_study import reconstruct_iterative_method
from pidjax.tuning.tune import SETPOINT_TARGET, encode, fitness_function, search_box

__all__ = [
    "CROSSOVERS",
    "MUTATIONS",
    "ProgressBar",
    "ProgressLines",
    "SETPOINT_TARGET",
    "TRUE_LOOP",
    "absolute_integrals",
    "arithmetic_crossover",
    "boundary_mutation",
    "bounds_study",
    "checked_batch",
    "cli",
    "delay_groups",
    "delay_model_of",
    "encode",
    "fitness_function",
    "flat_batch",
    "geometric_selection",
    "held_response",
    "heuristic_crossover",
    "indices_from_response",
    "initial_population",
    "loop_config",
    "multi_non_uniform_mutation",
    "non_uniform_mutation",
    "operator_rows",
    "paper_style_bounds",
    "penalised",
    "rational_phases",
    "reconstruct_iterative_method",
    "search_box",
    "simple_crossover",
    "sincos",
    "simulate_rational",
    "true_delay_check",
    "true_delay_reoptimised",
    "uniform_mutation",
]
