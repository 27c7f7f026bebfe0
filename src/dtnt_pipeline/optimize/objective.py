"""Heatmap preparation and the expected-error objective (numpy for many sets, numba for the inner loops).

Conventions used by every optimiser in this package:

- A heatmap is `goals` (N, 2) float metres (cell centres of a lattice with spacing `cell_size_m`) and
  `probs` (N,) non-negative. The probabilities are first normalised to sum to 1; cells with normalised
  probability below `min_prob` are dropped (the most probable cell is always kept); each kept cell is split
  into `subdivide` x `subdivide` sub-goals at the centres of its sub-cells, each with an equal share.
- The weights of the kept sub-goals are renormalised to sum to 1: every expectation reported here is over
  the kept mass, renormalised (the dropped tail, at most N * min_prob, is ignored, as in the paper).
- A goal set misses a point when its minimum distance is strictly above `miss_threshold_m`
  (squared distances compared, `dx * dx + dy * dy > t * t`, the same formula everywhere, so the exact
  reference, the optimisers and this module agree on points exactly at the threshold).
- Expected cost = mr_weight * E[miss] + (1 - mr_weight) * E[minFDE in metres].
"""

from __future__ import annotations

import math

import numba
import numpy as np

_CHUNK_ELEMENTS = 1 << 22


