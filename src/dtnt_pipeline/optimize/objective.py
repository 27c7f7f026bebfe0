"""Heatmap preparation and the expected-error objective (numpy for many sets, numba for the inner loops).

Conventions used by every optimiser in this package:

- A heatmap is `goals` (N, 2) float metres (cell centres of a lattice with spacing `cell_size_m`) and
  `probs` (N,) non-negative. The probabilities are first normalised to sum to 1. The cut-off (`kept_cells`)
  is a density: the paper's `min_prob` (1e-3) is for 1 m cells, so a cell of side `cell_size_m` is dropped
  below `min_prob * cell_size_m**2`; and the most probable cells are always kept until they hold KEEP_MASS
  (99%) of the probability, so a diffuse heatmap (every cell below the cut-off, as after one epoch) keeps its
  spread instead of collapsing to its top cell. Each kept cell is split into `subdivide` x `subdivide`
  sub-goals at the centres of its sub-cells, each with an equal share.
- The optimisers search over the kept sub-goals with weights renormalised to sum to 1. The figures reported
  for a set (`PreparedHeatmap.report`, used by every `GoalSetResult`) are over the whole heatmap: the dropped
  mass (`1 - kept_mass`) counts as missed in the expected miss rate, and its expected minFDE is computed
  exactly over the dropped cells' sub-goals.
- A goal set misses a point when its minimum distance is strictly above `miss_threshold_m`
  (squared distances compared, `dx * dx + dy * dy > t * t`, the same formula everywhere, so the exact
  reference, the optimisers and this module agree on points exactly at the threshold).
- Expected cost = mr_weight * E[miss] + (1 - mr_weight) * E[minFDE in metres].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from dtnt_pipeline.optimize.settings import DEFAULT_OBJECTIVE, Objective, cell_cutoff

_CHUNK_ELEMENTS = 1 << 22


def validate_heatmap(goals: np.ndarray, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Check a heatmap and return it as float64 arrays ((N, 2) metres, (N,)); ValueError when invalid."""
    goals_arr = np.asarray(goals, dtype=np.float64)
    probs_arr = np.asarray(probs, dtype=np.float64)
    if goals_arr.ndim != 2 or goals_arr.shape[1] != 2:
        raise ValueError(f"goals must have shape (N, 2), got {goals_arr.shape}")
    if probs_arr.shape != (goals_arr.shape[0],):
        raise ValueError(f"probs must have shape ({goals_arr.shape[0]},) to match goals, got {probs_arr.shape}")
    if goals_arr.shape[0] == 0:
        raise ValueError("the heatmap is empty (N = 0 goals)")
    if not np.all(np.isfinite(goals_arr)):
        raise ValueError("goals contain NaN or infinite coordinates")
    if not np.all(np.isfinite(probs_arr)):
        raise ValueError("probs contain NaN or infinite values")
    if np.any(probs_arr < 0):
        raise ValueError(f"probs must be non-negative, minimum is {probs_arr.min():g}")
    if not probs_arr.sum() > 0:
        raise ValueError("probs sum to zero")
    return goals_arr, probs_arr


def validate_objective(k: int, miss_threshold_m: float, mr_weight: float) -> None:
    """ValueError unless k >= 1, miss_threshold_m > 0 and 0 <= mr_weight <= 1."""
    if int(k) != k or k < 1:
        raise ValueError(f"k must be a positive integer, got {k!r}")
    if not (math.isfinite(miss_threshold_m) and miss_threshold_m > 0):
        raise ValueError(f"miss_threshold_m must be a positive number, got {miss_threshold_m!r}")
    if not (math.isfinite(mr_weight) and 0.0 <= mr_weight <= 1.0):
        raise ValueError(f"mr_weight must lie in [0, 1], got {mr_weight!r}")


def _sub_offsets(subdivide: int, cell_size_m: float) -> np.ndarray:
    """(subdivide**2, 2) offsets of the sub-cell centres from the cell centre, metres."""
    steps = ((np.arange(subdivide) + 0.5) / subdivide - 0.5) * cell_size_m
    ox, oy = np.meshgrid(steps, steps, indexing="ij")
    return np.stack([ox.ravel(), oy.ravel()], axis=1)


KEEP_MASS = 0.99  # the most probable cells always kept until they hold this share of the probability


