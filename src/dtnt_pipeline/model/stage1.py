"""The stage-1 DenseTNT model: VectorNet context, lane scoring, dense goal scoring, trajectory completion.

Shapes: B samples, P = the batch's largest polyline count, H hidden, G goals in all (flat), T future steps.

- Lane scoring: a 2-layer MLP on [L_lane, L_target] gives one logit per lane centerline (other slots masked).
- Goal encoder (shared by goal scoring and completion): F = MLP(xy) (Linear -> ReLU -> Linear), then one
  attention from goals to all polylines, A = softmax((F W_Q)(L W_K)^T / sqrt(H)) (L W_V); goal feature
  E = F + A.
- Goal scoring: g([E, L_target]), a 2-layer MLP, one logit per goal; softmax over the sample's goals.
- Completion: a 2-layer MLP on [E, L_target] -> T points (metres, normalised frame).

`goal_logits` evaluates the goal scorer for every candidate with the linear maps folded into per-sample
key/value tables (exactly the same function as the plain path `goal_features` + the head, tested to 1e-5),
which saves two H x H products per goal; goals are grouped in per-sample chunks so that the batch is not
padded to its largest goal count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from dtnt_pipeline.model.batch import Stage1Batch
from dtnt_pipeline.model.features import FeatureLayout
from dtnt_pipeline.model.segments import chunk_layout, to_padded
from dtnt_pipeline.model.vectornet import VectorNet, mlp_block

MASKED_LOGIT = -1e9


@dataclass(frozen=True)
class Stage1Config:
    """Model hyper-parameters; `future_steps` comes from the training data and is stored in checkpoints."""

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


@dataclass
class Context:
    """Encoded scene: polylines (B, P, H) (0 where padded), mask (B, P), lane_mask (B, P), target (B, H)."""

    polylines: torch.Tensor
    mask: torch.Tensor
    lane_mask: torch.Tensor
    target: torch.Tensor


@dataclass
class Stage1Output:
    """lane_logits (B, P) (MASKED_LOGIT off lanes), goal_logits (G,), trajectory (B, T, 2) metres."""

    lane_logits: torch.Tensor
    goal_logits: torch.Tensor
    trajectory: torch.Tensor


class GoalEncoder(nn.Module):
    """Goal feature E = F + A from goal coordinates and the context (see the module docstring)."""

    def __init__(self, hidden: int, point_hidden: int, coord_scale_m: float) -> None:
        super().__init__()
        self.coord_scale_m = coord_scale_m
        self.point_in = nn.Linear(2, point_hidden)
        self.point_out = nn.Linear(point_hidden, hidden)
        self.q = nn.Linear(hidden, hidden)
        self.k = nn.Linear(hidden, hidden)
        self.v = nn.Linear(hidden, hidden)

    def hidden_points(self, goals_m: torch.Tensor) -> torch.Tensor:
        """(..., Hp) first MLP layer of goals (..., 2) metres."""
        return torch.relu(self.point_in(goals_m / self.coord_scale_m))

    def forward(self, ctx: Context, goals_m: torch.Tensor) -> torch.Tensor:
        """(B, K, H) features of goals (B, K, 2) metres, plain (unfolded) computation."""
        f = self.point_out(self.hidden_points(goals_m))
        scores = self.q(f) @ self.k(ctx.polylines).transpose(1, 2) / math.sqrt(f.shape[-1])
        scores = scores.masked_fill(~ctx.mask[:, None, :], float("-inf"))
        return f + torch.softmax(scores, dim=-1) @ self.v(ctx.polylines)


class Stage1Model(nn.Module):
    """DenseTNT stage 1: encoder and the lane, goal and completion heads."""

    def __init__(self, config: Stage1Config) -> None:
        super().__init__()
        self.config = config
        h = config.hidden
        self.encoder = VectorNet(config.layout.width, h, config.subgraph_layers, config.global_heads)
        self.lane_head = nn.Sequential(mlp_block(2 * h, h), nn.Linear(h, 1))
        self.goal_encoder = GoalEncoder(h, config.point_width, config.coord_scale_m)
        self.goal_hidden = nn.Linear(2 * h, config.head_width)
        self.goal_out = nn.Linear(config.head_width, 1)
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
        lanes = (
            to_padded(
                batch.polyline_is_lane[:, None].to(polylines.dtype),
                batch.polyline_sample,
                batch.polyline_slot,
                batch.num_samples,
                batch.max_polylines,
            )[..., 0]
            > 0
        )
        return Context(polylines, mask, lanes, polylines[:, 0])

    def lane_logits(self, ctx: Context) -> torch.Tensor:
        """(B, P) lane logits, MASKED_LOGIT where the slot is not a lane centerline."""
        target = ctx.target[:, None].expand_as(ctx.polylines)
        logits = self.lane_head(torch.cat([ctx.polylines, target], dim=-1))[..., 0]
        return logits.masked_fill(~ctx.lane_mask, MASKED_LOGIT)

    def goal_logits(self, ctx: Context, goals_m: torch.Tensor, goal_sample: torch.Tensor) -> torch.Tensor:
        """(G,) logits of flat goals (G, 2) metres owned by samples goal_sample (G,) (sorted).

        Works on a grid of per-sample chunks (num_chunks, chunk, .) and gathers only the final logits back.
        """
        enc, h, chunk = self.goal_encoder, self.config.hidden, self.config.goal_chunk
        w_e, w_t = self.goal_hidden.weight[:, :h], self.goal_hidden.weight[:, h:]
        keys, values = enc.k(ctx.polylines), enc.v(ctx.polylines)
        q_fold = enc.q.weight @ enc.point_out.weight  # q(F) = h1 q_fold^T + q_bias
        q_bias = enc.q.weight @ enc.point_out.bias + enc.q.bias
        key_table = (keys @ q_fold).transpose(1, 2) / math.sqrt(h)  # (B, Hp, P)
        key_bias = (keys @ q_bias / math.sqrt(h)).masked_fill(~ctx.mask, float("-inf"))  # (B, P)
        value_table = values @ w_e.T  # (B, P, Hg): A w_e^T = softmax(.) value_table
        sample_bias = ctx.target @ w_t.T + self.goal_hidden.bias + enc.point_out.bias @ w_e.T  # (B, Hg)
        pos, chunk_sample = chunk_layout(goal_sample, ctx.polylines.shape[0], chunk)
        grid = goals_m.new_zeros((len(chunk_sample) * chunk, 2)).index_copy(0, pos, goals_m)
        h1 = enc.hidden_points(grid.view(-1, chunk, 2))  # (n, C, Hp)
        scores = torch.baddbmm(
            key_bias.index_select(0, chunk_sample)[:, None, :], h1, key_table.index_select(0, chunk_sample)
        )
        direct = h1 @ (w_e @ enc.point_out.weight).T + sample_bias.index_select(0, chunk_sample)[:, None, :]
        hidden = torch.relu(
            torch.baddbmm(direct, torch.softmax(scores, dim=-1), value_table.index_select(0, chunk_sample))
        )
        return self.goal_out(hidden).view(-1).index_select(0, pos)

    def goal_logits_plain(self, ctx: Context, goals_m: torch.Tensor) -> torch.Tensor:
        """(B, K) logits of padded goals (B, K, 2) metres, computed the plain way (reference for tests)."""
        feats = self.goal_encoder(ctx, goals_m)
        target = ctx.target[:, None].expand_as(feats)
        return self.goal_out(torch.relu(self.goal_hidden(torch.cat([feats, target], dim=-1))))[..., 0]

    def complete(self, ctx: Context, goals_m: torch.Tensor) -> torch.Tensor:
        """(B, K, T, 2) trajectories (metres) ending near goals (B, K, 2) metres."""
        feats = self.goal_encoder(ctx, goals_m)
        target = ctx.target[:, None].expand_as(feats)
        out = self.completion(torch.cat([feats, target], dim=-1)) * self.config.coord_scale_m
        return out.view(*goals_m.shape[:2], self.config.future_steps, 2)

    def heads(self, ctx: Context, batch: Stage1Batch) -> Stage1Output:
        """Lane logits, logits of every goal, and the completion from the true endpoint (teacher forcing)."""
        trajectory = self.complete(ctx, batch.endpoint[:, None])[:, 0]
        return Stage1Output(
            self.lane_logits(ctx), self.goal_logits(ctx, batch.goals, batch.goal_sample), trajectory
        )

    def forward(self, batch: Stage1Batch) -> Stage1Output:
        """Training pass: `heads(encode(batch), batch)`."""
        return self.heads(self.encode(batch), batch)
