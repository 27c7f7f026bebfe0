"""optimize.refine_goal_set (optimize/seeded.py): a given set improved by the default optimiser's local moves,
checked against the objective's own numpy code, a brute-force snap and hand-worked heatmaps."""

from __future__ import annotations

import numpy as np
import pytest

from dtnt_pipeline.optimize.api import optimize_goal_set, refine_goal_set
from dtnt_pipeline.optimize.objective import prepare, prepare_heatmap, set_cost
from dtnt_pipeline.optimize.seeded import snap
from dtnt_pipeline.optimize.settings import DEFAULT_OBJECTIVE, Objective


def _heatmap(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A 1-m lattice heatmap with two or three blobs."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-12, 12, (int(rng.integers(2, 4)), 2))
    cells = np.unique(np.round(centres[rng.integers(0, len(centres), 300)] + rng.normal(0, 1.5, (300, 2))), axis=0)
    d = np.min(np.linalg.norm(cells[:, None] - centres[None], axis=2), axis=1)
    return cells, np.exp(-d)


def _miss(goals: np.ndarray, heat: np.ndarray, probs: np.ndarray, cell_size_m: float = 1.0) -> float:
    """The reported expected miss rate: over the whole heatmap, what the cut-off drops counted as missed."""
    return float(prepare(heat, probs, cell_size_m=cell_size_m).report_many(goals[None], 2.0)[0][0])


def test_snap_takes_the_nearest_free_candidate_in_order() -> None:
    cands = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]])
    start = np.array([[0.1, 0.0], [0.2, 0.0], [0.0, 0.0]])
    assert snap(start, cands).tolist() == [0, 1, 2]  # the second and third find 0 taken, the third 1 too
    assert snap(np.array([[0.5, 0.0]]), cands).tolist() == [0]  # a tie goes to the lower index


def test_never_worse_than_the_snapped_start_and_deterministic() -> None:
    for seed in range(6):
        heat, probs = _heatmap(seed)
        start = np.random.default_rng(seed + 10).uniform(-12, 12, (6, 2))
        cells = prepare_heatmap(heat, probs)[0].reshape(-1, 9, 2).mean(axis=1)
        snapped = cells[snap(start, cells)]
        result = refine_goal_set(start, heat, probs)
        assert result.expected_miss_rate <= _miss(snapped, heat, probs) + 1e-12
        assert result.expected_miss_rate == pytest.approx(_miss(result.goals, heat, probs), abs=1e-12)
        assert result.method == "seeded" and result.goals.shape == (6, 2)
        again = refine_goal_set(start, heat, probs)
        assert np.array_equal(again.goals, result.goals)


def test_finds_the_second_mode_and_matches_a_long_optimiser_run() -> None:
    """Two equal modes 30 m apart, every start goal on the left one: the swaps move goals onto the right one,
    and the refined set is as good as the default optimiser given a generous budget."""
    cells = np.array([[x + dx, dy] for x in (-15.0, 15.0) for dx in range(-2, 3) for dy in (-1, 0, 1)])
    probs = np.ones(len(cells))
    left = np.array([[-15.0, 0.0], [-14.0, 0.0], [-16.0, 0.0], [-15.0, 1.0], [-15.0, -1.0], [-14.0, 1.0]])
    result = refine_goal_set(left, cells, probs)
    assert (result.goals[:, 0] > 0).any() and (result.goals[:, 0] < 0).any()
    long = optimize_goal_set(cells, probs, DEFAULT_OBJECTIVE, time_ms=None, max_evals=200_000)
    assert result.expected_miss_rate <= long.expected_miss_rate + 1e-12
    assert result.expected_miss_rate < _miss(left, cells, probs)


def test_a_bigger_budget_is_never_worse_and_the_cell_size_is_used() -> None:
    heat, probs = _heatmap(3)
    start = np.random.default_rng(4).uniform(-12, 12, (6, 2))
    small = refine_goal_set(start, heat, probs, max_evals=1)
    big = refine_goal_set(start, heat, probs, max_evals=50_000)
    assert big.expected_miss_rate <= small.expected_miss_rate + 1e-12
    assert big.evaluations > small.evaluations
    half = refine_goal_set(start, heat / 2, probs, Objective(cell_size_m=0.5))
    assert half.expected_miss_rate == pytest.approx(_miss(half.goals, heat / 2, probs, 0.5), abs=1e-12)


def test_other_objective_weights_polish_the_start_on_their_own_objective() -> None:
    heat, probs = _heatmap(5)
    start = np.random.default_rng(6).uniform(-12, 12, (6, 2))
    result = refine_goal_set(start, heat, probs, Objective(mr_weight=0.0))
    points, weights = prepare_heatmap(heat, probs)
    assert set_cost(result.goals, points, weights, 4.0, 0.0) < set_cost(start, points, weights, 4.0, 0.0)


def test_more_goals_than_points_and_bad_starts() -> None:
    heat, probs = np.array([[0.0, 0.0]]), np.array([1.0])
    assert refine_goal_set(np.zeros((12, 2)), heat, probs).expected_miss_rate == 0.0  # 9 sub-goals < 12 goals
    with pytest.raises(ValueError, match="finite"):
        refine_goal_set(np.array([[np.nan, 0.0]]), heat, probs)
    with pytest.raises(ValueError, match="finite"):
        refine_goal_set(np.zeros((3,)), heat, probs)
