"""Public entry points: optimise a goal set for a heatmap, and the stage-2 label searches (neighbourhood: a chain
of Algorithm 1's steps; perturbation: the authors' independent perturbations of the start)."""

from __future__ import annotations

from typing import Any

import numpy as np

from dtnt_pipeline.optimize import _rng
from dtnt_pipeline.optimize.budget import RunningBudget
from dtnt_pipeline.optimize.default import default_goals
from dtnt_pipeline.optimize.hill_climb import climb, hill_climb
from dtnt_pipeline.optimize.objective import (
    PreparedHeatmap,
    cell_centres,
    prepare_for,
    set_cost,
    validate_objective,
)
from dtnt_pipeline.optimize.result import GoalSetResult
from dtnt_pipeline.optimize.seeded import seeded_goals
from dtnt_pipeline.optimize.settings import (
    DEFAULT_BUDGET,
    DEFAULT_METHOD,
    DEFAULT_OBJECTIVE,
    METHODS,
    Budget,
    Objective,
    with_settings,
)

# refine_goal_set's default budget, a true cap on the swaps and the grid refinement together (issue 25): the
# earlier nominal 6,000 bounded only the grid refinement and ran 10,000-21,900 counted evaluations
REFINE_EVALS = 20_000


def _every_point(points: np.ndarray, weights: np.ndarray, k: int) -> np.ndarray:
    """(k, 2): every point once (k >= M), the rest copies of the heaviest point. Zero expected cost."""
    extra = np.repeat(points[int(np.argmax(weights))][None, :], k - points.shape[0], axis=0)
    return np.concatenate([points, extra]).astype(np.float64)


def _result(
    goals: np.ndarray, heatmap: PreparedHeatmap, *, threshold_m: float, mr: float, budget: RunningBudget, method: str,
) -> GoalSetResult:  # fmt: skip
    """The GoalSetResult of goals (k, 2) metres, its expectations over the whole heatmap (the dropped mass
    counted as missed: `PreparedHeatmap.report`) recomputed by sequential sums."""
    goals = np.ascontiguousarray(goals, dtype=np.float64)
    miss, fde = heatmap.report(goals, float(threshold_m) ** 2)
    return GoalSetResult(
        goals=goals,
        expected_miss_rate=float(miss),
        expected_fde_m=float(fde),
        expected_cost=float(mr * miss + (1.0 - mr) * fde),
        evaluations=budget.used,
        elapsed_ms=budget.elapsed_ms(),
        method=method,
        kept_mass=heatmap.kept_mass,
    )


def optimize_goal_set(
    goals: np.ndarray,
    probs: np.ndarray,
    objective: Objective = DEFAULT_OBJECTIVE,
    budget: Budget = DEFAULT_BUDGET,
    *,
    method: str = DEFAULT_METHOD,
    restarts: int = 8,
    **settings: Any,
) -> GoalSetResult:
    """A set of objective.k goals minimising mr_weight * E[miss] + (1 - mr_weight) * E[minFDE] under a heatmap.

    goals: (N, 2) metres, the heatmap cell centres (lattice spacing objective.cell_size_m); probs: (N,) >= 0
    (normalised here). Cells below the cut-off (min_prob per 1 m^2 cell, scaled by the cell area) are dropped,
    the most probable ones kept until they hold 99% of the mass; each kept cell is split into subdivide x
    subdivide sub-goals; the search is over the kept mass renormalised, the reported figures over the whole
    heatmap with the dropped mass counted as missed (see `objective`; `kept_mass` in the result). A miss is a
    minimum distance > miss_threshold_m.
    Budget: time_ms wall-clock milliseconds for this call (preparation included) and/or max_evals goal-set
    evaluations, a true cap (result.evaluations <= max_evals; the final report of the returned set's
    expectations is not a search evaluation); with max_evals and time_ms=None the result depends only on the
    inputs and budget.seed.
    method: "default" (see `default`) or "hill-climb" (the paper's Algorithm 1 with `restarts` restarts
    sharing the budget, see `hill_climb`). Returns a GoalSetResult with goals (k, 2) metres.
    ValueError on invalid input.

    `settings` replace fields of `objective` or `budget` by name (`optimize_goal_set(goals, probs, k=3,
    max_evals=500, time_ms=None)`); another name is a TypeError.
    """
    objective, budget = with_settings(objective, budget, settings) if settings else (objective, budget)
    k, miss_threshold_m, mr_weight = objective.k, objective.miss_threshold_m, objective.mr_weight
    running = budget.start()
    validate_objective(k, miss_threshold_m, mr_weight)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    heatmap = prepare_for(goals, probs, objective)
    points, weights = heatmap.points, heatmap.weights
    rng = np.random.default_rng(budget.seed)
    t2, mr = float(miss_threshold_m) ** 2, float(mr_weight)
    if k >= points.shape[0]:
        out = _every_point(points, weights, int(k))
    elif method == "default":
        cells = cell_centres(points, int(objective.subdivide))
        out = default_goals(points, weights, k=int(k), t2=t2, mr=mr, budget=running, rng=rng, cells=cells)
    else:
        out, _ = hill_climb(points, weights, k=int(k), budget=running, rng=rng, t2=t2, mr=mr, restarts=restarts)
    return _result(out, heatmap, threshold_m=miss_threshold_m, mr=mr, budget=running, method=method)


