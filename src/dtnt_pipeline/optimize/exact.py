"""The exact optimum of the miss-rate objective over goals restricted to the heatmap points (MILP).

Weighted maximum coverage: binary x_j (point j is a goal), z_i in [0, 1] (point i is hit),
z_i <= sum_{j within the threshold of i} x_j, sum_j x_j = k, maximise sum_i w_i z_i. Solved with
`scipy.optimize.milp` (HiGHS) on a sparse constraint matrix. A continuous optimiser may do better than
this optimum (goals off the points), never a discrete one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, milp

from dtnt_pipeline.optimize.objective import cross_lists


@dataclass(frozen=True, eq=False)
class ExactResult:
    """indices (k,) int64 of the chosen points; hit_rate = covered weight; optimal = proven optimal
    (False when the time limit stopped the solver: hit_rate is then the best found, bound its upper bound);
    elapsed_s wall-clock seconds."""

    indices: np.ndarray
    hit_rate: float
    bound: float
    optimal: bool
    elapsed_s: float


def _constraints(ptr: np.ndarray, idx: np.ndarray, m: int, k: int) -> list[LinearConstraint]:
    """z_i - sum_{j in N(i)} x_j <= 0 (variables [x (m), z (m)]), and sum x = k."""
    rows = np.repeat(np.arange(m), np.diff(ptr))
    cover = sparse.csr_matrix((-np.ones(idx.shape[0]), (rows, idx)), shape=(m, m))
    a = sparse.hstack([cover, sparse.identity(m, format="csr")], format="csr")
    card = sparse.csr_matrix(np.concatenate([np.ones(m), np.zeros(m)])[None, :])
    return [LinearConstraint(a, -np.inf, 0.0), LinearConstraint(card, k, k)]


def exact_miss_optimum(
    points: np.ndarray,
    weights: np.ndarray,
    k: int,
    *,
    miss_threshold_m: float = 2.0,
    time_limit_s: float | None = 60.0,
) -> ExactResult:
    """Best k of the points (M, 2) metres for the weighted hit rate (weights (M,)), by MILP.

    Points with zero weight are pruned as targets (they stay candidates only when they carry weight;
    a zero-weight candidate is never needed: any point covers itself). When k >= M every point is chosen.
    """
    t0 = time.perf_counter()
    pts = np.ascontiguousarray(points, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    keep = np.nonzero(w > 0)[0]
    pts, w = pts[keep], w[keep]
    m = pts.shape[0]
    if k >= m:
        return ExactResult(keep.copy(), float(w.sum()), float(w.sum()), True, time.perf_counter() - t0)
    ptr, idx = cross_lists(pts, pts, float(miss_threshold_m))
    options = {} if time_limit_s is None else {"time_limit": float(time_limit_s)}
    res = milp(
        c=np.concatenate([np.zeros(m), -w]),
        constraints=_constraints(ptr, idx, m, k),
        integrality=np.concatenate([np.ones(m), np.zeros(m)]),
        bounds=Bounds(0.0, 1.0),
        options=options,
    )
    if res.x is None:
        raise RuntimeError(f"milp found no solution: {res.message}")
    chosen = np.argsort(-res.x[:m], kind="stable")[:k]
    hit = _hit_rate(pts, w, chosen, ptr, idx)
    bound = -float(getattr(res, "mip_dual_bound", -hit) or -hit)
    return ExactResult(keep[chosen], hit, max(bound, hit), res.status == 0, time.perf_counter() - t0)


def _hit_rate(pts: np.ndarray, w: np.ndarray, chosen: np.ndarray, ptr: np.ndarray, idx: np.ndarray) -> float:
    """Covered weight of the chosen points, from the coverage lists (the same test as the optimisers)."""
    hit = np.zeros(pts.shape[0], dtype=bool)
    for j in chosen:
        hit[idx[ptr[j] : ptr[j + 1]]] = True
    return float(w[hit].sum())
