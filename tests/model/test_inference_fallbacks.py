"""The lane filter's fallback: a sample whose kept lanes hold no goal keeps all its goals."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import torch

from dtnt_pipeline.model.inference import goal_keep_mask


def test_goal_keep_mask_falls_back_to_every_goal_when_no_kept_lane_has_one() -> None:
    # sample 0: goals on lane slots 0, 1, 1 and one without a lane; sample 1: goals on slots 1 and 2 only
    batch: Any = SimpleNamespace(
        goal_lane_slot=torch.tensor([0, 1, 1, -1, 1, 2]), goal_sample=torch.tensor([0, 0, 0, 0, 1, 1]), num_samples=2
    )
    lane_keep = torch.tensor([[False, True, False], [True, False, False]])
    assert goal_keep_mask(batch, lane_keep).tolist() == [False, True, True, False, True, True]
    # sample 0 keeps its goals on lane 1 only; sample 1 has none on its kept lane 0: it keeps all its goals
    lane_keep = torch.tensor([[False, True, False], [False, False, True]])
    assert goal_keep_mask(batch, lane_keep).tolist() == [False, True, True, False, False, True]
