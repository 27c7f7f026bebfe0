"""Which of the set predictor's heads to use: its learned confidence (the paper's) or the heatmap itself.

`heatmap` scores every head's K goals by the stage-1 heatmap mass farther than `radius_m` from all of them (the
expected miss rate on the heatmap, the objective the offline optimiser minimises) and takes the lowest, ties to
the most confident head. It needs nothing but the heatmap already in hand: (B, Hh, N, K) distances, well under a
millisecond per sample. Issue 16 measured that the confidence head often picks a collapsed set while another
head holds a set that covers both modes (bench/experiments/setpred_diagnose.py).

`refined` (predict/selectors.py) takes the `heatmap` choice and improves it online with the default
optimiser's local moves on a small fixed budget (optimize.refine_goal_set).
"""

from __future__ import annotations

import torch

from dtnt_pipeline.model.setpred_net import SetPrediction

MODEL_CHOICES = ("confidence", "heatmap")  # what the model layer chooses; "refined" builds on "heatmap"


def heatmap_miss(
    goals: torch.Tensor, heat_goals: torch.Tensor, probs: torch.Tensor, mask: torch.Tensor, radius_m: float = 2.0
) -> torch.Tensor:
    """(B, S) heatmap mass (renormalised over `mask`) farther than `radius_m` from every goal of each set.

    goals: (B, S, K, 2) metres; heat_goals: (B, N, 2) metres; probs, mask: (B, N)."""
    sets, k = goals.shape[1], goals.shape[2]
    flat = goals.reshape(goals.shape[0], sets * k, 2).to(heat_goals.dtype)
    d = torch.cdist(heat_goals, flat).reshape(goals.shape[0], -1, sets, k).min(dim=3).values  # (B, N, S)
    p = torch.where(mask, probs, torch.zeros_like(probs))
    p = p / p.sum(dim=1, keepdim=True).clamp_min(1e-30)
    return ((d > radius_m).to(p.dtype) * p[..., None]).sum(dim=1)


def choose_heads(
    prediction: SetPrediction,
    heat_goals: torch.Tensor,
    probs: torch.Tensor,
    mask: torch.Tensor,
    how: str = "confidence",
    radius_m: float = 2.0,
) -> torch.Tensor:
    """(B, K, 2) metres: per sample the goals of the head chosen by `how` ("confidence" or "heatmap")."""
    if how == "confidence":
        return prediction.selected()
    if how not in MODEL_CHOICES:
        raise ValueError(f"head choice must be one of {MODEL_CHOICES}, got {how!r}")
    miss = heatmap_miss(prediction.goals, heat_goals, probs, mask, radius_m)  # (B, Hh)
    # ties (e.g. every head explains all the mass) go to the most confident head
    score = miss - 1e-6 * torch.softmax(prediction.logits, dim=1).to(miss.dtype)
    index = score.argmin(dim=1)
    return prediction.goals[torch.arange(len(index), device=index.device), index]
