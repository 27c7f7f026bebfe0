"""The authors' stage-2 label search (`optimize.perturbation_search`): independent perturbations of the start."""

from __future__ import annotations

import numpy as np
import pytest

from dtnt_pipeline.optimize.api import _perturbations, neighbourhood_search, perturbation_search
from dtnt_pipeline.optimize.objective import expected_cost, prepare_heatmap
from dtnt_pipeline.optimize.settings import Objective

# one heatmap cell of mass 1 at (3, 0), cells of 0.03 m: its sub-goals lie within 0.015 m of the point
POINT = (np.array([[3.0, 0.0]]), np.array([1.0]))
TINY_CELL = {"cell_size_m": 0.03, "min_prob": 0.0}


def test_every_set_moves_at_least_one_goal_by_at_most_the_step() -> None:
    start = np.arange(12, dtype=np.float64).reshape(6, 2)
    for move_prob in (0.05, 0.5):
        sets = _perturbations(start, 4000, move_prob, 0.7, np.random.default_rng(1))
        moved = (sets != start[None]).any(axis=2)  # (count, k)
        assert moved.any(axis=1).all()  # at least one goal in every set (drawn again when none was)
        assert np.abs(sets - start[None]).max() <= 0.7
        # each goal moves with probability move_prob, given that at least one of the six does
        expected = move_prob / (1.0 - (1.0 - move_prob) ** 6)
        assert moved.mean() == pytest.approx(expected, abs=0.02)


def test_the_label_never_leaves_the_step_box_of_the_start_unlike_the_chain() -> None:
    """minFDE objective, the only mass 3 m away, step 1 m: every independent perturbation stays within 1 m of the
    start, so the best reaches x <= 1 (2 m from the mass); Algorithm 1's chain walks there step by step."""
    start = np.zeros((1, 2))
    objective = Objective(mr_weight=0.0, **TINY_CELL)
    kw = {"num_perturbations": 200, "step_m": 1.0}
    independent = perturbation_search(start, *POINT, objective, rng=np.random.default_rng(0), **kw)
    assert np.abs(independent.goals - start).max() <= 1.0
    assert independent.expected_fde_m >= 2.0 - 0.02
    assert independent.expected_fde_m < 3.0 - 0.5  # it did move towards the mass
    chain = neighbourhood_search(start, *POINT, objective, rng=np.random.default_rng(0), **kw)
    assert chain.expected_fde_m < 1.0


def test_the_best_of_the_start_and_the_perturbations_by_brute_force() -> None:
    """A miss threshold of 0.5 m: the mass at (1.2, 0) is reachable only from x in [0.7, 1] and |y| small, a
    small share of the draws; the result is a hit, and its cost is the brute-force minimum over those draws."""
    goals, probs = np.array([[1.2, 0.0]]), np.array([1.0])
    start = np.zeros((1, 2))
    result = perturbation_search(start, goals, probs, Objective(miss_threshold_m=0.5, **TINY_CELL),
                                 num_perturbations=600, rng=np.random.default_rng(3))  # fmt: skip
    assert result.expected_miss_rate == 0.0 and result.evaluations == 601
    draws = _perturbations(start, 600, 0.5, 1.0, np.random.default_rng(3))
    points, weights = prepare_heatmap(goals, probs, **TINY_CELL)
    costs = expected_cost(np.concatenate([start[None], draws]), points, weights, miss_threshold_m=0.5)
    assert costs.min() == 0.0 and costs[0] == 1.0
    first = int(np.argmin(costs))  # the first of the cheapest sets wins
    np.testing.assert_array_equal(result.goals, np.concatenate([start[None], draws])[first])


def test_ties_keep_the_start_and_no_perturbations_is_the_start() -> None:
    start = np.zeros((1, 2))
    flat = perturbation_search(start, *POINT, Objective(miss_threshold_m=0.5, **TINY_CELL),
                               rng=np.random.default_rng(0))  # fmt: skip
    np.testing.assert_array_equal(flat.goals, start)  # every set misses: all cost 1, the start first
    none = perturbation_search(start, *POINT, Objective(mr_weight=0.0), num_perturbations=0,
                               rng=np.random.default_rng(0))  # fmt: skip
    np.testing.assert_array_equal(none.goals, start)
    assert none.evaluations == 1 and none.method == "perturbation"
    a = perturbation_search(np.ones((3, 2)), *POINT, Objective(mr_weight=0.0), rng=np.random.default_rng(5))
    b = perturbation_search(np.ones((3, 2)), *POINT, Objective(mr_weight=0.0), rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a.goals, b.goals)


@pytest.mark.parametrize(
    ("start", "kwargs", "match"),
    [
        (np.zeros((6, 3)), {}, "initial_goals"),
        (np.full((2, 2), np.nan), {}, "initial_goals"),
        (np.zeros((2, 2)), {"num_perturbations": -1}, "num_perturbations"),
        (np.zeros((2, 2)), {"move_prob": 0.0}, "move_prob"),
        (np.zeros((2, 2)), {"step_m": -1.0}, "step_m"),
    ],
)
def test_invalid_input_raises(start: np.ndarray, kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        perturbation_search(start, *POINT, rng=np.random.default_rng(0), **kwargs)  # type: ignore[arg-type]
