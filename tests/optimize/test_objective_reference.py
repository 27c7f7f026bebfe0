"""The expected-error objective, stage-2 targets and the optimiser against brute force over sub-goals.

References are plain Python loops written from the objective's definition (optimize/objective.py docstring):
cells kept when their normalised probability is >= min_prob (the argmax always), each split into 3 x 3 sub-goals
at the sub-cell centres with equal shares, weights renormalised; a miss is a minimum distance strictly above the
threshold; cost = mr_weight * E[miss] + (1 - mr_weight) * E[minFDE]. Thresholds 1, 2, 3 m; mr_weight 0, 0.5, 1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dtnt_pipeline.optimize import expected_cost, expected_errors, optimize_goal_set, prepare_heatmap
from dtnt_pipeline.optimize.api import neighbourhood_search
from dtnt_pipeline.optimize.objective import set_cost, set_errors
from dtnt_pipeline.train import setpred_labels
from dtnt_pipeline.train.setpred_labels import Objective, build_targets, head_costs
from tests.support import blob_heatmap, heatmap_batch

THRESHOLDS = (1.0, 2.0, 3.0)
MR_WEIGHTS = (0.0, 0.5, 1.0)


def _brute_points(goals: np.ndarray, probs: np.ndarray, min_prob: float = 1e-3, sub: int = 3, cell: float = 1.0):
    total = float(sum(probs))
    best = max(range(len(probs)), key=lambda i: (probs[i], -i))
    points, weights = [], []
    for i, (g, p) in enumerate(zip(goals, probs, strict=True)):
        if p / total < min_prob and i != best:
            continue
        for a in range(sub):
            for b in range(sub):
                points.append((g[0] + ((a + 0.5) / sub - 0.5) * cell, g[1] + ((b + 0.5) / sub - 0.5) * cell))
                weights.append(p / total / sub**2)
    norm = sum(weights)
    return points, [w / norm for w in weights]


def _brute(goal_set, points, weights, threshold: float) -> tuple[float, float]:
    """(E[miss], E[minFDE]) by loops."""
    miss = fde = 0.0
    for (px, py), w in zip(points, weights, strict=True):
        d = min(math.hypot(gx - px, gy - py) for gx, gy in goal_set)
        miss += w * (d > threshold)
        fde += w * d
    return miss, fde


def _cost(goal_set, points, weights, threshold: float, mr: float) -> float:
    miss, fde = _brute(goal_set, points, weights, threshold)
    return mr * miss + (1 - mr) * fde


def test_prepare_heatmap_and_expected_cost_equal_brute_force() -> None:
    rng = np.random.default_rng(0)
    goals, probs = blob_heatmap(rng)
    points, weights = prepare_heatmap(goals, probs)
    ref_points, ref_weights = _brute_points(goals, probs)
    order = np.lexsort((points[:, 1], points[:, 0]))
    ref = np.array(ref_points)
    ref_order = np.lexsort((ref[:, 1], ref[:, 0]))
    np.testing.assert_allclose(points[order], ref[ref_order], atol=1e-12)
    np.testing.assert_allclose(weights[order], np.array(ref_weights)[ref_order], atol=1e-15)
    sets = rng.uniform([-5, 0], [5, 13], size=(4, 3, 2))
    for t in THRESHOLDS:
        miss, fde = expected_errors(sets, points, weights, miss_threshold_m=t)
        for mr in MR_WEIGHTS:
            cost = expected_cost(sets, points, weights, miss_threshold_m=t, mr_weight=mr)
            for s in range(len(sets)):
                ref_miss, ref_fde = _brute(sets[s], ref_points, ref_weights, t)
                assert miss[s] == pytest.approx(ref_miss, abs=1e-12) and fde[s] == pytest.approx(ref_fde, rel=1e-12)
                assert cost[s] == pytest.approx(_cost(sets[s], ref_points, ref_weights, t, mr), rel=1e-12, abs=1e-12)
                one = set_cost(np.ascontiguousarray(sets[s]), points, weights, t * t, mr)
                assert one == pytest.approx(cost[s], rel=1e-12, abs=1e-12)
                assert set_errors(np.ascontiguousarray(sets[s]), points, weights, t * t) == pytest.approx(
                    (ref_miss, ref_fde), rel=1e-12, abs=1e-12
                )


@pytest.mark.parametrize("threshold", THRESHOLDS)
def test_points_exactly_at_the_threshold_are_hits(threshold: float) -> None:
    # one sub-goal per cell (subdivide 1): integer distances 0 .. 4 m from the goal at the origin
    goals = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [3.0, 0.0], [0.0, -4.0]])
    probs = np.full(5, 0.2)
    points, weights = prepare_heatmap(goals, probs, subdivide=1)
    want_miss = sum(0.2 for d in (0, 1, 2, 3, 4) if d > threshold)
    miss, fde = expected_errors(np.zeros((1, 1, 2)), points, weights, miss_threshold_m=threshold)
    assert miss[0] == pytest.approx(want_miss) and fde[0] == pytest.approx(2.0)
    assert set_errors(np.zeros((1, 2)), points, weights, threshold**2) == pytest.approx((want_miss, 2.0))
    for mr in MR_WEIGHTS:
        want = mr * want_miss + (1 - mr) * 2.0
        assert set_cost(np.zeros((1, 2)), points, weights, threshold**2, mr) == pytest.approx(want)
    result = neighbourhood_search(np.zeros((1, 2)), goals, probs, num_perturbations=0, subdivide=1,
                                  miss_threshold_m=threshold, mr_weight=0.5)  # fmt: skip
    assert result.expected_miss_rate == pytest.approx(want_miss)
    assert result.expected_cost == pytest.approx(0.5 * want_miss + 0.5 * 2.0)


@pytest.mark.parametrize("threshold", THRESHOLDS)
@pytest.mark.parametrize("mr_weight", MR_WEIGHTS)
def test_build_targets_equal_brute_force(threshold: float, mr_weight: float) -> None:
    rng = np.random.default_rng(int(threshold * 10 + mr_weight * 2))
    heatmaps = [blob_heatmap(rng, n) for n in (1, 2, 3)]
    batch = heatmap_batch(heatmaps)
    sets = np.stack([np.stack([g[rng.choice(len(g), 2)] + rng.normal(0, 1.5, (2, 2)) for _ in range(4)])
                     for g, _ in heatmaps])  # fmt: skip
    objective = Objective(mr_weight=mr_weight, miss_threshold_m=threshold, num_perturbations=15)
    targets = build_targets(sets, batch, objective, "neighbourhood", seed=1, epoch=2)
    costs = head_costs(sets, batch, objective)
    for b, (goals, probs) in enumerate(heatmaps):
        points, weights = _brute_points(goals.astype(np.float32).astype(np.float64),
                                        probs.astype(np.float32).astype(np.float64))  # fmt: skip
        brute = [_cost(sets[b, h], points, weights, threshold, mr_weight) for h in range(4)]
        np.testing.assert_allclose(costs[b], brute, rtol=1e-9, atol=1e-12)
        assert brute[targets.best_head[b]] == pytest.approx(min(brute), abs=1e-12)
        assert targets.head_cost[b] == pytest.approx(min(brute), abs=1e-9)
        label = targets.labels[b].astype(np.float64)
        assert targets.label_cost[b] == pytest.approx(_cost(label, points, weights, threshold, mr_weight), abs=1e-6)
        miss, fde = setpred_labels.set_errors(targets.labels, batch, objective)
        ref_miss, ref_fde = _brute(label, points, weights, threshold)
        assert miss[b] == pytest.approx(ref_miss, abs=1e-6) and fde[b] == pytest.approx(ref_fde, abs=1e-5)
    assert (targets.label_cost <= targets.head_cost + 1e-9).all()


@pytest.mark.parametrize("threshold, mr_weight", [(1.0, 0.5), (3.0, 0.0), (3.0, 1.0)])
def test_optimiser_reports_the_brute_force_cost_of_its_goals(threshold: float, mr_weight: float) -> None:
    rng = np.random.default_rng(5)
    goals, probs = blob_heatmap(rng, 3)
    points, weights = _brute_points(goals, probs)
    for method in ("default", "hill-climb"):
        res = optimize_goal_set(goals, probs, k=3, miss_threshold_m=threshold, mr_weight=mr_weight,
                                time_ms=None, max_evals=3000, method=method, seed=2)  # fmt: skip
        miss, fde = _brute(res.goals, points, weights, threshold)
        assert res.expected_miss_rate == pytest.approx(miss, abs=1e-9)
        assert res.expected_fde_m == pytest.approx(fde, abs=1e-9)
        assert res.expected_cost == pytest.approx(mr_weight * miss + (1 - mr_weight) * fde, abs=1e-9)
        # never worse than the best set of 3 cell centres drawn at random
        draws = [goals[rng.choice(len(goals), 3, replace=False)] for _ in range(200)]
        assert res.expected_cost <= min(_cost(d, points, weights, threshold, mr_weight) for d in draws) + 1e-9


def test_the_optimiser_uses_its_threshold() -> None:
    # two cells 4 m apart, half the mass each, one goal: a 3 m threshold covers both from the middle (sub-goals
    # span 4.67 m), 2 m cannot
    goals, probs = np.array([[0.0, 0.0], [4.0, 0.0]]), np.array([0.5, 0.5])
    for method in ("default", "hill-climb"):
        wide = optimize_goal_set(goals, probs, k=1, miss_threshold_m=3.0, time_ms=None, max_evals=4000,
                                 method=method)  # fmt: skip
        narrow = optimize_goal_set(goals, probs, k=1, miss_threshold_m=2.0, time_ms=None, max_evals=4000,
                                   method=method)  # fmt: skip
        assert wide.expected_miss_rate == 0.0 and abs(wide.goals[0, 0] - 2.0) < 0.7
        assert narrow.expected_miss_rate == pytest.approx(0.5, abs=1e-9)
        points, weights = _brute_points(goals, probs)
        assert _brute(wide.goals, points, weights, 3.0)[0] == 0.0
    # mr_weight 0 (minFDE): the goal goes to the middle too, whatever the threshold; its E[FDE] is hand-computed
    fde = optimize_goal_set(goals, probs, k=1, mr_weight=0.0, miss_threshold_m=1.0, time_ms=None, max_evals=4000)
    points, weights = _brute_points(goals, probs)
    assert fde.expected_cost == pytest.approx(_brute(fde.goals, points, weights, 1.0)[1], abs=1e-9)
    assert fde.expected_cost < _brute(np.array([[0.0, 0.0]]), points, weights, 1.0)[1]
