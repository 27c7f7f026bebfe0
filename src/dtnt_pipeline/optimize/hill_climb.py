"""The paper's Algorithm 1 (hill climbing with random perturbations), the baseline.

Perturbation (as in the authors' public code): each goal independently, with probability `move_prob`
(0.3), moves by U(-step_m, step_m) in x and in y (step_m = 1 m); the others stay. The perturbed set
replaces the current one when its expected cost is lower, or anyway with probability `accept_prob`
(0.01); the paper's listing reads "if e < e'", evidently meaning the perturbed cost e' is the lower.
The best set seen is kept (Algorithm 1 returns the current set, which can only be worse).
A restart starts from k goals drawn uniformly without replacement from the heatmap points; the budget is
split equally between `restarts` restarts (the paper: 8 restarts of 100 ms, run in parallel; here one
after the other on one core) and the best result is kept. Each restart evaluates at least its start, so
a max_evals below `restarts` runs max_evals restarts: the evaluation count never exceeds max_evals.
"""

from __future__ import annotations

import time

import numba
import numpy as np

from dtnt_pipeline.optimize import _rng
from dtnt_pipeline.optimize._arrays import copy_2d
from dtnt_pipeline.optimize.budget import RunningBudget
from dtnt_pipeline.optimize.objective import set_cost


@numba.njit(cache=True, nogil=True)
def _perturb(cur: np.ndarray, trial: np.ndarray, state: np.ndarray, move_prob: float, step_m: float) -> None:
    """trial (k, 2) = cur, each goal moved with probability move_prob by U(-step_m, step_m) in x and y."""
    for g in range(cur.shape[0]):
        if _rng.uniform(state) < move_prob:
            trial[g, 0] = cur[g, 0] + step_m * (2.0 * _rng.uniform(state) - 1.0)
            trial[g, 1] = cur[g, 1] + step_m * (2.0 * _rng.uniform(state) - 1.0)
        else:
            trial[g, 0] = cur[g, 0]
            trial[g, 1] = cur[g, 1]


@numba.njit(cache=True, nogil=True)
def hill_climb_steps(
    points: np.ndarray,
    weights: np.ndarray,
    t2: float,
    mr: float,
    cur: np.ndarray,
    best: np.ndarray,
    costs: np.ndarray,
    state: np.ndarray,
    n_steps: int,
    move_prob: float,
    step_m: float,
    accept_prob: float,
    accept_ties: bool,
) -> None:
    """Run `n_steps` steps of Algorithm 1 in place.

    points (M, 2) metres, weights (M,); cur and best (k, 2) metres; costs (2,) = [cost(cur), cost(best)];
    state: the (1,) uint64 generator state. Each step evaluates one goal set. accept_ties: also accept
    a set as good as the current one (Algorithm 1: False).
    """
    trial = np.empty_like(cur)
    for _ in range(n_steps):
        _perturb(cur, trial, state, move_prob, step_m)
        e = set_cost(trial, points, weights, t2, mr)
        r = _rng.uniform(state)
        if e < costs[0] or r < accept_prob or (accept_ties and e <= costs[0]):
            copy_2d(cur, trial)
            costs[0] = e
            if e < costs[1]:
                copy_2d(best, trial)
                costs[1] = e


def _random_start(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """(k, 2) goals drawn uniformly from the points, without replacement while possible."""
    idx = rng.choice(points.shape[0], size=k, replace=k > points.shape[0])
    return points[idx].copy()


def climb(
    start: np.ndarray,
    points: np.ndarray,
    weights: np.ndarray,
    budget: RunningBudget,
    state: np.ndarray,
    *,
    t2: float,
    mr: float,
    move_prob: float = 0.3,
    step_m: float = 1.0,
    accept_prob: float = 0.01,
    accept_ties: bool = False,
) -> tuple[np.ndarray, float]:
    """One hill climb from `start` (k, 2) metres until `budget` is spent: (best (k, 2), its cost)."""
    cur = np.ascontiguousarray(start, dtype=np.float64).copy()
    if not budget.take(1):
        return cur, float("inf")  # no evaluation left: the start, unevaluated
    cost = set_cost(cur, points, weights, t2, mr)
    costs = np.array([cost, cost])
    best = cur.copy()
    per_eval = 1e-9 * points.shape[0] * cur.shape[0]
    while not budget.exhausted():
        n = budget.chunk(per_eval)
        t0 = time.perf_counter()
        hill_climb_steps(
            points, weights, t2, mr, cur, best, costs, state, n, move_prob, step_m, accept_prob, accept_ties
        )
        per_eval = max((time.perf_counter() - t0) / n, 1e-9)
        budget.spend(n)
    return best, float(costs[1])


def _restart_budget(budget: RunningBudget, r: int, restarts: int, total: int | None) -> RunningBudget:
    """Restart r's equal share of the `total` evaluations (those left at the start; restarts <= total) and of
    the time `budget` allows in total."""
    evals = None
    if total is not None:
        evals = total // restarts + (1 if r < total % restarts else 0)
    time_ms = None
    if budget.deadline is not None:
        share_end = budget.start + (budget.deadline - budget.start) * (r + 1) / restarts
        time_ms = max(1e-6, (share_end - time.perf_counter()) * 1000.0)
    return RunningBudget(time_ms, evals)


def hill_climb(
    points: np.ndarray,
    weights: np.ndarray,
    *,
    k: int,
    budget: RunningBudget,
    rng: np.random.Generator,
    t2: float,
    mr: float,
    restarts: int = 8,
    move_prob: float = 0.3,
    step_m: float = 1.0,
    accept_prob: float = 0.01,
) -> tuple[np.ndarray, float]:
    """Best of `restarts` hill climbs (Algorithm 1): (goals (k, 2) metres, expected cost).

    points (M, 2) metres, weights (M,) summing to 1; t2 = miss threshold squared; mr = mr_weight.
    """
    if int(restarts) != restarts or restarts < 1:
        raise ValueError(f"restarts must be a positive integer, got {restarts!r}")
    best, best_cost = None, np.inf
    total = budget.evals_left()
    runs = restarts if total is None else max(1, min(restarts, total))
    for r in range(runs):
        sub = _restart_budget(budget, r, runs, total)
        state = _rng.new_state(rng)
        goals, cost = climb(
            _random_start(points, k, rng), points, weights, sub, state,
            t2=t2, mr=mr, move_prob=move_prob, step_m=step_m, accept_prob=accept_prob,
        )  # fmt: skip
        budget.spend(sub.used)
        if best is None or cost < best_cost:
            best, best_cost = goals, cost
    assert best is not None
    return best, best_cost
