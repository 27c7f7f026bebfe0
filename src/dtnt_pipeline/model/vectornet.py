"""VectorNet sparse context encoder (Gao et al. 2020) on flat vectors.

Subgraph: MLP layers with max-pool (not self-attention). Each layer maps every vector, concatenated with the
max-pool over its polyline of the previous layer, to new features (Linear -> LayerNorm -> ReLU); the last
layer is hidden wide and its max-pool over the polyline is the polyline feature. The pools are flat segment
maxima over the vectors sorted by polyline (torch.segment_reduce), so no polyline is padded.

Global graph: one multi-head self-attention layer over each sample's polylines (padded to the batch's largest
polyline count, padded keys masked), with a residual connection and LayerNorm: L = LN(X + Attn(X)).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from dtnt_pipeline.model.segments import padding_mask, segment_max_nonneg, to_padded


def mlp_block(in_dim: int, out_dim: int) -> nn.Sequential:
    """Linear -> LayerNorm -> ReLU."""
    return nn.Sequential(nn.Linear(in_dim, out_dim), nn.LayerNorm(out_dim), nn.ReLU())


class SubGraphLayer(nn.Module):
    """One subgraph layer: relu(LN(W [x, pooled[polyline]] + b)), computed as W_x x + (W_p pooled)[polyline].

    Splitting the Linear over the concatenation is exact and applies W_p to P polyline rows instead of V
    vector rows.
    """

    def __init__(self, in_dim: int, pooled_dim: int, out_dim: int) -> None:
        super().__init__()
        self.vector = nn.Linear(in_dim, out_dim)
        self.pooled = nn.Linear(pooled_dim, out_dim, bias=False) if pooled_dim else None
        self.norm = nn.LayerNorm(out_dim)

    def forward(self, x: torch.Tensor, pooled: torch.Tensor | None, polyline: torch.Tensor) -> torch.Tensor:
        """x: (V, in_dim); pooled: (P, pooled_dim) or None; polyline: (V,). Returns (V, out_dim) >= 0."""
        y = self.vector(x)
        if self.pooled is not None and pooled is not None:
            y = y + self.pooled(pooled).index_select(0, polyline)
        return torch.relu(self.norm(y))


class SubGraph(nn.Module):
    """Polyline subgraph: (V, F) vector features -> (P, hidden) polyline features.

    Layers 1 .. n-1 give hidden/2 features per vector and see [own feature, polyline max-pool] of the layer
    before (VectorNet's concatenation); the last layer is hidden wide and its max-pool is the polyline
    feature.
    """

    def __init__(self, in_dim: int, hidden: int, layers: int) -> None:
        super().__init__()
        if hidden % 2 or layers < 1:
            raise ValueError(f"hidden must be even and layers >= 1, got {hidden}, {layers}")
        half = hidden // 2
        dims = [(in_dim, 0, half)] + [(half, half, half)] * (layers - 1)
        dims[-1] = (dims[-1][0], dims[-1][1], hidden)
        self.layers = nn.ModuleList([SubGraphLayer(*d) for d in dims])

    def forward(self, features: torch.Tensor, polyline: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """features: (V, F) sorted by polyline; polyline: (V,) int64 in [0, P); lengths: (P,) vectors per
        polyline. Returns (P, hidden)."""
        x, pooled = features, None
        for layer in self.layers:
            x = layer(x, pooled, polyline)
            pooled = segment_max_nonneg(x, lengths)
        assert pooled is not None
        return pooled


class MaskedAttention(nn.Module):
    """Multi-head scaled dot-product attention of queries (B, Nq, D) over keys (B, Nk, D) with a key mask."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim {dim} is not divisible by heads {heads}")
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.k = nn.Linear(dim, dim)
        self.v = nn.Linear(dim, dim)
        self.out = nn.Linear(dim, dim)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        return x.view(b, n, self.heads, d // self.heads).transpose(1, 2)

    def forward(self, queries: torch.Tensor, keys: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
        """queries: (B, Nq, D); keys: (B, Nk, D); key_mask: (B, Nk) bool (True = real). Returns (B, Nq, D)."""
        q, k, v = self._split(self.q(queries)), self._split(self.k(keys)), self._split(self.v(keys))
        scores = q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1])
        scores = scores.masked_fill(~key_mask[:, None, None, :], float("-inf"))
        mixed = torch.softmax(scores, dim=-1) @ v
        b, _, n, _ = mixed.shape
        return self.out(mixed.transpose(1, 2).reshape(b, n, -1))


class VectorNet(nn.Module):
    """Subgraph + global graph: flat vectors -> (B, P_max, hidden) polyline features L and their mask."""

    def __init__(self, in_dim: int, hidden: int, subgraph_layers: int, heads: int) -> None:
        super().__init__()
        self.subgraph = SubGraph(in_dim, hidden, subgraph_layers)
        self.attention = MaskedAttention(hidden, heads)
        self.norm = nn.LayerNorm(hidden)

    def forward(
        self,
        features: torch.Tensor,
        vector_polyline: torch.Tensor,
        polyline_lengths: torch.Tensor,
        polyline_sample: torch.Tensor,
        polyline_slot: torch.Tensor,
        polyline_offsets: torch.Tensor,
        max_polylines: int,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """features (V, F) and vector_polyline (V,) sorted by polyline; polyline_lengths (P,) vectors per
        polyline; polyline_sample/slot (P,); polyline_offsets (B + 1,).

        Returns L (B, max_polylines, hidden) (zeros in padded slots) and its mask (B, max_polylines) bool.
        """
        num_samples = len(polyline_offsets) - 1
        polylines = self.subgraph(features, vector_polyline, polyline_lengths)
        padded = to_padded(polylines, polyline_sample, polyline_slot, num_samples, max_polylines)
        mask = padding_mask(polyline_offsets.diff(), max_polylines)
        encoded = self.norm(padded + self.attention(padded, padded, mask))
        return encoded * mask[..., None], mask
