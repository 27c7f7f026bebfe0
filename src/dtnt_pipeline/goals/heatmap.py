"""The goal heatmap: the one type every stage passes a heatmap in (stage 1's output over the goal candidates).

A heatmap is a sample's stored goal candidates with their stage-1 probabilities (the heatmaps stage's cells,
`schemas/heatmaps.py`). Made in one place from stage-1 output (`dataset/stage1_heatmaps.build_heatmaps`: the
heatmaps stage and `dtnt predict` / `dtnt ablation`) and read in one place from WORK/heatmaps
(`dataset/heatmap_stage.py`: train-setpred, pseudo-label's optimiser, viz), so the set predictor sees the same
heatmap at training and at prediction.

- `Heatmap`: one sample: goals (N, 2) float64 metres (normalised frame), probs (N,) float64.
- `HeatmapBatch`: B samples, two views of the same cells:
  ragged (host numpy): offsets (B + 1,) int64, flat_goals (G, 2) float32 metres, flat_probs (G,) float32,
  sample b's cells at offsets[b]:offsets[b + 1];
  padded (torch, on `device`): goals (B, N, 2) float32 metres, probs (B, N) float32, mask (B, N) bool, N the
  largest count, each sample's cells first in their ragged order, then padding (0, mask False).
  The padded view is made from the ragged one by `pad_ragged` on first use (torch is imported then, so that
  reading heatmaps for a figure does not load torch).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

if TYPE_CHECKING:
    import torch


class Heatmap(NamedTuple):
    """One sample's heatmap: goals (N, 2) float64 metres, normalised frame; probs (N,) float64 (the stored
    stage-1 probabilities, not renormalised)."""

    goals: np.ndarray
    probs: np.ndarray


def pad_ragged(offsets: np.ndarray, values: np.ndarray, fill: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(B, N_max, ...) padded copy of ragged `values` (G, ...) with `offsets` (B + 1,), and its (B, N_max) mask."""
    counts = np.diff(offsets)
    width = int(counts.max(initial=0))
    row = np.repeat(np.arange(len(counts)), counts)
    slot = np.arange(len(values)) - offsets[row]
    out = np.full((len(counts), width, *values.shape[1:]), fill, dtype=values.dtype)
    out[row, slot] = values
    mask = np.zeros((len(counts), width), dtype=bool)
    mask[row, slot] = True
    return out, mask


@dataclass(frozen=True)
class PaddedHeatmaps:
    """The padded view: goals (B, N, 2) float32 metres, probs (B, N) float32, mask (B, N) bool (torch)."""

    goals: torch.Tensor
    probs: torch.Tensor
    mask: torch.Tensor


@dataclass(frozen=True, eq=False)
class HeatmapBatch:
    """B heatmaps (see the module docstring for the two views).

    sample_ids (B,); offsets (B + 1,) int64; flat_goals (G, 2) float32 metres; flat_probs (G,) float32;
    labels: the offline pseudo-labels (B, K, 2) float32 metres (NaN where missing) when read with them, else
    None; device: where the padded view (and labels) live.
    """

    sample_ids: list[str]
    offsets: np.ndarray
    flat_goals: np.ndarray
    flat_probs: np.ndarray
    labels: torch.Tensor | None = None
    device: Any = field(default="cpu")

    @classmethod
    def from_heatmaps(cls, sample_ids: list[str], heatmaps: list[tuple[np.ndarray, np.ndarray]]) -> HeatmapBatch:
        """The batch of per-sample (goals (N_b, 2) metres, probs (N_b,)) heatmaps (stored as float32)."""
        counts = [len(p) for _, p in heatmaps]
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        goals = [np.asarray(g, dtype=np.float32).reshape(-1, 2) for g, _ in heatmaps]
        probs = [np.asarray(p, dtype=np.float32).ravel() for _, p in heatmaps]
        flat_goals = np.concatenate(goals) if goals else np.zeros((0, 2), np.float32)
        flat_probs = np.concatenate(probs) if probs else np.zeros(0, np.float32)
        return cls(list(sample_ids), offsets, flat_goals, flat_probs)

    @classmethod
    def from_padded(
        cls, sample_ids: list[str], goals: torch.Tensor, probs: torch.Tensor, mask: torch.Tensor
    ) -> HeatmapBatch:
        """The batch of padded heatmaps: goals (B, N, 2) metres, probs (B, N), mask (B, N) bool, real cells; the
        cells where mask is True, in their order (on the tensors' device)."""
        keep = mask.cpu().numpy().astype(bool)
        offsets = np.concatenate([[0], np.cumsum(keep.sum(axis=1))]).astype(np.int64)
        flat_goals = goals.detach().cpu().numpy().astype(np.float32)[keep].reshape(-1, 2)
        flat_probs = probs.detach().cpu().numpy().astype(np.float32)[keep]
        return cls(list(sample_ids), offsets, flat_goals, flat_probs, device=goals.device)

    @property
    def num_samples(self) -> int:
        """B."""
        return len(self.sample_ids)

    def heatmap(self, b: int) -> Heatmap:
        """Sample b's heatmap (goals (N_b, 2) float64 metres, probs (N_b,) float64): the one per-sample accessor."""
        lo, hi = self.offsets[b], self.offsets[b + 1]
        return Heatmap(self.flat_goals[lo:hi].astype(np.float64), self.flat_probs[lo:hi].astype(np.float64))

    def on_host(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The padded view on the host: goals (B, N, 2) float64 metres, probs (B, N) float64, mask (B, N) bool."""
        goals, mask = pad_ragged(self.offsets, self.flat_goals)
        probs, _ = pad_ragged(self.offsets, self.flat_probs)
        return goals.astype(np.float64), probs.astype(np.float64), mask

    @functools.cached_property
    def padded(self) -> PaddedHeatmaps:
        """The padded view on `device` (made once, from the ragged view by `pad_ragged`)."""
        import torch

        goals, mask = pad_ragged(self.offsets, self.flat_goals)
        probs, _ = pad_ragged(self.offsets, self.flat_probs)
        return PaddedHeatmaps(*(torch.from_numpy(a).to(self.device) for a in (goals, probs, mask)))

    @property
    def goals(self) -> torch.Tensor:
        """(B, N, 2) float32 metres, padded."""
        return self.padded.goals

    @property
    def probs(self) -> torch.Tensor:
        """(B, N) float32, padded with 0."""
        return self.padded.probs

    @property
    def mask(self) -> torch.Tensor:
        """(B, N) bool: the real cells of the padded view."""
        return self.padded.mask

    def to(self, device: Any) -> HeatmapBatch:
        """This batch with its padded view (made again) and labels on `device` (the ragged view stays)."""
        labels = self.labels.to(device) if self.labels is not None else None
        return replace(self, labels=labels, device=device)
