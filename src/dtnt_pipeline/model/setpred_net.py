"""The DenseTNT goal set predictor (stage 2, the online model): heatmap -> N candidate goal sets + confidences.

Shapes: B samples, N heatmap goals per sample (padded), E <= max_goals encoded goals, Hh heads, K goals per set,
H hidden width. Coordinates are metres in the sample's normalised frame.

- Inputs (`encoder_inputs`): the goals with probability >= min_prob (1e-5), at most `max_goals` of them (the
  most probable, lower index first on ties), as offsets from the most probable goal (the anchor), with log p.
- Point features: a 2-layer MLP on (dx / coord_scale_m, dy / coord_scale_m, log p / log_prob_scale).
- Heatmap encoder, shared by the heads: one self-attention layer (residual) over the sample's goals, then a
  max-pool over them. Padded goals are masked out of the attention keys and of the pool.
- Decoder (config.decoder, model/setpred_decoders.py): "regress", the paper's: Hh independent 2-layer MLP
  decoders, each giving 2K + 1 values: K goals (offsets from the anchor, times coord_scale_m) and a confidence
  logit; or "candidates": Hh x K queries that each choose one of the heatmap's peaks (trained with
  cross-entropy on the peak nearest its label) and add an offset to it. Softmax over the heads gives the confidences.
Inference picks the most confident head (or, model/setpred_heads.py, the head best on the heatmap).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as fn

from dtnt_pipeline.bounds import check_fields
from dtnt_pipeline.model import CONFIDENCES
from dtnt_pipeline.model.setpred_decoders import DECODERS, CandidateChoice, CandidateDecoder, HeadDecoders

COVERAGE_RADIUS_M = 2.0  # the miss threshold: the soft coverage counts the mass within it
COVERAGE_SOFTNESS_M = 0.5  # width of the sigmoid edge at the radius


@dataclass(frozen=True)
class SetPredictorConfig:
    """Hyper-parameters (paper: 12 heads, K = 6, hidden 128, goals with h >= 1e-5).

    max_goals bounds the encoder's input: the most probable goals above min_prob, at most this many (the
    self-attention costs max_goals^2 per sample; see docs/bench/predict.md for the probability mass dropped).
    decoder: "regress" (the paper's) or "candidates" (model/setpred_decoders.py: each goal chooses one of the
    heatmap's `candidates` peaks, NMS at `candidate_radius_m`, and an offset from it).
    confidence: "logit" (the paper's) or "coverage" (`soft_coverage`: each head's logit plus a learned multiple
    of the encoded heatmap mass its own set covers; issue 25 part 2).
    """

    heads: int = 12
    k: int = 6
    hidden: int = 128
    max_goals: int = 512
    min_prob: float = 1e-5
    coord_scale_m: float = 10.0
    log_prob_scale: float = 10.0
    decoder: str = "regress"
    candidates: int = 32
    candidate_radius_m: float = 1.5
    confidence: str = "logit"

    def __post_init__(self) -> None:
        check_fields(self)
        if self.decoder not in DECODERS:
            raise ValueError(f"decoder must be one of {DECODERS}, got {self.decoder!r}")
        if self.confidence not in CONFIDENCES:
            raise ValueError(f"confidence must be one of {CONFIDENCES}, got {self.confidence!r}")


@dataclass
class EncoderInputs:
    """Padded encoder inputs: offsets (B, E, 2) metres from anchor (B, 2) metres, log_probs (B, E), mask (B, E)."""

    offsets: torch.Tensor
    log_probs: torch.Tensor
    mask: torch.Tensor
    anchor: torch.Tensor


@dataclass
class SetPrediction:
    """goals (B, Hh, K, 2) metres (normalised frame), head logits (B, Hh) and, from the candidate decoder, its
    choice (what its loss needs)."""

    goals: torch.Tensor
    logits: torch.Tensor
    choice: CandidateChoice | None = None

    def map(self, convert: Callable[[torch.Tensor], torch.Tensor]) -> SetPrediction:
        """The same prediction with `convert` applied to its float tensors (e.g. precision.at_least_fp32)."""
        choice = self.choice.map(convert) if self.choice is not None else None
        return SetPrediction(convert(self.goals), convert(self.logits), choice)

    def best_head(self) -> torch.Tensor:
        """(B,) int64 index of the most confident head (first on ties)."""
        return torch.argmax(self.logits, dim=1)

    def selected(self) -> torch.Tensor:
        """(B, K, 2) metres: the goal set of the most confident head."""
        index = self.best_head()
        return self.goals[torch.arange(len(index), device=index.device), index]

    def confidences(self) -> torch.Tensor:
        """(B, Hh) softmax of the head logits."""
        return torch.softmax(self.logits, dim=1)


def soft_coverage(goal_sets: torch.Tensor, inputs: EncoderInputs) -> torch.Tensor:
    """(B, Hh) encoded heatmap mass each set (B, Hh, K, 2) metres covers: sum over the encoded goals of their
    probability (renormalised over the encoded ones) times sigmoid((2 m - distance to the nearest goal of the
    set) / 0.5 m); padded goals count nothing."""
    positions = inputs.anchor[:, None, :] + inputs.offsets  # (B, E, 2)
    b, hh, k, _ = goal_sets.shape
    dist = torch.cdist(goal_sets.reshape(b, hh * k, 2), positions).reshape(b, hh, k, -1).amin(dim=2)
    weight = torch.where(inputs.mask, inputs.log_probs.exp(), torch.zeros_like(inputs.log_probs))
    weight = weight / weight.sum(dim=1, keepdim=True).clamp_min(1e-30)
    near = torch.sigmoid((COVERAGE_RADIUS_M - dist) / COVERAGE_SOFTNESS_M)
    return (near * weight[:, None, :]).sum(dim=2)


def encoder_inputs(
    goals: torch.Tensor, probs: torch.Tensor, mask: torch.Tensor, config: SetPredictorConfig
) -> EncoderInputs:
    """Select and normalise the encoder's goals from padded heatmaps (no per-sample loop).

    goals: (B, N, 2) metres; probs: (B, N) (any scale; compared with min_prob as given); mask: (B, N) bool, real
    goals. Keeps goals with p >= min_prob, the most probable first (stable: lower index wins ties), at most
    max_goals; the most probable goal of a sample is always kept when it has any goal. E = min(N, max_goals).
    """
    score = torch.where(mask, probs, torch.full_like(probs, -1.0))
    order = torch.sort(score, dim=1, descending=True, stable=True).indices[:, : config.max_goals]
    top = score.gather(1, order)
    keep = top >= config.min_prob
    keep[:, 0] = mask.any(dim=1) if mask.shape[1] else keep[:, 0]
    picked = goals.gather(1, order[..., None].expand(-1, -1, 2))
    anchor = picked[:, 0] if picked.shape[1] else goals.new_zeros((goals.shape[0], 2))
    offsets = torch.where(keep[..., None], picked - anchor[:, None], torch.zeros_like(picked))
    log_probs = torch.where(keep, top.clamp_min(config.min_prob).log(), torch.zeros_like(top))
    return EncoderInputs(offsets, log_probs, keep, anchor)


class GoalSetPredictor(nn.Module):
    """Heatmap encoder (point MLP, one self-attention layer, max-pool) and the goal-set decoder."""

    def __init__(self, config: SetPredictorConfig) -> None:
        super().__init__()
        self.config = config
        h = config.hidden
        self.point = nn.Sequential(nn.Linear(3, h), nn.ReLU(), nn.Linear(h, h))
        self.qkv = nn.Linear(h, 3 * h)
        if config.decoder == "candidates":
            self.candidates = CandidateDecoder(config.heads, config.k, h, config.candidates,
                                               config.candidate_radius_m)  # fmt: skip
        else:
            self.decoders = HeadDecoders(config.heads, h, 2 * config.k + 1)
        if config.confidence == "coverage":
            self.coverage_scale = nn.Parameter(torch.tensor(10.0))  # logit units per unit of covered mass

    def encode_goals(self, inputs: EncoderInputs) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-goal features (B, E, H) after the self-attention and their max-pool (B, H); padded goals take
        no part."""
        c = self.config
        x = torch.cat([inputs.offsets / c.coord_scale_m, (inputs.log_probs / c.log_prob_scale)[..., None]], -1)
        feats = self.point(x)
        q, k, v = self.qkv(feats)[:, None].chunk(3, dim=-1)  # (B, 1, E, H): the fused CPU attention kernel
        attended = fn.scaled_dot_product_attention(q, k, v, attn_mask=inputs.mask[:, None, None, :])
        out = feats + attended[:, 0]
        return out, out.masked_fill(~inputs.mask[..., None], float("-inf")).amax(dim=1)

    def encode(self, inputs: EncoderInputs) -> torch.Tensor:
        """(B, H) pooled heatmap feature; padded goals take no part."""
        return self.encode_goals(inputs)[1]

    def forward(self, inputs: EncoderInputs) -> SetPrediction:
        """Goal sets (B, Hh, K, 2) metres, absolute in the normalised frame, and head logits (B, Hh)."""
        c = self.config
        if c.decoder == "candidates":
            features, pooled = self.encode_goals(inputs)
            positions = inputs.anchor[:, None, :] + inputs.offsets
            choice, logits = self.candidates(features, pooled, positions, inputs.mask, inputs.log_probs)
            return self._confident(SetPrediction(goals=choice.goals(), logits=logits, choice=choice), inputs)
        raw = self.decoders(self.encode(inputs))
        offsets = raw[..., : 2 * c.k].reshape(raw.shape[0], c.heads, c.k, 2) * c.coord_scale_m
        prediction = SetPrediction(goals=inputs.anchor[:, None, None, :] + offsets, logits=raw[..., 2 * c.k])
        return self._confident(prediction, inputs)

    def _confident(self, prediction: SetPrediction, inputs: EncoderInputs) -> SetPrediction:
        """The prediction with its confidence logits (config.confidence): as decoded, or plus the learned
        multiple of each head's soft coverage (its goals detached: L_head trains the confidence only)."""
        if self.config.confidence != "coverage":
            return prediction
        cover = soft_coverage(prediction.goals.detach(), inputs)
        logits = prediction.logits + self.coverage_scale * cover.to(prediction.logits.dtype)
        return SetPrediction(prediction.goals, logits, prediction.choice)

    def predict(self, goals: torch.Tensor, probs: torch.Tensor, mask: torch.Tensor) -> SetPrediction:
        """`forward(encoder_inputs(...))` from padded heatmaps: goals (B, N, 2) m, probs (B, N), mask (B, N)."""
        return self(encoder_inputs(goals, probs, mask, self.config))


def set_loss(prediction: SetPrediction, best_head: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """(B,) L_set of the best head (B,) int64 against its matched labels (B, K, 2) metres (label k already
    assigned to goal k).

    Regressed sets (the paper's): the sum over the K goals of the L1 distance (metres) to their labels.
    Chosen sets (`prediction.choice`): per goal, the cross-entropy (nats) of its scores with the real candidate
    nearest its label as target, plus the L1 distance (metres) from that candidate plus its offset to the label.
    """
    rows = torch.arange(len(best_head), device=best_head.device)
    if prediction.choice is None:
        return (prediction.goals[rows, best_head] - labels).abs().sum(dim=(1, 2))
    choice = prediction.choice
    far = torch.cdist(labels.to(choice.positions.dtype), choice.positions)  # (B, K, E)
    target = far.masked_fill(~choice.mask[:, None, :], float("inf")).argmin(dim=2)  # (B, K)
    scores = choice.scores[rows, best_head]  # (B, K, E)
    nats = fn.cross_entropy(scores.flatten(0, 1), target.flatten(), reduction="none").view(target.shape)
    at = target[..., None].expand(-1, -1, 2)
    placed = (choice.positions.gather(1, at) + choice.candidate_offset.gather(1, at)
              + choice.query_offset[rows, best_head])  # fmt: skip
    return nats.sum(dim=1) + (placed - labels).abs().sum(dim=(1, 2))


def head_loss(
    prediction: SetPrediction, best_head: torch.Tensor, costs: torch.Tensor | None = None, temperature: float = 0.0
) -> torch.Tensor:
    """(B,) L_head: cross-entropy (nats) of the softmax over the heads with the best head (B,) as target (the
    paper's), or, with temperature > 0 and every head's expected cost (B, Hh), with the soft target
    softmax(-cost / temperature) over the heads (heads almost as good as the best are not pushed down)."""
    if temperature <= 0.0 or costs is None:
        return fn.cross_entropy(prediction.logits, best_head, reduction="none")
    target = torch.softmax(-costs.to(prediction.logits.dtype) / temperature, dim=1)
    return -(target * torch.log_softmax(prediction.logits, dim=1)).sum(dim=1)
