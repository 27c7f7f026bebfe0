"""Offline goal-set optimisation: expected-error objectives over a goal heatmap and their optimisers.

`optimize.api`: `optimize_goal_set` (method "default" or the paper's "hill-climb"), `refine_goal_set` (a given set
improved by the default optimiser's local moves), `neighbourhood_search` and `perturbation_search` (stage-2
pseudo-labels), METHODS;
`optimize.objective`: `expected_cost` (many sets at once, numpy), `expected_errors`, `prepare_heatmap`;
`optimize.exact`: the exact miss-rate reference `exact_miss_optimum` (MILP); `optimize.result`: GoalSetResult;
`optimize.settings`: `Objective` (what is optimised) and `Budget` (how much search: time and/or evaluations,
seed), their defaults and METHODS (no numba); `optimize.budget`: RunningBudget (the search's live count). Knows
heatmaps, nothing about models.

This file imports nothing, so that `optimize.settings` loads without numba (the command line); import a name from
its module (`from dtnt_pipeline.optimize.api import optimize_goal_set`).
"""
