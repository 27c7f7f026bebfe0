"""Refining a given goal set (the online set predictor's) with the default optimiser's local moves, on a small
deterministic budget: the `refined` head choice of `dtnt predict` (issue 16).

Miss rate (mr_weight = 1): each start goal snapped to its nearest kept cell centre (distinct cells, in order), the
default optimiser's best-improvement swap local search over the cells (exact incremental gains, run until no swap
helps or the next pass would go past the budget), then its exact grid refinement (each goal in turn to the best of
its position + a 1/12 m grid within 0.5 m, then a 1/48 m grid within 1/12 m) while the evaluation budget lasts.
Other weights: the compass search of the mixed objective from the start. No randomness: the result depends only on
the inputs and the budget.
"""

from __future__ import annotations

import numpy as np

from dtnt_pipeline.optimize import _coverage as cov
from dtnt_pipeline.optimize.budget import RunningBudget
from dtnt_pipeline.optimize.default import COMPASS, MR_GRIDS, CoverageLists, refine_goals, start_counts


def snap(start: np.ndarray, cands: np.ndarray) -> np.ndarray:
    """(k,) int64: for each start goal (k, 2) in order, the nearest candidate (C, 2) not taken by an earlier
    one (lower index on ties). Needs k <= C."""
    d2 = ((start[:, None, :] - cands[None, :, :]) ** 2).sum(axis=2)
    sel = np.empty(start.shape[0], dtype=np.int64)
    for g in range(start.shape[0]):
        j = int(np.argmin(d2[g]))
        sel[g] = j
        d2[:, j] = np.inf
    return sel


def seeded_goals(
    start: np.ndarray, points: np.ndarray, weights: np.ndarray, *, t2: float, mr: float, budget: RunningBudget,
    cells: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Goals (k, 2) metres refined from start (k, 2) under the prepared heatmap points (M, 2) / weights (M,);
    cells (C, 2) the kept cell centres (the swap candidates). Needs k < M."""
    k = start.shape[0]
    if mr < 1.0:
        pos = np.ascontiguousarray(start, dtype=np.float64).copy()
        refine_goals(pos, points, weights, COMPASS, t2=t2, mr=mr, budget=budget)
        return pos
    cands = points if cells.shape[0] <= k else cells
    lists = CoverageLists.build(cands, points, float(np.sqrt(t2)))
    sel = snap(np.asarray(start, dtype=np.float64), lists.cands)
    wq = cov.quantise(weights)
    cnt, gain = start_counts(lists, wq, sel)
    extra, touched = np.zeros(cands.shape[0], dtype=np.int64), np.empty(cands.shape[0], dtype=np.int64)
    left = budget.evals_left()
    budget.spend(cov.local_search(sel, *lists.args(), wq, cnt, gain, extra, touched, 1 << 62 if left is None else left))
    pos = lists.cands[sel].copy()
    refine_goals(pos, points, weights, MR_GRIDS, t2=t2, mr=1.0, budget=budget)
    return pos
