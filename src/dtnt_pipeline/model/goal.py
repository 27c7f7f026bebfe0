"""Dense goal encoding and scoring (paper section 3.2), plain and folded.

Goal feature: F = point_out(relu(point_in(xy / coord_scale))), A = softmax((F W_Q)(L W_K)^T / sqrt(H)) (L W_V),
E = F + A. Score: g([E, L_target]) = out(relu(hidden([E, L_target]))), one logit per goal.

`GoalScorer.folded` evaluates exactly the same function for every candidate of a batch, but with the linear
maps folded into per-sample tables: scores = h1 (K q_fold)^T + K q_bias and A W_e^T = softmax(.) (V W_e^T),
where h1 = relu(point_in(xy)). Per goal that costs Hp*P + P*Hg + Hp*Hg multiply-adds instead of
2*H*H + 2*P*H + H*Hg. Goals sit in per-sample chunks (chunk_layout) and chunks are grouped by their sample's
polyline count (key_buckets), so neither goals nor keys are padded to the batch's largest sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from dtnt_pipeline.model.context import Context
from dtnt_pipeline.model.goal_layout import GoalLayout
from dtnt_pipeline.model.segments import chunk_layout, key_buckets

# Attention weights below this are set to 0 (a relative change far below float32 resolution) so that the
# backward pass and the products with the values never meet denormal floats, whose arithmetic is ~10-100x
# slower on x86 CPUs (torch.set_flush_denormal does not reach torch's existing worker threads).
PRUNE_WEIGHT = 1e-13


class _PrunedSoftmax(torch.autograd.Function):
    """softmax over the last dim with weights below PRUNE_WEIGHT set to 0; backward treats the pruning as
    the identity (the gradient of the softmax at the pruned weights)."""

    @staticmethod
    def forward(ctx: Any, scores: torch.Tensor) -> torch.Tensor:
        """(..., P) pruned softmax weights of scores (..., P)."""
        weights = torch.threshold(torch.softmax(scores, dim=-1), PRUNE_WEIGHT, 0.0)
        ctx.save_for_backward(weights)
        return weights

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        """Softmax gradient at the kept weights: w * (grad - sum(w * grad))."""
        (weights,) = ctx.saved_tensors
        return torch._softmax_backward_data(grad, weights, -1, weights.dtype)


def pruned_softmax(scores: torch.Tensor) -> torch.Tensor:
    """(..., P) softmax of scores (..., P) (-inf for padded keys) with weights < PRUNE_WEIGHT set to 0."""
    return _PrunedSoftmax.apply(scores)


class GoalEncoder(nn.Module):
    """Goal features E = F + A from goal coordinates and the context."""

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
        """(B, K, H) features of goals (B, K, 2) metres (plain computation)."""
        f = self.point_out(self.hidden_points(goals_m))
        scores = self.q(f) @ self.k(ctx.polylines).transpose(1, 2) / math.sqrt(f.shape[-1])
        scores = scores.masked_fill(~ctx.mask[:, None, :], float("-inf"))
        return f + pruned_softmax(scores) @ self.v(ctx.polylines)


@dataclass
class _Tables:
    """Per-sample folded tables: keys (B, Hp, P), key_bias (B, P) (-inf on padding), values (B, P, Hg),
    sample_bias (B, Hg); direct (Hg, Hp) maps h1 straight to the head's hidden layer."""

    keys: torch.Tensor
    key_bias: torch.Tensor
    values: torch.Tensor
    sample_bias: torch.Tensor
    direct: torch.Tensor


class GoalScorer(nn.Module):
    """g([E, L_target]): a 2-layer MLP giving one logit per goal."""

    def __init__(self, hidden: int, head_hidden: int) -> None:
        super().__init__()
        self.hidden = nn.Linear(2 * hidden, head_hidden)
        self.out = nn.Linear(head_hidden, 1)

    def plain(self, feats: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """(B, K) logits of goal features feats (B, K, H) given the target features (B, H)."""
        both = torch.cat([feats, target[:, None].expand_as(feats)], dim=-1)
        return self.out(torch.relu(self.hidden(both)))[..., 0]

    def _tables(self, enc: GoalEncoder, ctx: Context) -> _Tables:
        h = ctx.polylines.shape[-1]
        w_e, w_t = self.hidden.weight[:, :h], self.hidden.weight[:, h:]
        keys = enc.k(ctx.polylines)
        q_fold = enc.q.weight @ enc.point_out.weight  # q(F) = h1 q_fold^T + q_bias
        q_bias = enc.q.weight @ enc.point_out.bias + enc.q.bias
        return _Tables(
            keys=(keys @ q_fold).transpose(1, 2) / math.sqrt(h),
            key_bias=(keys @ q_bias / math.sqrt(h)).masked_fill(~ctx.mask, float("-inf")),
            values=enc.v(ctx.polylines) @ w_e.T,
            sample_bias=ctx.target @ w_t.T + self.hidden.bias + enc.point_out.bias @ w_e.T,
            direct=w_e @ enc.point_out.weight,
        )

    def _chunk_logits(
        self, enc: GoalEncoder, t: _Tables, xy: torch.Tensor, sample: torch.Tensor, width: int
    ) -> torch.Tensor:
        """(n, C) logits of chunks of goals xy (n, C, 2) of samples `sample` (n,) seeing `width` keys."""
        h1 = enc.hidden_points(xy)
        scores = torch.baddbmm(
            t.key_bias[:, :width].index_select(0, sample)[:, None, :],
            h1,
            t.keys[:, :, :width].index_select(0, sample),
        )
        weights = pruned_softmax(scores)
        direct = h1 @ t.direct.T + t.sample_bias.index_select(0, sample)[:, None, :]
        mixed = torch.baddbmm(direct, weights, t.values[:, :width].index_select(0, sample))
        return (torch.relu(mixed) @ self.out.weight[0]) + self.out.bias[0]

    def folded(
        self,
        enc: GoalEncoder,
        ctx: Context,
        goals_m: torch.Tensor,
        goal_sample: torch.Tensor,
        chunk: int,
        buckets: int = 3,
        layout: GoalLayout | None = None,
    ) -> torch.Tensor:
        """(G,) logits of flat goals (G, 2) metres of samples goal_sample (G,) (sorted); equals `plain`.

        chunk: goals per chunk; buckets: groups of chunks padded to their own key counts (speed only); layout:
        the same layout made on the host for these goals (model/goal_layout.py; no host sync), else it is
        computed here from the device tensors.
        """
        t = self._tables(enc, ctx)
        if layout is not None:
            pos, chunk_sample, groups = layout.position, layout.chunk_sample, layout.groups
        else:
            pos, chunk_sample = chunk_layout(goal_sample, ctx.polylines.shape[0], chunk)
            groups = key_buckets(ctx.mask.sum(1).index_select(0, chunk_sample), buckets)
        xy = goals_m.new_zeros((len(chunk_sample) * chunk, 2)).index_copy(0, pos, goals_m).view(-1, chunk, 2)
        logits = goals_m.new_zeros((len(chunk_sample), chunk))
        for ids, width in groups:
            sample = chunk_sample.index_select(0, ids)
            logits = logits.index_copy(0, ids, self._chunk_logits(enc, t, xy.index_select(0, ids), sample, width))
        return logits.view(-1).index_select(0, pos)
