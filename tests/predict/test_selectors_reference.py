"""Goal selection at non-default settings: NMS threshold and K through `select_nms`, explained-mass radius."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dtnt_pipeline.goals.heatmap import HeatmapBatch
from dtnt_pipeline.optimize.api import optimize_goal_set
from dtnt_pipeline.optimize.settings import Budget, Objective
from dtnt_pipeline.predict.nms import nms_select
from dtnt_pipeline.predict.selectors import (
    explained_mass,
    make_selector,
    select_goals,
    select_nms,
    select_optimize,
)
from dtnt_pipeline.pseudolabel.goal_sets import sample_seed
from tests.support import blob_heatmap, heatmap_batch


def _reference_nms(goals: np.ndarray, probs: np.ndarray, k: int, threshold: float) -> list[int]:
    """Greedy NMS by a plain loop: the most probable alive goal, suppress those strictly closer than threshold."""
    alive = sorted(range(len(goals)), key=lambda i: (-probs[i], i))
    picked = []
    while alive and len(picked) < k:
        j = alive.pop(0)
        picked.append(j)
        alive = [i for i in alive if np.hypot(*(goals[i] - goals[j])) >= threshold]
    rest = sorted((i for i in range(len(goals)) if i not in picked), key=lambda i: (-probs[i], i))
    return picked + rest[: k - len(picked)]


def _heat(goals: np.ndarray, probs: np.ndarray) -> HeatmapBatch:
    return HeatmapBatch.from_padded(["a"], torch.from_numpy(goals[None]).float(), torch.from_numpy(probs[None]).float(),
                    torch.ones(1, len(goals), dtype=torch.bool))  # fmt: skip


@pytest.mark.parametrize("threshold, k", [(1.0, 3), (2.5, 4), (4.0, 6), (6.0, 2)])
def test_select_nms_follows_threshold_and_k(threshold: float, k: int) -> None:
    rng = np.random.default_rng(int(threshold * 10) + k)
    goals = np.round(rng.uniform(-6, 6, (30, 2)))  # integer points: many exact distances
    probs = rng.dirichlet(np.ones(30))
    want = _reference_nms(goals, probs, k, threshold)
    assert nms_select(goals, probs, k=k, threshold_m=threshold).tolist() == want
    chosen, p = select_goals(_heat(goals, probs), make_selector("nms", k=k, nms_threshold_m=threshold), None)
    np.testing.assert_allclose(chosen[0].numpy(), goals[want], atol=1e-6)
    np.testing.assert_allclose(p[0].numpy(), probs[want] / probs[want].sum(), rtol=1e-5)


def test_a_goal_exactly_at_the_threshold_is_not_suppressed() -> None:
    goals = np.array([[0.0, 0.0], [1.0, 0.0], [5.0, 0.0]])
    probs = np.array([0.5, 0.3, 0.2])
    assert nms_select(goals, probs, k=2, threshold_m=1.0).tolist() == [0, 1] == _reference_nms(goals, probs, 2, 1.0)
    assert nms_select(goals, probs, k=2, threshold_m=1.01).tolist() == [0, 2] == _reference_nms(goals, probs, 2, 1.01)


def test_nms_threshold_changes_the_picks() -> None:
    goals = np.array([[0.0, 0.0], [1.5, 0.0], [3.0, 0.0], [10.0, 0.0]])
    probs = np.array([0.4, 0.3, 0.2, 0.1])
    narrow, _ = select_nms(_heat(goals, probs), make_selector("nms", k=3, nms_threshold_m=1.0))
    wide, p = select_nms(_heat(goals, probs), make_selector("nms", k=3, nms_threshold_m=2.0))
    assert narrow[0, :, 0].tolist() == [0.0, 1.5, 3.0]
    assert wide[0, :, 0].tolist() == [0.0, 3.0, 10.0]
    assert torch.allclose(p, torch.tensor([[4 / 7, 2 / 7, 1 / 7]]))


@pytest.mark.parametrize("radius, want", [(0.4, [0.0, 0.0]), (1.0, [1.0, 0.0]), (3.0, [0.75, 0.25])])
def test_explained_mass_radius(radius: float, want: list[float]) -> None:
    # heatmap masses 0.3 at 0.5 m and 0.3 at 1 m from goal 0, 0.2 at 2.5 m from goal 1, 0.2 beyond 3 m of both
    goals = torch.tensor([[[0.5, 0.0], [-1.0, 0.0], [12.5, 0.0], [20.0, 0.0]]])
    probs = torch.tensor([[0.3, 0.3, 0.2, 0.2]])
    heat = HeatmapBatch.from_padded(["a"], goals, probs, torch.ones(1, 4, dtype=torch.bool))
    mass = explained_mass(heat, torch.tensor([[[0.0, 0.0], [10.0, 0.0]]]), radius)
    expected = torch.tensor([want]) if sum(want) else torch.tensor([[0.5, 0.5]])
    assert torch.allclose(mass, expected)


def test_optimize_selector_passes_its_settings_through() -> None:
    rng = np.random.default_rng(3)
    heatmaps = [blob_heatmap(rng, 3), blob_heatmap(rng, 2)]
    batch = heatmap_batch(heatmaps)
    heat = batch
    first = make_selector("optimize", k=2, mr_weight=0.0, time_ms=None, max_evals=500, seed=7)
    second = make_selector(
        "optimize", k=4, mr_weight=0.5, miss_threshold_m=3.0, time_ms=None, max_evals=300, seed=1, radius_m=0.7
    )
    assert second.objective == Objective(k=4, mr_weight=0.5, miss_threshold_m=3.0)
    assert second.budget == Budget(time_ms=None, max_evals=300, seed=1) and second.radius_m == 0.7
    for selector in (first, second):
        goals, probs = select_optimize(heat, selector)
        assert goals.shape == (2, selector.k, 2)
        for b, sid in enumerate(batch.sample_ids):
            objective, budget = selector.objective, selector.search_budget
            want = optimize_goal_set(*heat.heatmap(b), k=selector.k, mr_weight=objective.mr_weight,
                                     miss_threshold_m=objective.miss_threshold_m, time_ms=None,
                                     max_evals=budget.max_evals, seed=sample_seed(budget.seed, sid))  # fmt: skip
            np.testing.assert_allclose(goals[b].numpy(), want.goals, atol=1e-5)
        assert torch.allclose(probs, explained_mass(heat, goals, selector.radius_m))