def kept_cells(norm: np.ndarray, min_prob: float, cell_size_m: float, keep_mass: float = KEEP_MASS) -> np.ndarray:
    """(N,) bool cells kept of a normalised heatmap (N,) summing to 1: those at or above `cell_cutoff`, and the
    most probable ones (ties by index) until at least `keep_mass` of the probability is kept (at least one)."""
    keep = norm >= cell_cutoff(min_prob, cell_size_m)
    order = np.argsort(-norm, kind="stable")
    needed = int(np.searchsorted(np.cumsum(norm[order]), keep_mass * float(norm.sum()))) + 1
    keep[order[: min(needed, len(norm))]] = True
    return keep


@dataclass(frozen=True)
class PreparedHeatmap:
    """A heatmap as the optimisers see it and what they do not.

    points (M, 2) float64 metres and weights (M,) float64 summing to 1: the kept cells' sub-goals, renormalised;
    kept_mass: the share of the probability in the kept cells, in (0, 1]; dropped_points (D, 2) metres and
    dropped_weights (D,) (summing to 1 - kept_mass): the dropped cells' sub-goals, unnormalised.
    """

    points: np.ndarray
    weights: np.ndarray
    kept_mass: float
    dropped_points: np.ndarray
    dropped_weights: np.ndarray

    def report(self, goals: np.ndarray, t2: float) -> tuple[float, float]:
        """(expected miss rate, expected minFDE metres) of goals (k, 2) over the whole heatmap: the kept part
        exactly (sequential sums), the dropped mass counted as missed and its minFDE computed exactly."""
        miss, fde = set_errors(goals, self.points, self.weights, t2)
        dropped = 1.0 - self.kept_mass
        if len(self.dropped_points) == 0:
            return dropped + self.kept_mass * miss, self.kept_mass * fde
        d2 = min_sq_dist(goals[None], self.dropped_points)[0]
        dropped_fde = float(np.sqrt(d2) @ self.dropped_weights)
        return dropped + self.kept_mass * miss, self.kept_mass * fde + dropped_fde

    def report_many(self, goal_sets: np.ndarray, miss_threshold_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(S,) expected miss rates and (S,) minFDEs (metres) of goal sets (S, k, 2) over the whole heatmap, as
        `report` (numpy, chunked: `expected_errors`)."""
        miss, fde = expected_errors(goal_sets, self.points, self.weights, miss_threshold_m=miss_threshold_m)
        dropped = 1.0 - self.kept_mass
        extra = np.zeros(len(miss))
        if len(self.dropped_points):
            sets = np.asarray(goal_sets, dtype=np.float64)
            extra = np.sqrt(min_sq_dist(sets, self.dropped_points)) @ self.dropped_weights
        return dropped + self.kept_mass * miss, self.kept_mass * fde + extra


def prepare(
    goals: np.ndarray,
    probs: np.ndarray,
    *,
    min_prob: float = DEFAULT_OBJECTIVE.min_prob,
    subdivide: int = DEFAULT_OBJECTIVE.subdivide,
    cell_size_m: float = DEFAULT_OBJECTIVE.cell_size_m,
    keep_mass: float = KEEP_MASS,
) -> PreparedHeatmap:
    """The `PreparedHeatmap` of goals (N, 2) metres (cell centres) and probs (N,) >= 0 (normalised here): the
    cells `kept_cells` keeps, subdivided. ValueError on invalid input."""
    goals_arr, probs_arr = validate_heatmap(goals, probs)
    if int(subdivide) != subdivide or subdivide < 1:
        raise ValueError(f"subdivide must be a positive integer, got {subdivide!r}")
    if not (math.isfinite(cell_size_m) and cell_size_m > 0):
        raise ValueError(f"cell_size_m must be positive, got {cell_size_m!r}")
    if not (math.isfinite(min_prob) and min_prob >= 0):
        raise ValueError(f"min_prob must be a non-negative number, got {min_prob!r}")
    norm = probs_arr / probs_arr.sum()
    keep = kept_cells(norm, min_prob, cell_size_m, keep_mass)
    offsets = _sub_offsets(int(subdivide), float(cell_size_m))

    def split(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        points = (goals_arr[cells][:, None, :] + offsets[None, :, :]).reshape(-1, 2)
        return points, np.repeat(norm[cells] / offsets.shape[0], offsets.shape[0])

    points, weights = split(keep)
    dropped_points, dropped_weights = split(~keep)
    kept_mass = min(1.0, float(norm[keep].sum()))
    return PreparedHeatmap(points, weights / weights.sum(), kept_mass, dropped_points, dropped_weights)


def prepare_for(goals: np.ndarray, probs: np.ndarray, objective: Objective) -> PreparedHeatmap:
    """The `PreparedHeatmap` of goals (N, 2) metres and probs (N,) under `objective`'s cut-off, sub-goal split
    and cell size."""
    return prepare(goals, probs, min_prob=objective.min_prob, subdivide=objective.subdivide,
                   cell_size_m=objective.cell_size_m)  # fmt: skip


def prepare_heatmap(
    goals: np.ndarray,
    probs: np.ndarray,
    *,
    min_prob: float = DEFAULT_OBJECTIVE.min_prob,
    subdivide: int = DEFAULT_OBJECTIVE.subdivide,
    cell_size_m: float = DEFAULT_OBJECTIVE.cell_size_m,
) -> tuple[np.ndarray, np.ndarray]:
    """Kept, subdivided heatmap points and their weights (`prepare`'s points and weights).

    goals: (N, 2) metres, cell centres; probs: (N,) non-negative (normalised here to sum to 1).
    Returns points (M, 2) float64 metres, M = (#cells `kept_cells` keeps) * subdivide**2, and weights (M,)
    float64 summing to 1. ValueError on invalid input.
    """
    prepared = prepare(goals, probs, min_prob=min_prob, subdivide=subdivide, cell_size_m=cell_size_m)
    return prepared.points, prepared.weights


def cell_centres(points: np.ndarray, subdivide: int) -> np.ndarray:
    """(M / subdivide**2, 2) metres: the centres of the kept cells of `prepare_heatmap` points (M, 2)."""
    return points.reshape(-1, subdivide * subdivide, 2).mean(axis=1)


def _check_points(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """points (M, 2) and weights (M,) as contiguous float64; ValueError on a shape mismatch."""
    pts = np.ascontiguousarray(points, dtype=np.float64)
    wts = np.ascontiguousarray(weights, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or wts.shape != (pts.shape[0],):
        raise ValueError(f"points must be (M, 2) and weights (M,), got {pts.shape} and {wts.shape}")
    return pts, wts


def min_sq_dist(goal_sets: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Squared minimum distance from each point to each set: (S, k, 2), (M, 2) metres -> (S, M) m^2."""
    best = np.full((goal_sets.shape[0], points.shape[0]), np.inf)
    for g in range(goal_sets.shape[1]):
        dx = goal_sets[:, g, 0, None] - points[None, :, 0]
        dy = goal_sets[:, g, 1, None] - points[None, :, 1]
        np.minimum(best, dx * dx + dy * dy, out=best)
    return best


def expected_errors(
    goal_sets: np.ndarray, points: np.ndarray, weights: np.ndarray, *, miss_threshold_m: float = 2.0
) -> tuple[np.ndarray, np.ndarray]:
    """Expected miss rate (S,) and expected minFDE (S,) metres of goal sets (S, k, 2) metres.

    points: (M, 2) metres; weights: (M,) (used as given, normally summing to 1). Numpy, chunked over S.
    """
    sets = np.asarray(goal_sets, dtype=np.float64)
    if sets.ndim != 3 or sets.shape[2] != 2:
        raise ValueError(f"goal_sets must have shape (S, k, 2), got {sets.shape}")
    pts, wts = _check_points(points, weights)
    t2 = float(miss_threshold_m) ** 2
    miss = np.empty(sets.shape[0])
    fde = np.empty(sets.shape[0])
    step = max(1, _CHUNK_ELEMENTS // max(1, sets.shape[1] * pts.shape[0]))
    for lo in range(0, sets.shape[0], step):
        d2 = min_sq_dist(sets[lo : lo + step], pts)
        miss[lo : lo + step] = (d2 > t2) @ wts
        fde[lo : lo + step] = np.sqrt(d2) @ wts
    return miss, fde


def expected_cost(
    goal_sets: np.ndarray,
    points: np.ndarray,
    weights: np.ndarray,
    *,
    miss_threshold_m: float = 2.0,
    mr_weight: float = 1.0,
) -> np.ndarray:
    """Expected cost (S,) of goal sets (S, k, 2) metres over points (M, 2) metres with weights (M,).

    cost = mr_weight * E[min distance > miss_threshold_m] + (1 - mr_weight) * E[min distance in metres].
    """
    miss, fde = expected_errors(goal_sets, points, weights, miss_threshold_m=miss_threshold_m)
    return mr_weight * miss + (1.0 - mr_weight) * fde


@numba.njit(cache=True, nogil=True)
def set_cost(goals: np.ndarray, points: np.ndarray, weights: np.ndarray, t2: float, mr: float) -> float:
    """Expected cost of one set: goals (k, 2), points (M, 2) metres, weights (M,); t2 = threshold^2."""
    total = 0.0
    for i in range(points.shape[0]):
        px = points[i, 0]
        py = points[i, 1]
        best = np.inf
        for g in range(goals.shape[0]):
            dx = goals[g, 0] - px
            dy = goals[g, 1] - py
            d2 = dx * dx + dy * dy
            best = min(best, d2)
        c = mr if best > t2 else 0.0
        if mr < 1.0:
            c += (1.0 - mr) * math.sqrt(best)
        total += weights[i] * c
    return total


@numba.njit(cache=True, nogil=True)
def set_errors(goals: np.ndarray, points: np.ndarray, weights: np.ndarray, t2: float) -> tuple[float, float]:
    """(E[miss], E[minFDE] metres) of one set goals (k, 2) metres; sequential sums, reproducible anywhere."""
    miss = 0.0
    fde = 0.0
    for i in range(points.shape[0]):
        best = np.inf
        for g in range(goals.shape[0]):
            dx = goals[g, 0] - points[i, 0]
            dy = goals[g, 1] - points[i, 1]
            best = min(best, dx * dx + dy * dy)
        if best > t2:
            miss += weights[i]
        fde += weights[i] * math.sqrt(best)
    return miss, fde


@numba.njit(cache=True, nogil=True)
def _fill_pairs(
    cands: np.ndarray,
    points: np.ndarray,
    order: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    r2: float,
) -> tuple[np.ndarray, np.ndarray]:
    """CSR of the points order[lo[c, m]:hi[c, m]] (m < 3) within sqrt(r2) of each candidate c."""
    bound = 0
    for c in range(lo.shape[0]):
        for m in range(3):
            bound += hi[c, m] - lo[c, m]
    ptr = np.empty(cands.shape[0] + 1, dtype=np.int64)
    out = np.empty(bound, dtype=np.int64)
    n = 0
    for c in range(cands.shape[0]):
        ptr[c] = n
        for m in range(3):
            for s in range(lo[c, m], hi[c, m]):
                j = order[s]
                dx = cands[c, 0] - points[j, 0]
                dy = cands[c, 1] - points[j, 1]
                if dx * dx + dy * dy <= r2:
                    out[n] = j
                    n += 1
    ptr[cands.shape[0]] = n
    return ptr, out[:n]


def cross_lists(cands: np.ndarray, points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists of the points within `radius` (inclusive) of each candidate: ptr (C + 1,), idx int64.

    cands: (C, 2) metres, points: (M, 2) metres. Grid hashing of the points in cells of `radius`:
    each candidate scans the 3 x 3 cells around its own.
    """
    cands = np.ascontiguousarray(cands, dtype=np.float64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    cell = max(float(radius), 1e-9)
    origin = np.minimum(points.min(axis=0), cands.min(axis=0))
    ny = int((max(points[:, 1].max(), cands[:, 1].max()) - origin[1]) / cell) + 3
    pc = ((points - origin) / cell).astype(np.int64) + 1
    keys = pc[:, 0] * ny + pc[:, 1]
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    cc = ((cands - origin) / cell).astype(np.int64) + 1
    base = (cc[:, 0] * ny + cc[:, 1])[:, None] + np.array([-ny, 0, ny])[None, :]
    lo = np.searchsorted(sorted_keys, base - 1, side="left")
    hi = np.searchsorted(sorted_keys, base + 1, side="right")
    return _fill_pairs(cands, points, order, lo, hi, float(radius) ** 2)


def transpose_lists(ptr: np.ndarray, idx: np.ndarray, n_cols: int) -> tuple[np.ndarray, np.ndarray]:
    """The transpose of CSR lists (rows -> columns) as CSR lists over the n_cols columns (numpy)."""
    rows = np.repeat(np.arange(ptr.shape[0] - 1, dtype=np.int64), np.diff(ptr))
    order = np.argsort(idx, kind="stable")
    tptr = np.zeros(n_cols + 1, dtype=np.int64)
    np.cumsum(np.bincount(idx, minlength=n_cols), out=tptr[1:])
    return tptr, np.ascontiguousarray(rows[order])
