"""Stage-1 loss: L = L_lane + L_goal + L_completion, each a mean over the samples that have its label."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as fn

from dtnt_pipeline.model.batch import Stage1Batch
from dtnt_pipeline.model.segments import segment_log_softmax
from dtnt_pipeline.model.stage1_net import Stage1Output


@dataclass
class LossParts:
    """Scalar tensors: lane and goal cross-entropy (nats), completion smooth-L1 (metres), and their sum."""

    lane: torch.Tensor
    goal: torch.Tensor
    completion: torch.Tensor

    @property
    def total(self) -> torch.Tensor:
        """L_lane + L_goal + L_completion."""
        return self.lane + self.goal + self.completion

    def as_floats(self) -> dict[str, float]:
        """{"loss", "lane", "goal", "completion"} as Python floats."""
        parts = torch.stack([self.total, self.lane, self.goal, self.completion]).detach().cpu().tolist()
        return dict(zip(["loss", "lane", "goal", "completion"], parts, strict=True))


def lane_nll(lane_logits: torch.Tensor, lane_label_slot: torch.Tensor) -> torch.Tensor:
    """(B,) -log p(true lane) from lane_logits (B, P); 0 where the label is -1."""
    log_p = torch.log_softmax(lane_logits, dim=1)
    picked = log_p.gather(1, lane_label_slot.clamp_min(0)[:, None])[:, 0]
    return -picked * (lane_label_slot >= 0)


def goal_nll(goal_logits: torch.Tensor, batch: Stage1Batch) -> torch.Tensor:
    """(B,) -log p(true goal) under the softmax over each sample's goals; 0 where the label is -1."""
    log_p = segment_log_softmax(goal_logits, batch.goal_sample, batch.num_samples)
    has = (batch.goal_label >= 0) & (batch.goal_offsets.diff() > 0)
    flat = (batch.goal_offsets[:-1] + batch.goal_label.clamp_min(0)).clamp_max(max(len(goal_logits) - 1, 0))
    picked = log_p[flat] if len(goal_logits) else goal_logits.new_zeros(batch.num_samples)
    return torch.where(has, -picked, torch.zeros_like(picked))


def completion_error(trajectory: torch.Tensor, batch: Stage1Batch) -> torch.Tensor:
    """(B,) mean over valid steps of the smooth-L1 (beta 1 m) error summed over x and y; 0 with no future."""
    per_step = fn.smooth_l1_loss(trajectory, batch.future, reduction="none", beta=1.0).sum(-1)
    valid = batch.future_valid.to(per_step.dtype)
    return (per_step * valid).sum(1) / valid.sum(1).clamp_min(1)


LOSS_PARTS = ("lane", "goal", "completion")


def stage1_loss_terms(output: Stage1Output, batch: Stage1Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """(3,) per-sample losses summed over the batch and (3,) label counts, in LOSS_PARTS order.

    A loss part's mean is its sum over its count; data-parallel training divides by counts summed over ranks.
    """
    dtype = output.trajectory.dtype
    masks = torch.stack([(batch.lane_label_slot >= 0).to(dtype), (batch.goal_label >= 0).to(dtype),
                         batch.has_future.to(dtype)])  # fmt: skip
    values = torch.stack([lane_nll(output.lane_logits, batch.lane_label_slot), goal_nll(output.goal_logits, batch),
                          completion_error(output.trajectory, batch)])  # fmt: skip
    return (values * masks).sum(1), masks.sum(1)


def stage1_loss(output: Stage1Output, batch: Stage1Batch) -> LossParts:
    """The three stage-1 loss parts, each averaged over the samples that carry its label."""
    sums, counts = stage1_loss_terms(output, batch)
    means = sums / counts.clamp_min(1)
    return LossParts(lane=means[0], goal=means[1], completion=means[2])
