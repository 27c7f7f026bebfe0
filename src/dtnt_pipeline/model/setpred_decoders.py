"""The set predictor's two decoders: the paper's coordinate regressor and heads that choose among candidates.

Shapes: B samples, E encoded goals (the candidates), Hh heads, K goals per set, H hidden width; positions are
metres in the sample's normalised frame.

- `HeadDecoders` (decoder "regress", the paper's): Hh independent 2-layer MLPs on the pooled heatmap feature,
  each giving 2K coordinates (offsets from the anchor) and a confidence logit.
- `CandidateDecoder` (decoder "candidates"): the candidates are the heatmap's peaks, the `candidates` most
  probable encoded goals left by greedy non-maximum suppression at `radius_m` (as predict/nms.py: a goal
  strictly closer than the radius to a kept one is suppressed); Hh x K learned queries, each shifted by the
  pooled feature and refined by an MLP, score every peak (a dot product with a key of its attended feature,
  scaled by 1 / sqrt(H)); goal k of head h is the best-scoring peak plus an offset: a learned function of that
  peak's feature (where the heatmap mass lies around it) plus one of the query (the same for any peak). A set
  is a choice of K peaks, so it cannot fall between two modes the way an average of regressed coordinates can
  (issue 16); the offsets are sums of per-peak and per-query terms so that the training loss reads the offset
  at the label's peak from the forward pass alone (no second pass: DistributedDataParallel sees every
  parameter used in forward). Choosing among all E encoded goals instead of the peaks learned too slowly to be
  useful (docs/history.md, issue 16 section 3d).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from dtnt_pipeline.model import DECODERS
from dtnt_pipeline.model.precision import masked_logit

__all__ = ["DECODERS", "CandidateChoice", "CandidateDecoder", "HeadDecoders", "peak_indices"]


def _uniform_(tensor: torch.Tensor, fan_in: int) -> None:
    """nn.Linear's default initialisation U(-1/sqrt(fan_in), 1/sqrt(fan_in)), in place."""
    bound = 1.0 / math.sqrt(fan_in)
    nn.init.uniform_(tensor, -bound, bound)


class HeadDecoders(nn.Module):
    """Hh independent 2-layer MLPs H -> H -> out, evaluated together (batched matrix products)."""

    def __init__(self, heads: int, hidden: int, out: int) -> None:
        super().__init__()
        self.w1 = nn.Parameter(torch.empty(heads, hidden, hidden))
        self.b1 = nn.Parameter(torch.empty(heads, hidden))
        self.w2 = nn.Parameter(torch.empty(heads, hidden, out))
        self.b2 = nn.Parameter(torch.empty(heads, out))
        for p in (self.w1, self.b1, self.w2, self.b2):
            _uniform_(p, hidden)  # nn.Linear's default initialisation, per head

    def forward(self, pooled: torch.Tensor) -> torch.Tensor:
        """(B, Hh, out) from pooled features (B, H)."""
        hidden = torch.relu(torch.einsum("bi,nio->bno", pooled, self.w1) + self.b1)
        return torch.einsum("bni,nio->bno", hidden, self.w2) + self.b2


@dataclass
class CandidateChoice:
    """What the candidate decoder chose and what its loss needs.

    M candidates (the peaks): scores (B, Hh, K, M) logits (invalid candidates at the mask value); index
    (B, Hh, K) int64, the chosen candidates; positions (B, M, 2) metres (normalised frame); candidate_offset
    (B, M, 2) and query_offset (B, Hh, K, 2) metres, the two terms of a goal's offset from its candidate;
    mask (B, M), the valid candidates.
    """

    scores: torch.Tensor
    index: torch.Tensor
    positions: torch.Tensor
    candidate_offset: torch.Tensor
    query_offset: torch.Tensor
    mask: torch.Tensor

    def goals(self) -> torch.Tensor:
        """(B, Hh, K, 2) metres: the chosen candidates plus their offsets."""
        b, hh, k = self.index.shape
        placed = self.positions + self.candidate_offset  # (B, M, 2)
        flat = self.index.reshape(b, hh * k, 1).expand(-1, -1, 2)
        return placed.gather(1, flat).reshape(b, hh, k, 2) + self.query_offset

    def map(self, convert: Callable[[torch.Tensor], torch.Tensor]) -> CandidateChoice:
        """The same choice with `convert` applied to its float tensors (e.g. precision.at_least_fp32)."""
        return CandidateChoice(convert(self.scores), self.index, convert(self.positions),
                               convert(self.candidate_offset), convert(self.query_offset), self.mask)  # fmt: skip


