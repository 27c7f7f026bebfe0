"""The expected-error objective, stage-2 targets and the optimiser against brute force over sub-goals.

References are plain Python loops written from the objective's definition (optimize/objective.py docstring):
cells kept when their normalised probability is >= min_prob * cell area (min_prob per 1 m^2), and the most
probable ones until they hold 99% of the mass; each split into 3 x 3 sub-goals at the sub-cell centres with
equal shares, weights renormalised for the search; the reported figures over the whole heatmap (the dropped
mass missed, its minFDE exact); a miss is a minimum distance strictly above the threshold; cost = mr_weight *
E[miss] + (1 - mr_weight) * E[minFDE]. Thresholds 1, 2, 3 m; mr_weight 0, 0.5, 1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dtnt_pipeline.optimize.api import neighbourhood_search, optimize_goal_set
from dtnt_pipeline.optimize.objective import (
    expected_cost,
    expected_errors,
    prepare,
    prepare_heatmap,
    set_cost,
    set_errors,
)
from dtnt_pipeline.optimize.settings import Objective
from dtnt_pipeline.train import setpred_labels
from dtnt_pipeline.train.setpred_labels import build_targets, head_costs
from tests.support import blob_heatmap, heatmap_batch

THRESHOLDS = (1.0, 2.0, 3.0)
MR_WEIGHTS = (0.0, 0.5, 1.0)


def _brute_kept(probs, min_prob: float = 1e-3, cell: float = 1.0, keep_mass: float = 0.99) -> set[int]:
    """Cells kept: normalised probability >= min_prob * cell area (min_prob is per 1 m^2), plus the most probable
    cells (ties by index) added one by one until they hold keep_mass of the probability."""
    total = float(sum(probs))
    norm = [p / total for p in probs]
    kept = {i for i, q in enumerate(norm) if q >= min_prob * cell * cell}
    mass = 0.0
    for i in sorted(range(len(norm)), key=lambda i: (-norm[i], i)):
        kept.add(i)
        mass += norm[i]
        if mass >= keep_mass:
            break
    return kept


def _brute_cells(goals, probs, cells, sub: int, cell: float):
    """The sub-goals of `cells` and their (unnormalised) shares of the normalised heatmap."""
    total = float(sum(probs))
    points, weights = [], []
    for i in sorted(cells):
        g, p = goals[i], probs[i]
        for a in range(sub):
            for b in range(sub):
                points.append((g[0] + ((a + 0.5) / sub - 0.5) * cell, g[1] + ((b + 0.5) / sub - 0.5) * cell))
                weights.append(p / total / sub**2)
    return points, weights


def _brute_points(goals: np.ndarray, probs: np.ndarray, min_prob: float = 1e-3, sub: int = 3, cell: float = 1.0):
    points, weights = _brute_cells(goals, probs, _brute_kept(probs, min_prob, cell), sub, cell)
    norm = sum(weights)
    return points, [w / norm for w in weights]


def _brute_report(goal_set, goals, probs, threshold: float, min_prob: float = 1e-3, sub: int = 3, cell: float = 1.0):
    """(E[miss], E[minFDE]) reported for a set: over the kept sub-goals renormalised, scaled by the kept mass;
    the dropped mass all missed; the dropped sub-goals' distances added exactly."""
    kept = _brute_kept(probs, min_prob, cell)
    total = float(sum(probs))
    kept_mass = sum(probs[i] for i in kept) / total
    miss, fde = _brute(goal_set, *_brute_points(goals, probs, min_prob, sub, cell), threshold)
    dropped_points, dropped_weights = _brute_cells(goals, probs, set(range(len(probs))) - kept, sub, cell)
    _, dropped_fde = _brute(goal_set, dropped_points, dropped_weights, threshold)
    return (1 - kept_mass) + kept_mass * miss, kept_mass * fde + dropped_fde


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
    result = neighbourhood_search(np.zeros((1, 2)), goals, probs,
                                  Objective(subdivide=1, miss_threshold_m=threshold, mr_weight=0.5),
                                  num_perturbations=0)  # fmt: skip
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
    objective = Objective(mr_weight=mr_weight, miss_threshold_m=threshold)
    targets = build_targets(sets, batch, objective, "neighbourhood", perturbations=15, seed=1, epoch=2)
    costs = head_costs(sets, batch, objective)
    for b, (goals, probs) in enumerate(heatmaps):
        g32, p32 = goals.astype(np.float32).astype(np.float64), probs.astype(np.float32).astype(np.float64)

        def cost(goal_set: np.ndarray, g32=g32, p32=p32) -> float:  # over the whole heatmap, as reported
            miss, fde = _brute_report(goal_set, g32, p32, threshold)
            return mr_weight * miss + (1 - mr_weight) * fde

        brute = [cost(sets[b, h]) for h in range(4)]
        np.testing.assert_allclose(costs[b], brute, rtol=1e-9, atol=1e-12)
        assert brute[targets.best_head[b]] == pytest.approx(min(brute), abs=1e-12)
        assert targets.head_cost[b] == pytest.approx(min(brute), abs=1e-9)
        label = targets.labels[b].astype(np.float64)
        assert targets.label_cost[b] == pytest.approx(cost(label), abs=1e-6)
        miss, fde = setpred_labels.set_errors(targets.labels, batch, objective)
        ref_miss, ref_fde = _brute_report(label, g32, p32, threshold)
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
        miss, fde = _brute_report(res.goals, goals, probs, threshold)
        assert res.expected_miss_rate == pytest.approx(miss, abs=1e-9)
        assert res.expected_fde_m == pytest.approx(fde, abs=1e-9)
        assert res.expected_cost == pytest.approx(mr_weight * miss + (1 - mr_weight) * fde, abs=1e-9)
        # its search objective (the kept mass) never worse than the best set of 3 cell centres drawn at random
        draws = [goals[rng.choice(len(goals), 3, replace=False)] for _ in range(200)]
        searched = _cost(res.goals, points, weights, threshold, mr_weight)
        assert searched <= min(_cost(d, points, weights, threshold, mr_weight) for d in draws) + 1e-9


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


