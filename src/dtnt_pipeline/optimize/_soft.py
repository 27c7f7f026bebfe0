"""Continuous miss-rate refinement by annealed soft coverage (numba).

The hit indicator [|y - x| <= r] is replaced by s = smoothstep(z), z = (r^2 - |y - x|^2) / (2 r tau)
(0 for z <= -1, 1 for z >= 1, 3u^2 - 2u^3 with u = (z + 1) / 2 between: a band about tau metres wide
around the circle, compact, so only points near some circle cost anything). A point is missed with soft
probability prod_g (1 - s_g); the soft miss rate sum_i w_i prod_g (1 - s_ig) is smooth in all goals
jointly, so gradient steps move goals together (chains of goals along a lane shift as one). Annealing tau
towards 0 approaches the exact objective; the caller keeps whichever exactly-evaluated set is best.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from dtnt_pipeline.optimize._arrays import copy_2d, fill_1d, fill_2d


@numba.njit(cache=True, nogil=True)
def soft_miss(
    pos: np.ndarray, points: np.ndarray, w: np.ndarray, r: float, tau: float, grad: np.ndarray
) -> float:
    """Soft miss rate of goals pos (k, 2) metres; its gradient (k, 2) per metre into grad."""
    k = pos.shape[0]
    fill_2d(grad, 0.0)
    scale = 1.0 / (2.0 * r * tau)
    s = np.zeros(k)
    ds = np.zeros(k)
    total = 0.0
    for i in range(points.shape[0]):
        prod = 1.0
        near = False
        fill_1d(s, 0.0)
        fill_1d(ds, 0.0)
        for g in range(k):
            dx = points[i, 0] - pos[g, 0]
            dy = points[i, 1] - pos[g, 1]
            z = (r * r - dx * dx - dy * dy) * scale
            if z <= -1.0:
                s[g] = 0.0
                ds[g] = 0.0
                continue
            if z >= 1.0:
                prod = 0.0
                break
            near = True
            u = 0.5 * (z + 1.0)
            s[g] = u * u * (3.0 - 2.0 * u)
            ds[g] = 3.0 * u * (1.0 - u)
            prod *= 1.0 - s[g]
        total += w[i] * prod
        if not near or prod == 0.0:
            continue
        for g in range(k):
            if ds[g] == 0.0:
                continue
            c = -w[i] * (prod / (1.0 - s[g])) * ds[g] * 2.0 * scale
            grad[g, 0] += c * (points[i, 0] - pos[g, 0])
            grad[g, 1] += c * (points[i, 1] - pos[g, 1])
    return total


def anneal_stage(pos: np.ndarray, points: np.ndarray, w: np.ndarray, r: float, tau: float, max_iters: int,
                 step_m: float) -> int:  # fmt: skip
    """descend at one tau (pos (k, 2) metres, in place) on the points that can matter. Returns evaluations.

    Points farther than the soft band (sqrt(r^2 + 2 r tau)) plus 1 m from every goal are left out: the
    goals move by much less than 1 m within a stage.
    """
    reach2 = (np.sqrt(r * r + 2.0 * r * tau) + 1.0) ** 2
    d2 = ((points[:, None, :] - pos[None, :, :]) ** 2).sum(axis=2).min(axis=1)
    near = d2 <= reach2
    return int(descend(pos, np.ascontiguousarray(points[near]), np.ascontiguousarray(w[near]), r, tau,
                       max_iters, step_m))  # fmt: skip


@numba.njit(cache=True, nogil=True)
def descend(
    pos: np.ndarray,
    points: np.ndarray,
    w: np.ndarray,
    r: float,
    tau: float,
    max_iters: int,
    step_m: float,
) -> int:
    """Normalised gradient descent with backtracking on the soft miss rate, pos (k, 2) in place.

    Each step moves the goal with the largest gradient by `step` metres (others in proportion); the step
    grows x1.5 after a success and halves after a failure; stops below 1 mm. Returns evaluations.
    """
    grad = np.empty_like(pos)
    trial = np.empty_like(pos)
    trial_grad = np.empty_like(pos)
    f = soft_miss(pos, points, w, r, tau, grad)
    evals = 1
    step = step_m
    for _ in range(max_iters):
        gmax = 0.0
        for g in range(pos.shape[0]):
            gmax = max(gmax, math.sqrt(grad[g, 0] ** 2 + grad[g, 1] ** 2))
        if gmax <= 0.0 or step < 1e-3:
            break
        for g in range(pos.shape[0]):
            trial[g, 0] = pos[g, 0] - (step / gmax) * grad[g, 0]
            trial[g, 1] = pos[g, 1] - (step / gmax) * grad[g, 1]
        ft = soft_miss(trial, points, w, r, tau, trial_grad)
        evals += 1
        if ft < f:
            copy_2d(pos, trial)
            copy_2d(grad, trial_grad)
            f = ft
            step *= 1.5
        else:
            step *= 0.5
    return evals
