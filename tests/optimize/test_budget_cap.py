"""max_evals is a true cap (issue 25 part 4): no optimiser, phase or refinement counts more evaluations than it
was given, on heatmaps where one greedy pass alone costs more than the budget (C candidates x k goals)."""

from __future__ import annotations

import numpy as np
import pytest

from dtnt_pipeline.optimize.api import REFINE_EVALS, optimize_goal_set, refine_goal_set
from dtnt_pipeline.optimize.budget import RunningBudget
from dtnt_pipeline.optimize.settings import Objective
from tests.optimize.test_objective_reference import _brute_report


def _heatmap(seed: int, cells: int) -> tuple[np.ndarray, np.ndarray]:
    """A 1-m lattice heatmap of `cells` draws around two to five blobs (seeded)."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-20, 20, (int(rng.integers(2, 6)), 2))
    draws = centres[rng.integers(0, len(centres), cells)] + rng.normal(0, 3, (cells, 2))
    goals = np.unique(np.round(draws), axis=0)
    d = np.min(np.linalg.norm(goals[:, None] - centres[None], axis=2), axis=1)
    return goals, np.exp(-d / 2)


# (seed, draws): a small heatmap (~40 cells) and large ones (300-400 cells: one greedy fill of 6 goals is
# 1,800-2,400 evaluations, one swap pass as many; the old code ran 10,000-17,400 on a nominal 6,000)
HEATMAPS = [(0, 60), (1, 500), (2, 700)]
CAPS = (1, 7, 2_500, 6_000)


@pytest.mark.parametrize(("seed", "draws"), HEATMAPS)
@pytest.mark.parametrize("mr_weight", [1.0, 0.0, 0.5, 0.9])
def test_the_default_optimiser_never_counts_more_than_max_evals(seed: int, draws: int, mr_weight: float) -> None:
    goals, probs = _heatmap(seed, draws)
    for cap in CAPS:
        for run_seed in (0, 3):
            res = optimize_goal_set(goals, probs, mr_weight=mr_weight, time_ms=None, max_evals=cap, seed=run_seed)
            assert 0 <= res.evaluations <= cap, (cap, res.evaluations)
            assert res.goals.shape == (6, 2) and np.isfinite(res.goals).all()
            # the reported expectation is the returned set's over the whole heatmap (the cut-off's dropped mass
            # missed), brute force: a capped search still returns a valid set, reported truthfully
            miss, fde = _brute_report(res.goals, goals, probs, 2.0)
            assert res.expected_cost == pytest.approx(mr_weight * miss + (1 - mr_weight) * fde, abs=1e-9)
    big = optimize_goal_set(goals, probs, mr_weight=mr_weight, time_ms=None, max_evals=6_000)
    assert big.evaluations >= 6_000 * 0.5  # the search uses its budget, it does not stop at the first phase


@pytest.mark.parametrize(("seed", "draws"), HEATMAPS)
def test_hill_climb_never_counts_more_than_max_evals(seed: int, draws: int) -> None:
    goals, probs = _heatmap(seed, draws)
    for cap in (1, 3, 7, 8, 9, 500):  # below, at and above its 8 restarts
        res = optimize_goal_set(goals, probs, time_ms=None, max_evals=cap, method="hill-climb", seed=seed)
        assert res.evaluations == cap  # each restart's share is spent exactly


@pytest.mark.parametrize(("seed", "draws"), HEATMAPS)
@pytest.mark.parametrize("mr_weight", [1.0, 0.5])
def test_the_refined_head_choice_never_counts_more_than_its_budget(seed: int, draws: int, mr_weight: float) -> None:
    goals, probs = _heatmap(seed, draws)
    rng = np.random.default_rng(seed + 100)
    settings = Objective(mr_weight=mr_weight)
    for _ in range(3):
        start = rng.uniform(-20, 20, (6, 2))
        for cap in (1, 50, 2_000, 6_000):
            res = refine_goal_set(start, goals, probs, settings, max_evals=cap)
            assert res.evaluations <= cap
        default = refine_goal_set(start, goals, probs, settings)  # what `--head-choice refined` runs
        assert default.evaluations <= REFINE_EVALS


def test_budget_refuses_to_overspend_and_shares_only_what_is_left() -> None:
    budget = RunningBudget(None, 10)
    budget.spend(7)
    assert budget.take(4) is False and budget.used == 7  # nothing spent when it does not fit
    assert budget.take(3) is True and budget.used == 10 and budget.exhausted()
    with pytest.raises(ValueError, match="11 evaluations spent on a budget of 10"):
        budget.spend(1)
    parent = RunningBudget(None, 100)
    parent.spend(90)
    assert parent.share(0.5).max_evals == 5
    assert parent.share(0.1, at_least=50).max_evals == 10  # at least, but never more than is left
    parent.spend(10)
    empty = parent.share(0.5)
    assert empty.max_evals == 0 and empty.exhausted()
