"""Offline goal-set optimisation: expected-error objectives over a goal heatmap and their optimisers.

`optimize_goal_set` (method "default" or the paper's "hill-climb"), `refine_goal_set` (a given set improved by
the default optimiser's local moves), `neighbourhood_search` and
`perturbation_search` (stage-2 pseudo-labels), `expected_cost` (many sets
at once, numpy), `prepare_heatmap`, and the exact miss-rate reference `exact_miss_optimum` (MILP). Knows
heatmaps, nothing about models.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dtnt_pipeline.optimize.api import (
        METHODS,
        neighbourhood_search,
        optimize_goal_set,
        perturbation_search,
        refine_goal_set,
    )
    from dtnt_pipeline.optimize.exact import ExactResult, exact_miss_optimum
    from dtnt_pipeline.optimize.objective import expected_cost, expected_errors, prepare_heatmap
    from dtnt_pipeline.optimize.result import GoalSetResult

# Loaded on first use (PEP 562), so that `optimize.settings` is importable without numba (the command line).
_HOMES = {
    "METHODS": "api",
    "neighbourhood_search": "api",
    "optimize_goal_set": "api",
    "perturbation_search": "api",
    "refine_goal_set": "api",
    "ExactResult": "exact",
    "exact_miss_optimum": "exact",
    "expected_cost": "objective",
    "expected_errors": "objective",
    "prepare_heatmap": "objective",
    "GoalSetResult": "result",
}


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOMES[name]}"), name)


__all__ = [
    "METHODS",
    "ExactResult",
    "GoalSetResult",
    "exact_miss_optimum",
    "expected_cost",
    "expected_errors",
    "neighbourhood_search",
    "optimize_goal_set",
    "perturbation_search",
    "prepare_heatmap",
    "refine_goal_set",
]
