"""Continuous k-median (the minFDE objective) by Lloyd iterations with Weiszfeld steps (numba).

Assign every point to its nearest goal, then move each goal towards the weighted geometric median of
its points (Weiszfeld with the Vardi-Zhang correction when a goal sits on a point). Both steps never
increase sum_i w_i min_g |y_g - x_i|, so the iteration converges to a local minimum.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from dtnt_pipeline.optimize import _rng
from dtnt_pipeline.optimize._arrays import copy_2d

_ON_POINT = 1e-12


@numba.njit(cache=True, nogil=True)
def assign(pos: np.ndarray, points: np.ndarray, w: np.ndarray, lab: np.ndarray, dist: np.ndarray) -> float:
    """Nearest goal lab (M,) and its distance dist (M,) metres for each point; returns E[minFDE]."""
    total = 0.0
    for i in range(points.shape[0]):
        best = np.inf
        arg = 0
        for g in range(pos.shape[0]):
            dx = pos[g, 0] - points[i, 0]
            dy = pos[g, 1] - points[i, 1]
            d2 = dx * dx + dy * dy
            if d2 < best:
                best = d2
                arg = g
        lab[i] = arg
        dist[i] = math.sqrt(best)
        total += w[i] * dist[i]
    return total


@numba.njit(cache=True, nogil=True)
def weiszfeld_step(pos: np.ndarray, points: np.ndarray, w: np.ndarray, lab: np.ndarray) -> None:
    """One Weiszfeld step of every goal on its assigned points, in place (pos (k, 2) metres)."""
    k = pos.shape[0]
    acc = np.zeros((k, 6))  # num_x, num_y, den, eta, r_x, r_y
    for i in range(points.shape[0]):
        g = lab[i]
        dx = points[i, 0] - pos[g, 0]
        dy = points[i, 1] - pos[g, 1]
        d = math.sqrt(dx * dx + dy * dy)
        if d < _ON_POINT:
            acc[g, 3] += w[i]
            continue
        q = w[i] / d
        acc[g, 0] += q * points[i, 0]
        acc[g, 1] += q * points[i, 1]
        acc[g, 2] += q
        acc[g, 4] += q * dx
        acc[g, 5] += q * dy
    for g in range(k):
        _move(pos, g, acc[g])


@numba.njit(cache=True, nogil=True)
def _move(pos: np.ndarray, g: int, a: np.ndarray) -> None:
    """Weiszfeld / Vardi-Zhang update of goal g from its accumulators a (6,)."""
    if a[2] <= 0.0:
        return
    tx = a[0] / a[2]
    ty = a[1] / a[2]
    if a[3] <= 0.0:
        pos[g, 0] = tx
        pos[g, 1] = ty
        return
    r = math.sqrt(a[4] * a[4] + a[5] * a[5])
    if r <= a[3]:
        return
    lam = a[3] / r
    pos[g, 0] = (1.0 - lam) * tx + lam * pos[g, 0]
    pos[g, 1] = (1.0 - lam) * ty + lam * pos[g, 1]


@numba.njit(cache=True, nogil=True)
def lloyd(
    pos: np.ndarray,
    points: np.ndarray,
    w: np.ndarray,
    lab: np.ndarray,
    dist: np.ndarray,
    max_iters: int,
    rel_tol: float,
    max_evals: int,
) -> tuple[float, int]:
    """Lloyd-Weiszfeld from pos (k, 2) until the relative gain drops below rel_tol or the next step (up to
    two assignments) would go past max_evals (>= 1).

    Leaves lab/dist matching the returned pos. Returns (E[minFDE] metres, evaluations = assignments).
    """
    cost = assign(pos, points, w, lab, dist)
    evals = 1
    for _ in range(max_iters):
        if evals + 2 > max_evals:
            break
        old = pos.copy()
        weiszfeld_step(pos, points, w, lab)
        new = assign(pos, points, w, lab, dist)
        evals += 1
        if new > cost:
            copy_2d(pos, old)
            assign(pos, points, w, lab, dist)
            evals += 1
            break
        done = cost - new <= rel_tol * cost
        cost = new
        if done:
            break
    return cost, evals


@numba.njit(cache=True, nogil=True)
def d_sample(w: np.ndarray, dist: np.ndarray, state: np.ndarray) -> int:
    """A point index drawn with probability proportional to w * dist (uniform in w when all dist are 0)."""
    total = 0.0
    for i in range(w.shape[0]):
        total += w[i] * dist[i]
    if total <= 0.0:
        return _rng.randint(state, w.shape[0])
    u = _rng.uniform(state) * total
    for i in range(w.shape[0]):
        u -= w[i] * dist[i]
        if u < 0.0:
            return i
    return w.shape[0] - 1


@numba.njit(cache=True, nogil=True)
def seed_plus_plus(
    pos: np.ndarray,
    points: np.ndarray,
    w: np.ndarray,
    state: np.ndarray,
) -> int:
    """k-median++ seeding into pos (k, 2): first goal in proportion to w, then to w * distance."""
    m = points.shape[0]
    dist = np.full(m, 1.0)
    for g in range(pos.shape[0]):
        i = d_sample(w, dist, state)
        pos[g, 0] = points[i, 0]
        pos[g, 1] = points[i, 1]
        for j in range(m):
            dx = points[j, 0] - pos[g, 0]
            dy = points[j, 1] - pos[g, 1]
            dist[j] = math.sqrt(dx * dx + dy * dy) if g == 0 else min(dist[j], math.sqrt(dx * dx + dy * dy))
    return pos.shape[0]


@numba.njit(cache=True, nogil=True)
def _relocate(
    pos: np.ndarray,
    points: np.ndarray,
    w: np.ndarray,
    lab: np.ndarray,
    dist: np.ndarray,
    state: np.ndarray,
) -> None:
    """Move one random goal to a point drawn in proportion to w * distance to the other goals."""
    s = _rng.randint(state, pos.shape[0])
    other = np.empty(points.shape[0])
    for i in range(points.shape[0]):
        best = np.inf
        for g in range(pos.shape[0]):
            if g != s:
                dx = pos[g, 0] - points[i, 0]
                dy = pos[g, 1] - points[i, 1]
                best = min(best, dx * dx + dy * dy)
        other[i] = math.sqrt(best) if best < np.inf else 1.0
    i = d_sample(w, other, state)
    pos[s, 0] = points[i, 0]
    pos[s, 1] = points[i, 1]


@numba.njit(cache=True, nogil=True)
def median_ils(
    pos: np.ndarray,
    points: np.ndarray,
    w: np.ndarray,
    state: np.ndarray,
    n_iters: int,
    max_iters: int,
    rel_tol: float,
    max_evals: int,
) -> tuple[float, int]:
    """`n_iters` relocations + Lloyd from pos (a Lloyd fixed point), keeping improvements, in place.

    Never spends more than max_evals (none at all below 1: pos is left as it is). Returns (E[minFDE] metres of
    pos, or inf when not evaluated, evaluations).
    """
    if max_evals < 1:
        return np.inf, 0
    m = points.shape[0]
    lab = np.empty(m, dtype=np.int64)
    dist = np.empty(m)
    cost, evals = lloyd(pos, points, w, lab, dist, max_iters, rel_tol, max_evals)
    for _ in range(n_iters):
        if evals + 2 > max_evals:
            break
        trial = pos.copy()
        _relocate(trial, points, w, lab, dist, state)
        evals += 1
        c, e = lloyd(trial, points, w, lab, dist, max_iters, rel_tol, max_evals - evals)
        evals += e
        if c < cost:
            cost = c
            copy_2d(pos, trial)
    return cost, evals
