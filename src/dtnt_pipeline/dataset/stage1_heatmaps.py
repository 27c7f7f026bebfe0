"""The one builder of heatmaps from stage-1 output: the heatmaps stage (`dtnt pseudo-label`) stores what it
returns and `dtnt predict` / `dtnt ablation` select goals from it, so the set predictor's input at prediction
is, cell for cell, what train-setpred reads back from WORK/heatmaps.

A sample's stored cells: its candidates at or above the cut-off (`min_prob` per 1 m^2 scaled by the cell area,
`optimize.settings.cell_cutoff`), and always its most probable ones until they hold STORED_MASS (99.9%) of the
probability (`optimize.objective.kept_cells`, float64); the stored probabilities are not renormalised.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch

from dtnt_pipeline.goals.heatmap import HeatmapBatch
from dtnt_pipeline.model.batch import Stage1Batch
from dtnt_pipeline.optimize.objective import kept_cells

STORED_MASS = 0.999  # a heatmap always stores its most probable candidates until they hold this share


def stored_cells(probs: np.ndarray, cutoff: float) -> np.ndarray:
    """(N,) bool candidates a sample's heatmap stores: probability (N,) at or above `cutoff` (already scaled by
    the cell area), and the most probable ones until STORED_MASS of the probability is stored."""
    p = np.asarray(probs, dtype=np.float64)
    return kept_cells(p, cutoff, 1.0, keep_mass=STORED_MASS) if len(p) else np.zeros(0, bool)


def build_heatmaps(batch: Stage1Batch, probs: torch.Tensor, cutoff: float) -> HeatmapBatch:
    """The stored heatmaps of a stage-1 batch: `probs` (G,) the model's lane-filtered probabilities of the
    batch's candidates (`model.inference.heatmap_tensors(...).probs`, 0 off the kept lanes), `cutoff` the
    probability cut-off of one cell (see the module docstring).

    The cells keep the candidates' order; the ragged view is copied to the host once, the padded view is made
    on the batch's device when first used. Samples without candidates get an empty heatmap.
    """
    goals = batch.goals.detach().cpu().numpy().astype(np.float32)
    host = probs.detach().float().cpu().numpy()
    offsets = batch.goal_offsets.cpu().numpy()
    keep = np.zeros(len(host), dtype=bool)
    counts = np.zeros(len(offsets) - 1, dtype=np.int64)
    for b, (lo, hi) in enumerate(itertools.pairwise(offsets)):
        keep[lo:hi] = stored_cells(host[lo:hi], cutoff)
        counts[b] = keep[lo:hi].sum()
    stored = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return HeatmapBatch(list(batch.sample_ids), stored, goals[keep], host[keep], device=batch.goals.device)
