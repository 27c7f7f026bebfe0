"""Continuous refinement by annealed soft coverage (numba), for the miss rate or a mixed objective.

The hit indicator [|y - x| <= r] is replaced by s = smoothstep(z), z = (r^2 - |y - x|^2) / (2 r tau)
(0 for z <= -1, 1 for z >= 1, 3u^2 - 2u^3 with u = (z + 1) / 2 between: a band about tau metres wide
around the circle, compact, so only points near some circle cost anything). A point is missed with soft
probability prod_g (1 - s_g); the soft miss rate sum_i w_i prod_g (1 - s_ig) is smooth in all goals
jointly, so gradient steps move goals together (chains of goals along a lane shift as one). Annealing tau
towards 0 approaches the exact objective; the caller keeps whichever exactly-evaluated set is best.
With mr_weight < 1 the cost is mr * soft miss + (1 - mr) * E[minFDE] (exact, differentiable almost
everywhere: the gradient pulls each goal towards the points nearest to it).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from dtnt_pipeline.optimize._arrays import copy_2d, fill_1d, fill_2d


@numba.njit(cache=True, nogil=True)
def _fde_term(pos: np.ndarray, points: np.ndarray, w: np.ndarray, i: int, grad: np.ndarray, scale: float) -> float:
    """w_i * distance from point i to its nearest goal; adds scale * its gradient to that goal's grad."""
    best = np.inf
    arg = 0
    for g in range(pos.shape[0]):
        dx = pos[g, 0] - points[i, 0]
        dy = pos[g, 1] - points[i, 1]
        d2 = dx * dx + dy * dy
        if d2 < best:
            best = d2
            arg = g
    d = math.sqrt(best)
    if d > 1e-12:
        grad[arg, 0] += scale * w[i] * (pos[arg, 0] - points[i, 0]) / d
        grad[arg, 1] += scale * w[i] * (pos[arg, 1] - points[i, 1]) / d
    return w[i] * d


@numba.njit(cache=True, nogil=True)
def soft_cost(
    pos: np.ndarray, points: np.ndarray, w: np.ndarray, r: float, tau: float, mr: float, grad: np.ndarray
) -> float:
    """mr * soft miss rate + (1 - mr) * E[minFDE] of goals pos (k, 2) metres; gradient (k, 2) into grad."""
    k = pos.shape[0]
    fill_2d(grad, 0.0)
    scale = 1.0 / (2.0 * r * tau)
    s = np.zeros(k)
    ds = np.zeros(k)
    total = 0.0
    for i in range(points.shape[0]):
        if mr < 1.0:
            total += (1.0 - mr) * _fde_term(pos, points, w, i, grad, 1.0 - mr)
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
        total += mr * w[i] * prod
        if not near or prod == 0.0 or mr <= 0.0:
            continue
        for g in range(k):
            if ds[g] == 0.0:
                continue
            c = -mr * w[i] * (prod / (1.0 - s[g])) * ds[g] * 2.0 * scale
            grad[g, 0] += c * (points[i, 0] - pos[g, 0])
            grad[g, 1] += c * (points[i, 1] - pos[g, 1])
    return total


def anneal_stage(
    pos: np.ndarray, points: np.ndarray, w: np.ndarray, *, r: float, tau: float, mr: float, max_iters: int,
    step_m: float, max_evals: int,
) -> int:  # fmt: skip
    """`descend` at one tau (pos (k, 2) metres, in place), at most max_evals evaluations. Returns evaluations.

    For the pure miss rate (mr = 1) only points within the soft band (sqrt(r^2 + 2 r tau)) plus 1 m of
    some goal take part: the others cannot change within a stage (goals move much less than 1 m).
    """
    if mr >= 1.0:
        reach2 = (np.sqrt(r * r + 2.0 * r * tau) + 1.0) ** 2
        near = ((points[:, None, :] - pos[None, :, :]) ** 2).sum(axis=2).min(axis=1) <= reach2
        points, w = np.ascontiguousarray(points[near]), np.ascontiguousarray(w[near])
    return int(descend(pos, points, w, r, tau, mr, max_iters, step_m, max_evals))


@numba.njit(cache=True, nogil=True)
def descend(
    pos: np.ndarray,
    points: np.ndarray,
    w: np.ndarray,
    r: float,
    tau: float,
    mr: float,
    max_iters: int,
    step_m: float,
    max_evals: int,
) -> int:
    """Normalised gradient descent with backtracking on the soft miss rate, pos (k, 2) in place.

    Each step moves the goal with the largest gradient by `step` metres (others in proportion); the step
    grows x1.5 after a success and halves after a failure; stops below 1 mm or at max_evals evaluations.
    Returns evaluations.
    """
    if max_evals < 1:
        return 0
    grad = np.empty_like(pos)
    trial = np.empty_like(pos)
    trial_grad = np.empty_like(pos)
    f = soft_cost(pos, points, w, r, tau, mr, grad)
    evals = 1
    step = step_m
    for _ in range(max_iters):
        if evals + 1 > max_evals:
            break
        gmax = 0.0
        for g in range(pos.shape[0]):
            gmax = max(gmax, math.sqrt(grad[g, 0] ** 2 + grad[g, 1] ** 2))
        if gmax <= 0.0 or step < 1e-3:
            break
        for g in range(pos.shape[0]):
            trial[g, 0] = pos[g, 0] - (step / gmax) * grad[g, 0]
            trial[g, 1] = pos[g, 1] - (step / gmax) * grad[g, 1]
        ft = soft_cost(trial, points, w, r, tau, mr, trial_grad)
        evals += 1
        if ft < f:
            copy_2d(pos, trial)
            copy_2d(grad, trial_grad)
            f = ft
            step *= 1.5
        else:
            step *= 0.5
    return evals
