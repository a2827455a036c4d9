"""The paper's mathematics and the guidance step: pure, numpy/scipy only.

No sockets, no clocks, no pymavlink: time is passed in. See ``docs/core.md`` for
every convention and where this library departs from the paper.
"""

from .coordination import CheckMode, Evaluation, constraints_26_literal, evaluate, pair_cost
from .errors import FcfcaError, ParameterError
from .forecast import Forecast, ForecastMode, forecast, forecast_reference, pairwise, theorem1_paper
from .params import FormationParams
from .solver import Assignment, Coordination, Plan, PlanStatus, SolverKind, SolverOptions, Strategy, plan

__all__ = [
    "CheckMode", "Coordination", "Evaluation", "FcfcaError", "Forecast", "ForecastMode",
    "FormationParams", "ParameterError", "Plan", "PlanStatus", "SolverKind", "SolverOptions",
    "Assignment", "Strategy",
    "constraints_26_literal", "evaluate", "forecast", "forecast_reference", "pair_cost",
    "pairwise", "plan", "theorem1_paper",
]
