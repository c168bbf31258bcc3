"""pidjax: fast, batched PID tuning and evaluation for plants with dead time."""

from pidjax import benchmarks, paper, rules
from pidjax.analysis.constraints import CONSTRAINT_PENALTY, CONSTRAINTS
from pidjax.analysis.evaluation import (
    Trajectory,
    available_cores,
    evaluate,
    is_stable,
    margins,
    simulate,
    step_metrics,
    ultimate,
)
from pidjax.analysis.frequency import Margins
from pidjax.analysis.measures import (
    CONVENTIONS,
    INDEX_NAMES,
    UNSTABLE_PENALTY,
    Indices,
    StepMetrics,
    step_metrics_from_response,
)
from pidjax.analysis.settings import RESPONSES, Loop
from pidjax.cache import disable_compilation_cache, enable_compilation_cache
from pidjax.identification.fit import identify
from pidjax.identification.result import Identification, load_plant, plant_dict
from pidjax.identification.structures import MODELS as IDENTIFICATION_MODELS
from pidjax.identification.structures import Template
from pidjax.models.controller import DISCRETE_METHODS, PIDOptions
from pidjax.models.delay import DFR2, Exact, Pade
from pidjax.models.discrete import DiscretePID, DiscreteState, discretize
from pidjax.models.export import export
from pidjax.models.interop import from_control, to_control
from pidjax.models.linear import Realisation, StateSpace, TransferFunction, stack, underdamped
from pidjax.models.plants import FOPDT, IPDT, SOPDT
from pidjax.models.reduction import reduce
from pidjax.optim.ga import GAConfig, GAParams, GAState, GATrace, evolve
from pidjax.optim.refine import Refinement, refine
from pidjax.scale.sweep import SWEEP_CHUNK, sweep
from pidjax.sim.loop import DIVERGENCE_BOUND
from pidjax.tuning.pareto import ParetoFront, pareto
from pidjax.tuning.results import SweepTable, Tuning
from pidjax.tuning.retune import RETUNE_GA, Retuner
from pidjax.tuning.settings import ENCODINGS, GA, OBJECTIVES, PRECISIONS, Goal, Refine
from pidjax.tuning.tune import SETPOINT_WEIGHT_RANGE, tune, warm_start

__version__ = "0.1.0"

__all__ = [
    "CONSTRAINTS",
    "CONSTRAINT_PENALTY",
    "CONVENTIONS",
    "DFR2",
    "DISCRETE_METHODS",
    "DIVERGENCE_BOUND",
    "DiscretePID",
    "DiscreteState",
    "ENCODINGS",
    "Exact",
    "FOPDT",
    "GA",
    "GAConfig",
    "GAParams",
    "GAState",
    "GATrace",
    "IDENTIFICATION_MODELS",
    "Identification",
    "Goal",
    "INDEX_NAMES",
    "IPDT",
    "OBJECTIVES",
    "PRECISIONS",
    "Indices",
    "Loop",
    "Margins",
    "PIDOptions",
    "Pade",
    "ParetoFront",
    "RETUNE_GA",
    "Refine",
    "RESPONSES",
    "Refinement",
    "Realisation",
    "Retuner",
    "SETPOINT_WEIGHT_RANGE",
    "SOPDT",
    "StateSpace",
    "SWEEP_CHUNK",
    "StepMetrics",
    "Template",
    "SweepTable",
    "Trajectory",
    "TransferFunction",
    "Tuning",
    "UNSTABLE_PENALTY",
    "available_cores",
    "benchmarks",
    "disable_compilation_cache",
    "discretize",
    "enable_compilation_cache",
    "evaluate",
    "evolve",
    "export",
    "from_control",
    "identify",
    "is_stable",
    "load_plant",
    "margins",
    "paper",
    "pareto",
    "plant_dict",
    "reduce",
    "refine",
    "rules",
    "simulate",
    "step_metrics",
    "step_metrics_from_response",
    "stack",
    "sweep",
    "to_control",
    "tune",
    "ultimate",
    "underdamped",
    "warm_start",
]