@pytest.mark.parametrize("cell", [0.5, 1.0, 2.0])
def test_the_cut_off_scales_with_the_cell_area_and_keeps_the_mass(cell: float) -> None:
    """Hand-built heatmap at lattice spacing `cell`: a peak, a shoulder and a flat floor of many cells. The kept
    cells, weights and reported figures equal the brute force at every spacing (1e-3 is per 1 m^2)."""
    xs = np.arange(30) * cell
    goals = np.array([(x, y) for x in xs for y in xs[:10]])
    probs = np.full(len(goals), 5e-4)  # a floor of 295 cells (14.75%): above the cut-off for 0.5 m cells only
    probs[0], probs[1:5] = 0.65, 0.05  # a peak and a shoulder above every cut-off (sum 0.9975, normalised)
    kept = _brute_kept(probs, cell=cell)
    # 0.5 m: every cell kept by the scaled cut-off; 1 m and 2 m: the floor is below it, and only the mass rule
    # keeps floor cells: 99% needs (0.99 * 0.9975 - 0.85) / 5e-4 = 275.05, so 276 of them
    assert len(kept) == (300 if cell == 0.5 else 5 + 276)
    prepared = prepare(goals, probs, cell_size_m=cell)
    ref_points, ref_weights = _brute_points(goals, probs, cell=cell)
    order = np.lexsort((prepared.points[:, 1], prepared.points[:, 0]))
    ref = np.array(ref_points)
    ref_order = np.lexsort((ref[:, 1], ref[:, 0]))
    np.testing.assert_allclose(prepared.points[order], ref[ref_order], atol=1e-12)
    np.testing.assert_allclose(prepared.weights[order], np.array(ref_weights)[ref_order], atol=1e-15)
    assert prepared.kept_mass == pytest.approx(sum(probs[i] for i in kept) / probs.sum(), abs=1e-12)
    sets = np.random.default_rng(1).uniform(0, 30 * cell, (3, 6, 2))
    miss, fde = prepared.report_many(sets, 2.0)
    for s in range(3):
        want = _brute_report(sets[s], goals, probs, 2.0, cell=cell)
        assert (miss[s], fde[s]) == pytest.approx(want, abs=1e-9)
        assert prepared.report(np.ascontiguousarray(sets[s]), 4.0) == pytest.approx(want, abs=1e-9)


def test_a_diffuse_heatmap_is_not_reported_as_hit() -> None:
    """Every cell below 1e-3 (1600 cells of 1/1600): the old rule kept the top cell only and reported E[miss] 0
    and a set loss 0. Now 99% of the cells are searched, the reported E[miss] of the optimiser's set is its
    brute-force value over the whole heatmap, far above 0, and so are the stage-2 targets' costs."""
    goals = np.array([(x, y) for x in range(40) for y in range(40)], dtype=np.float64)
    probs = np.full(len(goals), 1.0 / len(goals))
    probs[17] *= 1.01
    res = optimize_goal_set(goals, probs, time_ms=None, max_evals=3000, seed=1)
    assert res.expected_miss_rate == pytest.approx(_brute_report(res.goals, goals, probs, 2.0)[0], abs=1e-9)
    assert res.expected_miss_rate > 0.9 and len(_brute_kept(probs)) >= 0.99 * len(goals)
    batch = heatmap_batch([(goals, probs)])
    costs = head_costs(res.goals[None, None], batch, Objective())
    assert costs[0, 0] == pytest.approx(res.expected_cost, abs=1e-6) and costs[0, 0] > 0.9