def refine_goal_set(
    start: np.ndarray,
    goals: np.ndarray,
    probs: np.ndarray,
    objective: Objective = DEFAULT_OBJECTIVE,
    *,
    max_evals: int = REFINE_EVALS,
) -> GoalSetResult:
    """The set start (k, 2) metres improved under the heatmap goals (N, 2) / probs (N,) by the default
    optimiser's local moves (optimize/seeded.py), never worse than start snapped to the heatmap's cells.

    The objective, heatmap preparation and threshold are `objective`'s (its k is not used: k is start's); the
    budget is max_evals evaluations, a cap on the swaps and the grid refinement together, so the result depends
    only on the inputs. ValueError on invalid input.
    """
    pos = np.asarray(start, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1 or not np.all(np.isfinite(pos)):
        raise ValueError(f"start must be a finite (k, 2) array, got shape {pos.shape}")
    validate_objective(pos.shape[0], objective.miss_threshold_m, objective.mr_weight)
    budget = RunningBudget(None, int(max_evals))
    heatmap = prepare_for(goals, probs, objective)
    points, weights = heatmap.points, heatmap.weights
    t2, mr = float(objective.miss_threshold_m) ** 2, float(objective.mr_weight)
    if pos.shape[0] >= points.shape[0]:
        out = _every_point(points, weights, pos.shape[0])
    else:
        cells = cell_centres(points, int(objective.subdivide))
        out = seeded_goals(pos, points, weights, t2=t2, mr=mr, budget=budget, cells=cells)
    return _result(out, heatmap, threshold_m=objective.miss_threshold_m, mr=mr, budget=budget,
                   method="seeded")  # fmt: skip


def neighbourhood_search(
    initial_goals: np.ndarray,
    goals: np.ndarray,
    probs: np.ndarray,
    objective: Objective = DEFAULT_OBJECTIVE,
    *,
    num_perturbations: int = 100,
    seed: int = 0,
    rng: np.random.Generator | None = None,
    move_prob: float = 0.3,
    step_m: float = 1.0,
    accept_prob: float = 0.01,
) -> GoalSetResult:
    """Stage-2 pseudo-label: Algorithm 1 run for num_perturbations steps from initial_goals (k, 2) metres.

    Each step perturbs the current set (each goal with probability move_prob by U(-step_m, step_m) m in x
    and y) and accepts it when better or with probability accept_prob; the best of the initial set and the
    num_perturbations perturbed sets is returned (evaluations = num_perturbations + 1). goals (N, 2) metres
    and probs (N,) are the heatmap, prepared and scored by `objective` as in `optimize_goal_set` (its k is not
    used: k is initial_goals'). `rng` overrides `seed`.
    """
    start = np.asarray(initial_goals, dtype=np.float64)
    if start.ndim != 2 or start.shape[1] != 2 or start.shape[0] < 1 or not np.all(np.isfinite(start)):
        raise ValueError(f"initial_goals must be a finite (k, 2) array, got shape {start.shape}")
    if int(num_perturbations) != num_perturbations or num_perturbations < 0:
        raise ValueError(f"num_perturbations must be a non-negative integer, got {num_perturbations!r}")
    miss_threshold_m, mr_weight = objective.miss_threshold_m, objective.mr_weight
    validate_objective(start.shape[0], miss_threshold_m, mr_weight)
    budget = RunningBudget(None, int(num_perturbations) + 1)
    heatmap = prepare_for(goals, probs, objective)
    points, weights = heatmap.points, heatmap.weights
    state = _rng.new_state(rng if rng is not None else np.random.default_rng(seed))
    t2, mr = float(miss_threshold_m) ** 2, float(mr_weight)
    best, _ = climb(
        start, points, weights, budget, state,
        t2=t2, mr=mr, move_prob=move_prob, step_m=step_m, accept_prob=accept_prob,
    )  # fmt: skip
    return _result(best, heatmap, threshold_m=miss_threshold_m, mr=mr, budget=budget, method="neighbourhood")


def _perturbations(start: np.ndarray, count: int, move_prob: float, step_m: float,
                   rng: np.random.Generator) -> np.ndarray:  # fmt: skip
    """(count, k, 2): start with each goal moved with probability move_prob by U(-step_m, step_m) m in x and y,
    at least one goal moved in every set (rows where none was drawn are drawn again, as the authors' loop)."""
    k = start.shape[0]
    moved = rng.random((count, k)) < move_prob
    still = ~moved.any(axis=1)
    while still.any():
        moved[still] = rng.random((int(still.sum()), k)) < move_prob
        still = ~moved.any(axis=1)
    delta = rng.uniform(-step_m, step_m, size=(count, k, 2))
    return start[None] + delta * moved[..., None]


def perturbation_search(
    initial_goals: np.ndarray,
    goals: np.ndarray,
    probs: np.ndarray,
    objective: Objective = DEFAULT_OBJECTIVE,
    *,
    num_perturbations: int = 100,
    rng: np.random.Generator,
    move_prob: float = 0.5,
    step_m: float = 1.0,
) -> GoalSetResult:
    """Stage-2 pseudo-label as the authors' code searches it (`set_predict_next_step`): num_perturbations
    independent perturbations of initial_goals (k, 2) metres (each goal moved with probability move_prob by
    U(-step_m, step_m) m in x and y, at least one goal per set), no chain and no acceptance rule; the best of the
    start and the perturbed sets by the expected cost on the prepared heatmap (the start on ties). goals (N, 2)
    metres / probs (N,): the heatmap, prepared and scored by `objective` as in `neighbourhood_search` (its k is
    not used: k is initial_goals'). evaluations = num_perturbations + 1.
    """
    start = np.asarray(initial_goals, dtype=np.float64)
    if start.ndim != 2 or start.shape[1] != 2 or start.shape[0] < 1 or not np.all(np.isfinite(start)):
        raise ValueError(f"initial_goals must be a finite (k, 2) array, got shape {start.shape}")
    if int(num_perturbations) != num_perturbations or num_perturbations < 0:
        raise ValueError(f"num_perturbations must be a non-negative integer, got {num_perturbations!r}")
    if not (0.0 < move_prob <= 1.0) or not (np.isfinite(step_m) and step_m >= 0.0):
        raise ValueError(f"move_prob must be in (0, 1] and step_m >= 0, got {move_prob!r}, {step_m!r}")
    miss_threshold_m, mr_weight = objective.miss_threshold_m, objective.mr_weight
    validate_objective(start.shape[0], miss_threshold_m, mr_weight)
    budget = RunningBudget(None, int(num_perturbations) + 1)
    heatmap = prepare_for(goals, probs, objective)
    sets = np.concatenate([start[None], _perturbations(start, int(num_perturbations), move_prob, step_m, rng)])
    t2, mr = float(miss_threshold_m) ** 2, float(mr_weight)
    costs = [set_cost(np.ascontiguousarray(s), heatmap.points, heatmap.weights, t2, mr) for s in sets]
    budget.spend(len(sets))
    best = sets[int(np.argmin(costs))]
    return _result(best, heatmap, threshold_m=miss_threshold_m, mr=mr, budget=budget, method="perturbation")
