"""pidjax: fast, batched PID tuning and evaluation for plants with dead time."""

from . import paper, rules
from ._api import (
    STEP_INPUTS,
    Trajectory,
    available_cores,
    evaluate,
    is_stable,
    margins,
    simulate,
    step_metrics,
    ultimate,
)
from ._constraints import CONSTRAINT_PENALTY, CONSTRAINTS
from ._controller import PIDOptions
from ._delay import DELAY_MODELS
from ._frequency import Margins
from ._ga import GAConfig, GAParams, GAState, GATrace, evolve
from ._loop import DIVERGENCE_BOUND
from ._measures import CONVENTIONS, INDEX_NAMES, UNSTABLE_PENALTY, Indices, StepMetrics, step_metrics_from_response
from ._pareto import ParetoFront, pareto
from ._plants import FOPDT, IPDT, SOPDT
from ._refine import Refinement, refine
from ._results import SweepTable, Tuning
from ._retune import Retuner
from ._tune import (
    ENCODINGS,
    OBJECTIVES,
    PRECISIONS,
    SETPOINT_WEIGHT_RANGE,
    SWEEP_CHUNK,
    sweep,
    tune,
    warm_start,
)

__version__ = "0.1.0"

__all__ = [
    "CONSTRAINTS",
    "CONSTRAINT_PENALTY",
    "CONVENTIONS",
    "DELAY_MODELS",
    "DIVERGENCE_BOUND",
    "ENCODINGS",
    "FOPDT",
    "GAConfig",
    "GAParams",
    "GAState",
    "GATrace",
    "INDEX_NAMES",
    "IPDT",
    "OBJECTIVES",
    "PRECISIONS",
    "Indices",
    "Margins",
    "PIDOptions",
    "ParetoFront",
    "Refinement",
    "Retuner",
    "SETPOINT_WEIGHT_RANGE",
    "SOPDT",
    "STEP_INPUTS",
    "SWEEP_CHUNK",
    "StepMetrics",
    "SweepTable",
    "Trajectory",
    "Tuning",
    "UNSTABLE_PENALTY",
    "available_cores",
    "evaluate",
    "evolve",
    "is_stable",
    "margins",
    "paper",
    "pareto",
    "refine",
    "rules",
    "simulate",
    "step_metrics",
    "step_metrics_from_response",
    "sweep",
    "tune",
    "ultimate",
    "warm_start",
]
