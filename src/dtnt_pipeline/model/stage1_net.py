"""The stage-1 DenseTNT model: VectorNet context, lane scoring, dense goal scoring, trajectory completion.

Shapes: B samples, P = the batch's largest polyline count, H hidden, G goals in all (flat), T future steps.

- Lane scoring: a 2-layer MLP on [L_lane, L_target] gives one logit per lane centerline (other slots masked).
- Goals (model.goal): E = F + A from the goal's coordinates and attention to every polyline; the goal scorer
  g([E, L_target]) gives one logit per goal, softmax over the sample's goals.
- Completion: a 2-layer MLP on [E, L_target] -> T points (metres, normalised frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from dtnt_pipeline.bounds import check_fields
from dtnt_pipeline.model.batch import Stage1Batch
from dtnt_pipeline.model.context import Context
from dtnt_pipeline.model.features import FeatureLayout
from dtnt_pipeline.model.goal import GoalEncoder, GoalScorer
from dtnt_pipeline.model.goal_layout import GoalLayout
from dtnt_pipeline.model.precision import MASKED_LOGIT, masked_logit
from dtnt_pipeline.model.segments import to_padded
from dtnt_pipeline.model.vectornet import VectorNet, mlp_block

__all__ = ["MASKED_LOGIT", "Context", "Stage1Config", "Stage1Model", "Stage1Output"]


@dataclass(frozen=True)
class Stage1Config:
    """Model hyper-parameters; `future_steps` comes from the training data and is stored in checkpoints.

    coord_scale_m divides coordinates (vectors and goals) and multiplies the completion output;
    goal_chunk (goals per chunk of the folded goal scorer) and goal_key_buckets (1 to 3 groups of chunks,
    each padded to its own key count) change speed, not results.
    """

    hidden: int = 128
    subgraph_layers: int = 3
    global_heads: int = 1
    future_steps: int = 30
    coord_scale_m: float = 10.0
    index_scale: float = 10.0
    lane_type_classes: int = 8
    goal_point_hidden: int | None = None  # None: hidden // 2
    goal_head_hidden: int | None = None  # None: hidden // 2
    lane_keep_prob: float = 0.95
    goal_chunk: int = 256
    goal_key_buckets: int = 3

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def point_width(self) -> int:
        """Width Hp of the goal coordinate MLP's hidden layer."""
        return self.goal_point_hidden or self.hidden // 2

    @property
    def head_width(self) -> int:
        """Width Hg of the goal scorer's hidden layer."""
        return self.goal_head_hidden or self.hidden // 2

    @property
    def layout(self) -> FeatureLayout:
        """The vector feature layout these settings imply."""
        return FeatureLayout(self.coord_scale_m, self.index_scale, self.lane_type_classes)

    @property
    def goal_chunks(self) -> tuple[int, int]:
        """(goal_chunk, goal_key_buckets): what collate needs to make a batch's goal layout on the host."""
        return self.goal_chunk, self.goal_key_buckets


@dataclass
class Stage1Output:
    """lane_logits (B, P) (MASKED_LOGIT off lanes), goal_logits (G,), trajectory (B, T, 2) metres."""

    lane_logits: torch.Tensor
    goal_logits: torch.Tensor
    trajectory: torch.Tensor


class Stage1Model(nn.Module):
    """DenseTNT stage 1: encoder and the lane, goal and completion heads."""

    def __init__(self, config: Stage1Config) -> None:
        super().__init__()
        self.config = config
        h = config.hidden
        self.encoder = VectorNet(config.layout.width, h, config.subgraph_layers, config.global_heads)
        self.lane_head = nn.Sequential(mlp_block(2 * h, h), nn.Linear(h, 1))
        self.goal_encoder = GoalEncoder(h, config.point_width, config.coord_scale_m)
        self.goal_scorer = GoalScorer(h, config.head_width)
        self.completion = nn.Sequential(nn.Linear(2 * h, h), nn.ReLU(), nn.Linear(h, 2 * config.future_steps))

    def encode(self, batch: Stage1Batch) -> Context:
        """The context of a batch: L (B, P, H), masks and the target's feature L[:, 0]."""
        polylines, mask = self.encoder(
            batch.vector_features,
            batch.vector_polyline,
            batch.polyline_lengths,
            batch.polyline_sample,
            batch.polyline_slot,
            batch.polyline_offsets,
            batch.max_polylines,
        )
        is_lane = batch.polyline_is_lane[:, None].to(polylines.dtype)
        lanes = (
            to_padded(is_lane, batch.polyline_sample, batch.polyline_slot, batch.num_samples, batch.max_polylines)[
                ..., 0
            ]
            > 0
        )
        return Context(polylines, mask, lanes, polylines[:, 0])

    def lane_logits(self, ctx: Context) -> torch.Tensor:
        """(B, P) lane logits, MASKED_LOGIT (fp32; precision.masked_logit of lower precisions) off the lanes."""
        target = ctx.target[:, None].expand_as(ctx.polylines)
        logits = self.lane_head(torch.cat([ctx.polylines, target], dim=-1))[..., 0]
        return logits.masked_fill(~ctx.lane_mask, masked_logit(logits.dtype))

    def goal_logits(
        self, ctx: Context, goals_m: torch.Tensor, goal_sample: torch.Tensor, layout: GoalLayout | None = None
    ) -> torch.Tensor:
        """(G,) logits of flat goals (G, 2) metres owned by samples goal_sample (G,) (sorted); layout: their
        host-made chunk layout (used when it matches this model's goal_chunk and goal_key_buckets)."""
        config = self.config
        if layout is not None and not layout.matches(config.goal_chunk, config.goal_key_buckets):
            layout = None
        return self.goal_scorer.folded(
            self.goal_encoder, ctx, goals_m, goal_sample, config.goal_chunk, config.goal_key_buckets, layout
        )

    def goal_logits_plain(self, ctx: Context, goals_m: torch.Tensor) -> torch.Tensor:
        """(B, K) logits of padded goals (B, K, 2) metres, computed the plain way (reference for tests)."""
        return self.goal_scorer.plain(self.goal_encoder(ctx, goals_m), ctx.target)

    def complete(self, ctx: Context, goals_m: torch.Tensor) -> torch.Tensor:
        """(B, K, T, 2) trajectories (metres) ending near goals (B, K, 2) metres."""
        feats = self.goal_encoder(ctx, goals_m)
        target = ctx.target[:, None].expand_as(feats)
        out = self.completion(torch.cat([feats, target], dim=-1)) * self.config.coord_scale_m
        return out.view(*goals_m.shape[:2], self.config.future_steps, 2)

    def heads(self, ctx: Context, batch: Stage1Batch) -> Stage1Output:
        """Lane logits, logits of every goal, and the completion from the true endpoint (teacher forcing)."""
        trajectory = self.complete(ctx, batch.endpoint[:, None])[:, 0]
        goal_logits = self.goal_logits(ctx, batch.goals, batch.goal_sample, batch.goal_layout)
        return Stage1Output(self.lane_logits(ctx), goal_logits, trajectory)

    def forward(self, batch: Stage1Batch) -> Stage1Output:
        """Training pass: `heads(encode(batch), batch)`."""
        return self.heads(self.encode(batch), batch)