def validate_heatmap(goals: np.ndarray, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Check a heatmap and return it as float64 arrays ((N, 2) metres, (N,)); ValueError when invalid."""
    goals_arr = np.asarray(goals, dtype=np.float64)
    probs_arr = np.asarray(probs, dtype=np.float64)
    if goals_arr.ndim != 2 or goals_arr.shape[1] != 2:
        raise ValueError(f"goals must have shape (N, 2), got {goals_arr.shape}")
    if probs_arr.shape != (goals_arr.shape[0],):
        raise ValueError(
            f"probs must have shape ({goals_arr.shape[0]},) to match goals, got {probs_arr.shape}"
        )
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


def prepare_heatmap(
    goals: np.ndarray,
    probs: np.ndarray,
    *,
    min_prob: float = 1e-3,
    subdivide: int = 3,
    cell_size_m: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Kept, subdivided heatmap points and their weights.

    goals: (N, 2) metres, cell centres; probs: (N,) non-negative (normalised here to sum to 1).
    Returns points (M, 2) float64 metres, M = (#cells with prob >= min_prob, at least 1) * subdivide**2,
    and weights (M,) float64 summing to 1. ValueError on invalid input.
    """
    goals_arr, probs_arr = validate_heatmap(goals, probs)
    if int(subdivide) != subdivide or subdivide < 1:
        raise ValueError(f"subdivide must be a positive integer, got {subdivide!r}")
    if not (math.isfinite(cell_size_m) and cell_size_m > 0):
        raise ValueError(f"cell_size_m must be positive, got {cell_size_m!r}")
    if not (math.isfinite(min_prob) and min_prob >= 0):
        raise ValueError(f"min_prob must be a non-negative number, got {min_prob!r}")
    norm = probs_arr / probs_arr.sum()
    keep = norm >= min_prob
    keep[int(np.argmax(norm))] = True
    offsets = _sub_offsets(int(subdivide), float(cell_size_m))
    points = (goals_arr[keep][:, None, :] + offsets[None, :, :]).reshape(-1, 2)
    weights = np.repeat(norm[keep], offsets.shape[0])
    return points, weights / weights.sum()


def cell_centres(points: np.ndarray, subdivide: int) -> np.ndarray:
    """(M / subdivide**2, 2) metres: the centres of the kept cells of `prepare_heatmap` points (M, 2)."""
    return points.reshape(-1, subdivide * subdivide, 2).mean(axis=1)


def _check_points(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
def _grid_keys(points: np.ndarray, cell: float) -> tuple[np.ndarray, int]:
    xmin = points[:, 0].min()
    ymin = points[:, 1].min()
    ny = int((points[:, 1].max() - ymin) / cell) + 3
    keys = np.empty(points.shape[0], dtype=np.int64)
    for i in range(points.shape[0]):
        cx = int((points[i, 0] - xmin) / cell) + 1
        cy = int((points[i, 1] - ymin) / cell) + 1
        keys[i] = cx * ny + cy
    return keys, ny


@numba.njit(cache=True, nogil=True)
def _cell_ranges(sorted_keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique keys (C,) and their start offsets (C + 1,) in the sorted order."""
    n = sorted_keys.shape[0]
    starts = np.empty(n + 1, dtype=np.int64)
    ukeys = np.empty(n, dtype=np.int64)
    c = 0
    for s in range(n):
        if s == 0 or sorted_keys[s] != sorted_keys[s - 1]:
            ukeys[c] = sorted_keys[s]
            starts[c] = s
            c += 1
    starts[c] = n
    return ukeys[:c], starts[: c + 1]


@numba.njit(cache=True, nogil=True)
def _neighbour_cells(ukeys: np.ndarray, ny: int) -> np.ndarray:
    """(C, 9) index of each neighbouring cell among the unique keys (-1 when empty)."""
    nb = np.full((ukeys.shape[0], 9), -1, dtype=np.int64)
    for c in range(ukeys.shape[0]):
        m = 0
        for dcx in range(-1, 2):
            for dcy in range(-1, 2):
                key = ukeys[c] + dcx * ny + dcy
                pos = np.searchsorted(ukeys, key)
                if pos < ukeys.shape[0] and ukeys[pos] == key:
                    nb[c, m] = pos
                m += 1
    return nb


@numba.njit(cache=True, nogil=True)
def _sorted_pairs(sp: np.ndarray, starts: np.ndarray, nb: np.ndarray, r2: float):  # type: ignore[no-untyped-def]
    """CSR over the sorted points: rows in sorted order, columns sorted positions."""
    bound = 0
    for c in range(nb.shape[0]):
        size = starts[c + 1] - starts[c]
        for m in range(9):
            if nb[c, m] >= 0:
                bound += size * (starts[nb[c, m] + 1] - starts[nb[c, m]])
    ptr = np.empty(sp.shape[0] + 1, dtype=np.int64)
    idx = np.empty(bound, dtype=np.int64)
    n = 0
    for c in range(nb.shape[0]):
        for i in range(starts[c], starts[c + 1]):
            ptr[i] = n
            for m in range(9):
                b = nb[c, m]
                if b < 0:
                    continue
                for j in range(starts[b], starts[b + 1]):
                    dx = sp[j, 0] - sp[i, 0]
                    dy = sp[j, 1] - sp[i, 1]
                    if dx * dx + dy * dy <= r2:
                        idx[n] = j
                        n += 1
    ptr[sp.shape[0]] = n
    return ptr, idx[:n]


@numba.njit(cache=True, nogil=True)
def _unsort(order: np.ndarray, ptr_s: np.ndarray, idx_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m = order.shape[0]
    ptr = np.empty(m + 1, dtype=np.int64)
    rank = np.empty(m, dtype=np.int64)
    for s in range(m):
        rank[order[s]] = s
    ptr[0] = 0
    for i in range(m):
        s = rank[i]
        ptr[i + 1] = ptr[i] + ptr_s[s + 1] - ptr_s[s]
    idx = np.empty(idx_s.shape[0], dtype=np.int64)
    for i in range(m):
        s = rank[i]
        base = ptr_s[s]
        for q in range(ptr[i + 1] - ptr[i]):
            idx[ptr[i] + q] = order[idx_s[base + q]]
    return ptr, idx


@numba.njit(cache=True, nogil=True)
def coverage_lists(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists of the points within `radius` (inclusive) of each point: ptr (M + 1,), idx (nnz,) int64.

    points: (M, 2) metres. Symmetric; each point lists itself. Grid hashing, O(M * neighbours).
    """
    keys, ny = _grid_keys(points, max(radius, 1e-9))
    order = np.argsort(keys, kind="mergesort")
    sp = points[order]
    ukeys, starts = _cell_ranges(keys[order])
    nb = _neighbour_cells(ukeys, ny)
    ptr_s, idx_s = _sorted_pairs(sp, starts, nb, radius * radius)
    return _unsort(order, ptr_s, idx_s)


@numba.njit(cache=True, nogil=True)
def cross_lists(cands: np.ndarray, points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists of the points within `radius` (inclusive) of each candidate: ptr (C + 1,), idx int64.

    cands: (C, 2) metres, points: (M, 2) metres. Grid hashing of the points.
    """
    cell = max(radius, 1e-9)
    xmin = min(points[:, 0].min(), cands[:, 0].min())
    ymin = min(points[:, 1].min(), cands[:, 1].min())
    ny = int((max(points[:, 1].max(), cands[:, 1].max()) - ymin) / cell) + 3
    keys = np.empty(points.shape[0], dtype=np.int64)
    for i in range(points.shape[0]):
        keys[i] = (int((points[i, 0] - xmin) / cell) + 1) * ny + int((points[i, 1] - ymin) / cell) + 1
    order = np.argsort(keys, kind="mergesort")
    sk = keys[order]
    r2 = radius * radius
    ptr = np.empty(cands.shape[0] + 1, dtype=np.int64)
    out = np.empty(16, dtype=np.int64)
    n = 0
    for c in range(cands.shape[0]):
        ptr[c] = n
        base = (int((cands[c, 0] - xmin) / cell) + 1) * ny + int((cands[c, 1] - ymin) / cell) + 1
        for dcx in range(-1, 2):
            lo = np.searchsorted(sk, base + dcx * ny - 1)
            hi = np.searchsorted(sk, base + dcx * ny + 2)
            for s in range(lo, hi):
                j = order[s]
                dx = cands[c, 0] - points[j, 0]
                dy = cands[c, 1] - points[j, 1]
                if dx * dx + dy * dy <= r2:
                    if n == out.shape[0]:
                        out = np.concatenate((out, np.empty(n, dtype=np.int64)))
                    out[n] = j
                    n += 1
    ptr[cands.shape[0]] = n
    return ptr, out[:n]


@numba.njit(cache=True, nogil=True)
def transpose_lists(ptr: np.ndarray, idx: np.ndarray, n_cols: int) -> tuple[np.ndarray, np.ndarray]:
    """The transpose of CSR lists (rows -> columns) as CSR lists over the n_cols columns."""
    counts = np.zeros(n_cols + 1, dtype=np.int64)
    for q in range(idx.shape[0]):
        counts[idx[q] + 1] += 1
    tptr = np.cumsum(counts)
    fill = tptr[:-1].copy()
    tidx = np.empty(idx.shape[0], dtype=np.int64)
    for r in range(ptr.shape[0] - 1):
        for q in range(ptr[r], ptr[r + 1]):
            c = idx[q]
            tidx[fill[c]] = r
            fill[c] += 1
    return tptr, tidx
