"""Offline goal-set optimisation: expected-error objectives over a goal heatmap and their optimisers.

`optimize_goal_set` (method "default" or the paper's "hill-climb"), `neighbourhood_search` (stage-2
pseudo-labels), `expected_cost` (many sets at once, numpy), `prepare_heatmap`, and the exact miss-rate
reference `exact_miss_optimum` (MILP). Knows heatmaps, nothing about models.
"""

from dtnt_pipeline.optimize.api import METHODS, neighbourhood_search, optimize_goal_set
from dtnt_pipeline.optimize.exact import ExactResult, exact_miss_optimum
from dtnt_pipeline.optimize.objective import expected_cost, expected_errors, prepare_heatmap
from dtnt_pipeline.optimize.result import GoalSetResult

__all__ = [
    "METHODS",
    "ExactResult",
    "GoalSetResult",
    "exact_miss_optimum",
    "expected_cost",
    "expected_errors",
    "neighbourhood_search",
    "optimize_goal_set",
    "prepare_heatmap",
]