def peak_indices(
    positions: torch.Tensor, log_probs: torch.Tensor, mask: torch.Tensor, count: int, radius_m: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Greedy NMS peaks: indices (B, count) int64 into the E goals and their validity (B, count) bool.

    positions (B, E, 2) metres; log_probs, mask (B, E). Takes the most probable remaining goal (lower index on
    ties), suppresses every goal strictly closer than radius_m to it, `count` times; slots after the goals run
    out are invalid (index 0). No gradient flows (indices only).
    """
    with torch.no_grad():
        score = log_probs.float().masked_fill(~mask, float("-inf"))
        rows = torch.arange(len(score), device=score.device)
        picks, valid = [], []
        for _ in range(count):
            best = score.argmax(dim=1)
            ok = torch.isfinite(score[rows, best])
            picks.append(torch.where(ok, best, torch.zeros_like(best)))
            valid.append(ok)
            near = (positions - positions[rows, best][:, None]).square().sum(-1) < radius_m**2
            score = score.masked_fill(near | ~ok[:, None], float("-inf"))
        return torch.stack(picks, dim=1), torch.stack(valid, dim=1)


class CandidateDecoder(nn.Module):
    """Hh x K queries choosing among the encoded goals, offsets from the chosen ones, and Hh confidences."""

    def __init__(self, heads: int, k: int, hidden: int, candidates: int = 32, radius_m: float = 1.5) -> None:
        super().__init__()
        self.count, self.radius_m = candidates, radius_m
        self.queries = nn.Parameter(torch.randn(heads, k, hidden))
        self.context = nn.Linear(hidden, hidden)
        self.refine = nn.Sequential(nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, hidden))
        self.key = nn.Linear(hidden, hidden)
        self.candidate_offset = nn.Sequential(nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 2))
        self.query_offset = nn.Linear(hidden, 2)
        self.confidence = HeadDecoders(heads, hidden, 1)

    def forward(
        self, features: torch.Tensor, pooled: torch.Tensor, positions: torch.Tensor, inputs_mask: torch.Tensor,
        log_probs: torch.Tensor,
    ) -> tuple[CandidateChoice, torch.Tensor]:  # fmt: skip
        """The choice among the peaks and head logits (B, Hh) from per-goal features (B, E, H), pooled (B, H),
        positions (B, E, 2) metres, inputs_mask (B, E) (True: a real goal) and log_probs (B, E)."""
        index, mask = peak_indices(positions, log_probs, inputs_mask, self.count, self.radius_m)
        at = index[..., None]
        features = features.gather(1, at.expand(-1, -1, features.shape[-1]))  # (B, M, H)
        positions = positions.gather(1, at.expand(-1, -1, 2))
        query = self.refine(self.queries[None] + self.context(pooled)[:, None, None])  # (B, Hh, K, H)
        keys = self.key(features)
        scores = torch.einsum("bnkh,bmh->bnkm", query, keys) / math.sqrt(keys.shape[-1])
        scores = scores.masked_fill(~mask[:, None, None, :], masked_logit(scores.dtype))
        choice = CandidateChoice(
            scores=scores, index=scores.argmax(dim=-1), positions=positions,
            candidate_offset=self.candidate_offset(features), query_offset=self.query_offset(query), mask=mask,
        )  # fmt: skip
        return choice, self.confidence(pooled)[..., 0]
