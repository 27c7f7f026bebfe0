"""model/setpred_heads.py: the heads chosen by their heatmap miss mass (issue 16) against a brute force, and the
paper's confidence choice kept."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dtnt_pipeline.goals.heatmap import HeatmapBatch
from dtnt_pipeline.model.setpred_heads import choose_heads, heatmap_miss
from dtnt_pipeline.model.setpred_net import GoalSetPredictor, SetPrediction, SetPredictorConfig
from dtnt_pipeline.optimize.api import refine_goal_set
from dtnt_pipeline.optimize.settings import Objective
from dtnt_pipeline.predict.selectors import Selector, select_setpred


def _brute_miss(goals: np.ndarray, heat: np.ndarray, probs: np.ndarray, mask: np.ndarray, r: float) -> np.ndarray:
    out = np.zeros(goals.shape[:2])
    for b in range(goals.shape[0]):
        p = np.where(mask[b], probs[b], 0.0)
        p = p / p.sum()
        for s in range(goals.shape[1]):
            for n in range(heat.shape[1]):
                if min(np.hypot(*(heat[b, n] - g)) for g in goals[b, s]) > r:
                    out[b, s] += p[n]
    return out


def test_heatmap_miss_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    goals = rng.uniform(-10, 10, (3, 4, 2, 2))
    heat = rng.uniform(-10, 10, (3, 30, 2))
    probs = rng.uniform(0, 1, (3, 30))
    mask = rng.uniform(0, 1, (3, 30)) > 0.2
    got = heatmap_miss(*(torch.from_numpy(x) for x in (goals, heat, probs, mask)), radius_m=3.0).numpy()
    np.testing.assert_allclose(got, _brute_miss(goals, heat, probs, mask, 3.0), atol=1e-12)


def test_a_heatmap_goal_exactly_at_the_radius_is_explained() -> None:
    """A miss is strictly farther than the radius (as the miss rate's rule): a heatmap goal at exactly 2 m from
    the set's goal counts as covered (3-4-5 triangles: distances of exactly 2.0 and 2.5 m in binary)."""
    heat = torch.tensor([[[1.2, 1.6], [1.5, 2.0], [0.0, 0.0]]], dtype=torch.float64)  # 2.0 m, 2.5 m, 0 m
    probs = torch.tensor([[0.5, 0.25, 0.25]], dtype=torch.float64)
    goals = torch.zeros(1, 1, 1, 2, dtype=torch.float64)
    mask = torch.ones(1, 3, dtype=torch.bool)
    assert heatmap_miss(goals, heat, probs, mask, radius_m=2.0).item() == 0.25
    assert heatmap_miss(goals, heat, probs, mask, radius_m=2.5).item() == 0.0


def _two_modes() -> tuple[SetPrediction, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A left (-20, 20) and a right (20, 20) mode of equal mass; head 0 (most confident) covers only the left,
    head 1 both, head 2 both too but less confident than head 1."""
    heat = torch.tensor([[[-20.0, 20.0], [-20.5, 20.0], [20.0, 20.0], [20.5, 20.0]]], dtype=torch.float64)
    probs = torch.full((1, 4), 0.25, dtype=torch.float64)
    mask = torch.ones(1, 4, dtype=torch.bool)
    goals = torch.tensor([[[[-20.0, 20.0], [-21.0, 20.0]], [[-20.0, 20.0], [20.0, 20.0]],
                           [[-20.2, 20.0], [20.2, 20.0]]]], dtype=torch.float64)  # fmt: skip
    logits = torch.tensor([[3.0, 1.0, 0.5]], dtype=torch.float64)
    return SetPrediction(goals, logits), heat, probs, mask


def test_choice_hand_worked() -> None:
    pred, heat, probs, mask = _two_modes()
    assert torch.equal(choose_heads(pred, heat, probs, mask, "confidence"), pred.goals[:, 0])
    # heads 1 and 2 both explain all the mass: the tie goes to the more confident, head 1
    assert torch.equal(choose_heads(pred, heat, probs, mask, "heatmap"), pred.goals[:, 1])
    # at a 0.1 m radius head 2 misses everything; head 1 hits two of the four goals, head 0 only one
    assert torch.equal(choose_heads(pred, heat, probs, mask, "heatmap", radius_m=0.1), pred.goals[:, 1])
    with pytest.raises(ValueError, match="head choice"):
        choose_heads(pred, heat, probs, mask, "vote")


def test_selector_uses_the_choice() -> None:
    torch.manual_seed(0)
    model = GoalSetPredictor(SetPredictorConfig(heads=5, k=3, hidden=16)).eval()
    goals, probs, mask = torch.randn(2, 40, 2) * 8, torch.rand(2, 40), torch.ones(2, 40, dtype=torch.bool)
    heat = HeatmapBatch.from_padded(["a", "b"], goals, probs, mask)
    with torch.no_grad():
        pred = model.predict(heat.goals, heat.probs, heat.mask)
    miss = _brute_miss(pred.goals.double().numpy(), heat.goals.double().numpy(), heat.probs.double().numpy(),
                       heat.mask.numpy(), 2.0)  # fmt: skip
    paper, _ = select_setpred(model, heat, Selector("setpred", Objective(k=3)))
    ours, _ = select_setpred(model, heat, Selector("setpred", Objective(k=3), head_choice="heatmap"))
    assert torch.equal(paper, pred.selected())
    for b in range(2):
        chosen = int(np.argmin(miss[b] - 1e-6 * torch.softmax(pred.logits[b].double(), 0).numpy()))
        assert torch.equal(ours[b], pred.goals[b, chosen])
    assert Selector("setpred", head_choice="heatmap").label == "setpred(heads: heatmap)"
    # "refined": the heatmap's choice, each sample's set improved by optimize.refine_goal_set on its usable goals
    mask[1, 30:] = False  # the heatmap's cells are its ragged view: a batch with fewer cells in sample 1
    heat = HeatmapBatch.from_padded(["a", "b"], goals, probs, mask)
    settings = Objective(k=3, cell_size_m=0.5)
    refined, probs = select_setpred(model, heat, Selector("setpred", settings, head_choice="refined"))
    ours, _ = select_setpred(model, heat, Selector("setpred", Objective(k=3), head_choice="heatmap"))
    for b in range(2):
        keep = heat.mask[b].numpy()
        want = refine_goal_set(ours[b].double().numpy(), heat.goals[b].double().numpy()[keep],
                               heat.probs[b].double().numpy()[keep], settings).goals  # fmt: skip
        np.testing.assert_allclose(refined[b].numpy(), want, atol=1e-5)
    assert not torch.equal(refined, ours) and torch.allclose(probs.sum(1), torch.ones(2))
