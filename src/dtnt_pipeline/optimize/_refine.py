"""Continuous refinement of a goal set, one goal at a time, by exact local pattern search (numba).

For goal s with the others fixed, only the points it can change matter: `other` (M,) is the cost each
point gets from the other goals; a trial position p is worth sum_i w_i min(other_i, f(|p - x_i|)),
f(d) = mr * [d^2 > t2] + (1 - mr) * d. Trial positions are the current one plus each offset (O, 2).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def point_cost(d2: float, t2: float, mr: float) -> float:
    """f of a squared distance d2 (m^2)."""
    c = mr if d2 > t2 else 0.0
    if mr < 1.0:
        c += (1.0 - mr) * math.sqrt(d2)
    return c


@numba.njit(cache=True, nogil=True)
def _other_cost(pos: np.ndarray, s: int, points: np.ndarray, t2: float, mr: float) -> np.ndarray:
    """(M,) cost of each point from the goals other than s."""
    out = np.empty(points.shape[0])
    for i in range(points.shape[0]):
        best = np.inf
        for g in range(pos.shape[0]):
            if g != s:
                dx = pos[g, 0] - points[i, 0]
                dy = pos[g, 1] - points[i, 1]
                best = min(best, dx * dx + dy * dy)
        out[i] = point_cost(best, t2, mr) if best < np.inf else mr + (1.0 - mr) * 1e9
    return out


@numba.njit(cache=True, nogil=True)
def _trial_value(
    px: float,
    py: float,
    points: np.ndarray,
    w: np.ndarray,
    other: np.ndarray,
    cand: np.ndarray,
    n_cand: int,
    t2: float,
    mr: float,
) -> float:
    """Sum over the candidate points of w * min(other, f(distance to (px, py)))."""
    total = 0.0
    for c in range(n_cand):
        i = cand[c]
        dx = px - points[i, 0]
        dy = py - points[i, 1]
        total += w[i] * min(other[i], point_cost(dx * dx + dy * dy, t2, mr))
    return total


@numba.njit(cache=True, nogil=True)
def _candidates(
    pos: np.ndarray,
    s: int,
    points: np.ndarray,
    other: np.ndarray,
    reach2: float,
    mr: float,
    cand: np.ndarray,
) -> int:
    """Points that goal s can improve: all of them for an FDE term, else those within reach (and missed)."""
    n = 0
    for i in range(points.shape[0]):
        dx = pos[s, 0] - points[i, 0]
        dy = pos[s, 1] - points[i, 1]
        if mr < 1.0 or (other[i] > 0.0 and dx * dx + dy * dy <= reach2):
            cand[n] = i
            n += 1
    return n


@numba.njit(cache=True, nogil=True)
def refine_goal(
    pos: np.ndarray,
    s: int,
    points: np.ndarray,
    w: np.ndarray,
    t2: float,
    mr: float,
    offsets: np.ndarray,
) -> tuple[float, int]:
    """Move goal s to the best of its current position + offsets (O, 2); returns (improvement, evals)."""
    other = _other_cost(pos, s, points, t2, mr)
    far = 0.0
    for o in range(offsets.shape[0]):
        far = max(far, offsets[o, 0] ** 2 + offsets[o, 1] ** 2)
    reach = math.sqrt(t2) + math.sqrt(far)
    cand = np.empty(points.shape[0], dtype=np.int64)
    n = _candidates(pos, s, points, other, reach * reach, mr, cand)
    base = _trial_value(pos[s, 0], pos[s, 1], points, w, other, cand, n, t2, mr)
    best_v, best_o = base, -1
    for o in range(offsets.shape[0]):
        v = _trial_value(pos[s, 0] + offsets[o, 0], pos[s, 1] + offsets[o, 1], points, w, other, cand, n, t2, mr)
        if v < best_v - 1e-13:
            best_v, best_o = v, o
    if best_o >= 0:
        pos[s, 0] += offsets[best_o, 0]
        pos[s, 1] += offsets[best_o, 1]
    return base - best_v, offsets.shape[0] + 1


@numba.njit(cache=True, nogil=True)
def refine_pass(
    pos: np.ndarray,
    points: np.ndarray,
    w: np.ndarray,
    t2: float,
    mr: float,
    offsets: np.ndarray,
    max_evals: int,
) -> tuple[int, bool]:
    """One refine_goal over every goal while its O + 1 evaluations stay within max_evals. Returns
    (evaluations, whether one moved)."""
    evals = 0
    moved = False
    for s in range(pos.shape[0]):
        if evals + offsets.shape[0] + 1 > max_evals:
            break
        gain, e = refine_goal(pos, s, points, w, t2, mr, offsets)
        evals += e
        moved = moved or gain > 0.0
    return evals, moved
