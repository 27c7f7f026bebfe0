"""Tests of the offline goal-set optimisers (dtnt_pipeline.optimize)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from dtnt_pipeline.optimize.api import neighbourhood_search, optimize_goal_set
from dtnt_pipeline.optimize.exact import exact_miss_optimum
from dtnt_pipeline.optimize.objective import (
    cross_lists,
    expected_cost,
    expected_errors,
    prepare_heatmap,
    set_cost,
    transpose_lists,
)
from dtnt_pipeline.optimize.result import GoalSetResult
from dtnt_pipeline.optimize.settings import Objective

EVALS = 200_000  # deterministic budget used throughout (time_ms=None)


def _lattice(nx: int, ny: int, x0: float = 0.0, y0: float = 0.0) -> np.ndarray:
    gx, gy = np.meshgrid(np.arange(nx) + x0, np.arange(ny) + y0, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float64)


def _blobs(goals: np.ndarray, centres: np.ndarray, sigma: float) -> np.ndarray:
    d2 = ((goals[:, None, :] - centres[None, :, :]) ** 2).sum(axis=2)
    probs = np.exp(-0.5 * d2 / sigma**2).sum(axis=1)
    return probs / probs.sum()


SIX_PEAKS = np.array([[0.0, 0.0], [12.0, 0.0], [24.0, 0.0], [0.0, 12.0], [12.0, 12.0], [24.0, 12.0]])


@pytest.fixture(scope="module")
def six_peaks() -> tuple[np.ndarray, np.ndarray]:
    """Six well separated, equally likely peaks on a 1 m lattice."""
    goals = _lattice(33, 21, -4.0, -4.0)
    return goals, _blobs(goals, SIX_PEAKS, 0.7)


@pytest.fixture(scope="module")
def lanes() -> tuple[np.ndarray, np.ndarray]:
    """Two elongated modes along a lane: a heatmap where goal placement is not trivial."""
    goals = _lattice(5, 30, -2.0, 0.0)
    centres = np.array([[0.0, 9.0], [0.0, 19.0], [1.0, 23.0]])
    d = goals[:, None, :] - centres[None, :, :]
    dens = np.exp(-0.5 * ((d[..., 0] / 1.0) ** 2 + (d[..., 1] / 4.0) ** 2)) @ np.array([0.5, 0.3, 0.2])
    return goals, dens / dens.sum()


def _brute_errors(sets: np.ndarray, points: np.ndarray, weights: np.ndarray, thr: float) -> tuple:
    miss, fde = [], []
    for s in sets:
        dmin = np.array([min(np.hypot(*(p - g)) for g in s) for p in points])
        miss.append(float(np.sum(weights * (dmin > thr))))
        fde.append(float(np.sum(weights * dmin)))
    return np.array(miss), np.array(fde)


# ---------------------------------------------------------------- objective


def test_prepare_heatmap_subdivides_and_normalises() -> None:
    goals = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]])
    probs = np.array([3.0, 1.0, 1e-6])
    points, weights = prepare_heatmap(goals, probs, min_prob=1e-3, subdivide=3)
    assert points.shape == (18, 2) and weights.shape == (18,)
    assert weights.sum() == pytest.approx(1.0)
    assert weights[:9] == pytest.approx(np.full(9, 0.75 / 9))
    first = points[:9]
    assert first.mean(axis=0) == pytest.approx([0.0, 0.0])
    assert sorted(set(np.round(first[:, 0], 6))) == pytest.approx([-1 / 3, 0.0, 1 / 3])
    points2, _ = prepare_heatmap(goals, probs, subdivide=2, cell_size_m=2.0)
    assert sorted(set(np.round(points2[:4, 0], 6))) == pytest.approx([-0.5, 0.5])


def test_expected_cost_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    points = rng.uniform(-5, 5, size=(60, 2))
    weights = rng.random(60)
    weights /= weights.sum()
    sets = rng.uniform(-5, 5, size=(7, 4, 2))
    miss_b, fde_b = _brute_errors(sets, points, weights, 2.0)
    miss, fde = expected_errors(sets, points, weights, miss_threshold_m=2.0)
    assert miss == pytest.approx(miss_b, abs=1e-12)
    assert fde == pytest.approx(fde_b, abs=1e-12)
    for mr in (0.0, 0.3, 1.0):
        costs = expected_cost(sets, points, weights, miss_threshold_m=2.0, mr_weight=mr)
        assert costs.shape == (7,)
        assert costs == pytest.approx(mr * miss_b + (1 - mr) * fde_b, abs=1e-12)
        compiled = [set_cost(s, points, weights, 4.0, mr) for s in sets]
        assert compiled == pytest.approx(costs, abs=1e-12)


def test_miss_is_strictly_beyond_the_threshold() -> None:
    points = np.array([[2.0, 0.0], [2.5, 0.0]])
    weights = np.array([0.5, 0.5])
    miss, _ = expected_errors(np.zeros((1, 1, 2)), points, weights, miss_threshold_m=2.0)
    assert miss[0] == pytest.approx(0.5)


def test_cross_lists_match_brute_force() -> None:
    rng = np.random.default_rng(0)
    points = rng.uniform(-6, 6, size=(150, 2))
    cands = rng.uniform(-8, 8, size=(40, 2))
    ptr, idx = cross_lists(cands, points, 2.0)
    d2 = ((cands[:, None, :] - points[None, :, :]) ** 2).sum(axis=2)
    for c in range(len(cands)):
        assert set(idx[ptr[c] : ptr[c + 1]]) == set(np.nonzero(d2[c] <= 4.0)[0])
    tptr, tidx = transpose_lists(ptr, idx, len(points))
    for i in range(len(points)):
        assert set(tidx[tptr[i] : tptr[i + 1]]) == set(np.nonzero(d2[:, i] <= 4.0)[0])


# ---------------------------------------------------------------- optimisers


@pytest.mark.parametrize("method", ["default", "hill-climb"])
def test_six_separated_peaks_get_one_goal_each(six_peaks, method: str) -> None:
    goals, probs = six_peaks
    res = optimize_goal_set(goals, probs, time_ms=None, max_evals=EVALS, method=method)
    assert isinstance(res, GoalSetResult)
    assert res.goals.shape == (6, 2)
    nearest = np.linalg.norm(res.goals[:, None, :] - SIX_PEAKS[None, :, :], axis=2).argmin(axis=1)
    if method == "default":
        assert sorted(nearest) == list(range(6))
        # only the blobs' tails are missed: those beyond 2 m of the peaks (now searched, < 2%) and what the
        # cut-off left out (at most 1%, reported as missed)
        assert res.kept_mass >= 0.99 and res.expected_miss_rate - (1 - res.kept_mass) < 0.02


def test_six_peaks_minfde_objective(six_peaks) -> None:
    goals, probs = six_peaks
    res = optimize_goal_set(goals, probs, mr_weight=0.0, time_ms=None, max_evals=EVALS)
    d = np.linalg.norm(res.goals[:, None, :] - SIX_PEAKS[None, :, :], axis=2)
    assert np.all(d.min(axis=0) < 0.5)
    assert res.expected_cost == pytest.approx(res.expected_fde_m)


def test_single_peak() -> None:
    goals = _lattice(15, 15, -7.0, -7.0)
    probs = _blobs(goals, np.zeros((1, 2)), 1.5)
    points, weights = prepare_heatmap(goals, probs)
    one_goal = expected_errors(np.zeros((1, 6, 2)), points, weights)[0][0]
    res = optimize_goal_set(goals, probs, time_ms=None, max_evals=EVALS)
    assert res.goals.shape == (6, 2) and np.all(np.isfinite(res.goals))
    assert res.expected_miss_rate < one_goal
    fde = optimize_goal_set(goals, probs, mr_weight=0.0, time_ms=None, max_evals=EVALS)
    assert np.linalg.norm(fde.goals, axis=1).min() < 1.0


def test_all_cells_below_min_prob_keep_the_spread() -> None:
    """Every cell below 1e-3 (a diffuse heatmap, as after one epoch): the optimiser no longer collapses to the top
    cell (it reported E[miss] 0 with six goals within 0.75 m). 99% of the mass is kept; six 2 m discs cover at
    most 6 * pi * (2 + 0.5 * sqrt(2))**2 m^2 of 1 m cells (a cell counts when any sub-goal is inside), so the
    reported miss rate is at least 1 - that / 1600, and the goals spread out."""
    goals = _lattice(40, 40)
    probs = np.full(len(goals), 1.0 / len(goals))
    probs[17] *= 1.01
    bound = 1 - 6 * np.pi * (2 + 0.5 * np.sqrt(2)) ** 2 / len(goals)
    for method in ("default", "hill-climb"):
        res = optimize_goal_set(goals, probs, time_ms=None, max_evals=5_000, method=method)
        assert res.goals.shape == (6, 2)
        assert res.kept_mass >= 0.99
        assert bound <= res.expected_miss_rate < 1.0
        gaps = np.linalg.norm(res.goals[:, None] - res.goals[None], axis=2)[np.triu_indices(6, 1)]
        assert gaps.min() > 0.75


def test_k_larger_than_number_of_points() -> None:
    goals = np.array([[0.0, 0.0], [10.0, 0.0]])
    res = optimize_goal_set(goals, np.array([0.6, 0.4]), k=20, subdivide=1, time_ms=None, max_evals=100)
    assert res.goals.shape == (20, 2)
    assert res.expected_miss_rate == 0.0 and res.expected_fde_m == 0.0
    res = optimize_goal_set(goals, np.array([0.6, 0.4]), k=20, time_ms=None, max_evals=100)
    assert res.goals.shape == (20, 2) and res.expected_miss_rate == 0.0


@pytest.mark.parametrize("method", ["default", "hill-climb"])
@pytest.mark.parametrize("mr_weight", [1.0, 0.0, 0.5, 0.8])
def test_deterministic_with_max_evals(lanes, method: str, mr_weight: float) -> None:
    goals, probs = lanes
    kw = {"time_ms": None, "max_evals": 20_000, "method": method, "mr_weight": mr_weight}
    a = optimize_goal_set(goals, probs, seed=1, **kw)
    b = optimize_goal_set(goals, probs, seed=1, **kw)
    assert np.array_equal(a.goals, b.goals)
    assert a.expected_cost == b.expected_cost and a.evaluations == b.evaluations
    c = optimize_goal_set(goals, probs, seed=2, **kw)
    assert c.goals.shape == (6, 2)
    if method == "hill-climb":
        assert not np.array_equal(a.goals, c.goals)


def test_hill_climb_respects_max_evals(lanes) -> None:
    goals, probs = lanes
    res = optimize_goal_set(goals, probs, time_ms=None, max_evals=800, method="hill-climb")
    assert res.evaluations == 800


def test_time_budget_is_honoured(lanes) -> None:
    goals, probs = lanes
    for method in ("default", "hill-climb"):
        res = optimize_goal_set(goals, probs, time_ms=30.0, method=method)
        assert res.elapsed_ms < 300.0  # generous: shared machines
        assert res.evaluations > 0


def test_default_beats_or_matches_hill_climb(lanes) -> None:
    goals, probs = lanes
    default = optimize_goal_set(goals, probs, time_ms=None, max_evals=EVALS)
    climb = optimize_goal_set(goals, probs, time_ms=None, max_evals=EVALS // 2, method="hill-climb")
    assert default.expected_miss_rate <= climb.expected_miss_rate + 1e-12
    points, weights = prepare_heatmap(goals, probs)
    exact = exact_miss_optimum(points, weights, 6)
    # the exact optimum is over the searched (kept) mass: the reported hit rate is that share of the kept mass
    assert default.expected_hit_rate / default.kept_mass >= exact.hit_rate - 1e-12


def test_neighbourhood_search(lanes) -> None:
    goals, probs = lanes
    start = np.array([[0.0, 5.0], [0.0, 10.0], [0.0, 15.0], [0.0, 20.0], [0.0, 25.0], [0.0, 30.0]])
    points, weights = prepare_heatmap(goals, probs)
    start_cost = expected_cost(start[None], points, weights)[0]
    res = neighbourhood_search(start, goals, probs, num_perturbations=100, seed=4)
    assert res.evaluations == 101
    assert res.expected_cost <= start_cost
    again = neighbourhood_search(start, goals, probs, num_perturbations=100, rng=np.random.default_rng(4))
    assert again.goals.shape == (6, 2)
    same = neighbourhood_search(start, goals, probs, num_perturbations=100, seed=4)
    assert np.array_equal(res.goals, same.goals)
    none = neighbourhood_search(start, goals, probs, Objective(mr_weight=0.0), num_perturbations=0)
    assert np.array_equal(none.goals, start)


# ---------------------------------------------------------------- invalid input


@pytest.mark.parametrize(
    ("goals", "probs", "match"),
    [
        (np.zeros((3, 2)), np.ones(4), "shape"),
        (np.zeros((3, 3)), np.ones(3), r"\(N, 2\)"),
        (np.zeros((3, 2)), np.array([0.5, -0.1, 0.6]), "non-negative"),
        (np.zeros((3, 2)), np.array([0.5, np.nan, 0.5]), "NaN"),
        (np.array([[0.0, np.nan], [1.0, 1.0]]), np.ones(2), "NaN"),
        (np.zeros((0, 2)), np.ones(0), "empty"),
        (np.zeros((2, 2)), np.zeros(2), "zero"),
    ],
)
def test_invalid_heatmaps_raise(goals, probs, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        optimize_goal_set(goals, probs, time_ms=None, max_evals=10)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"k": 0}, "k must"),
        ({"mr_weight": 1.5}, "mr_weight"),
        ({"miss_threshold_m": -1.0}, "miss_threshold_m"),
        ({"method": "annealing"}, "method"),
        ({"time_ms": None, "max_evals": None}, "time_ms or max_evals"),
        ({"subdivide": 0}, "subdivide"),
        ({"min_prob": -1.0}, "min_prob"),
    ],
)
def test_invalid_options_raise(kwargs: dict, match: str) -> None:
    goals, probs = np.zeros((2, 2)), np.ones(2)
    kw = {"time_ms": None, "max_evals": 10, **kwargs}
    with pytest.raises(ValueError, match=match):
        optimize_goal_set(goals, probs, **kw)


def test_invalid_neighbourhood_start_raises() -> None:
    with pytest.raises(ValueError, match="initial_goals"):
        neighbourhood_search(np.zeros((6, 3)), np.zeros((2, 2)), np.ones(2))


# ---------------------------------------------------------------- exact reference


def test_milp_equals_brute_force_on_a_tiny_instance() -> None:
    rng = np.random.default_rng(7)
    points = rng.uniform(0, 8, size=(14, 2))
    weights = rng.random(14)
    weights /= weights.sum()
    for k in (1, 2, 3):
        sets = np.array([points[list(c)] for c in itertools.combinations(range(14), k)])
        miss, _ = expected_errors(sets, points, weights, miss_threshold_m=2.0)
        exact = exact_miss_optimum(points, weights, k, miss_threshold_m=2.0)
        assert exact.optimal
        assert exact.hit_rate == pytest.approx(1.0 - miss.min(), abs=1e-12)
        assert len(exact.indices) == k
        chosen_miss = expected_errors(points[exact.indices][None], points, weights)[0][0]
        assert 1.0 - chosen_miss == pytest.approx(exact.hit_rate, abs=1e-12)
