"""The lane filter: a goal survives when ANY lane that covers it is kept; a sample whose kept lanes cover no goal
keeps all its goals (hand-worked cover pairs)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import torch

from dtnt_pipeline.model.inference import goal_keep_mask


def _batch() -> Any:
    # sample 0: goal 0 covered by slot 0; goals 1, 2 by slot 1 (goal 2 also by slot 2); goal 3 by no lane.
    # sample 1 (slots 0..2 of its own row): goal 4 by slot 1, goal 5 by slots 1 and 2.
    return SimpleNamespace(
        goal_sample=torch.tensor([0, 0, 0, 0, 1, 1]),
        goal_cover_goal=torch.tensor([0, 1, 2, 2, 4, 5, 5]),
        goal_cover_slot=torch.tensor([0, 1, 1, 2, 1, 1, 2]),
        num_samples=2,
    )


def test_a_goal_survives_when_any_covering_lane_is_kept() -> None:
    lane_keep = torch.tensor([[False, False, True], [False, False, True]])
    # goal 2 is covered by kept slot 2 although slot 1 (also covering it) is dropped; goal 5 likewise
    assert goal_keep_mask(_batch(), lane_keep).tolist() == [False, False, True, False, False, True]
    lane_keep = torch.tensor([[True, True, False], [False, True, False]])
    assert goal_keep_mask(_batch(), lane_keep).tolist() == [True, True, True, False, True, True]


def test_goal_keep_mask_falls_back_to_every_goal_when_no_kept_lane_covers_one() -> None:
    # sample 0 keeps its goals on slot 1; sample 1 keeps only slot 0, which covers none of its goals: all kept
    lane_keep = torch.tensor([[False, True, False], [True, False, False]])
    assert goal_keep_mask(_batch(), lane_keep).tolist() == [False, True, True, False, True, True]
    # no lane kept anywhere: every goal of both samples survives, the uncovered goal 3 too
    lane_keep = torch.zeros(2, 3, dtype=torch.bool)
    assert goal_keep_mask(_batch(), lane_keep).tolist() == [True] * 6
