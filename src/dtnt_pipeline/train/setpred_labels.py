"""Stage-2 training targets: each head's expected error, the best head, its pseudo-label and the matching.

The expected error is the offline optimiser's objective (optimize.objective): mr_weight * E[miss] +
(1 - mr_weight) * E[minFDE] over the heatmap (cells with h >= 1e-3, each split into 3 x 3 sub-goals; the cell
is the objective's cell_size_m, the goals' lattice spacing), so the online model is trained towards what the
optimiser minimises. Per sample: numpy over all heads at once, then
the neighbourhood search for the best head only: a chain of Algorithm 1's steps (optimize.neighbourhood_search,
`search` "chain") or the authors' independent perturbations of the head's set (optimize.perturbation_search,
"independent"), with a step of step_m * step_decay^epoch metres. Label sources: the neighbourhood label, the
offline optimum (WORK/pseudo_labels), or per sample the better of the two ("best").
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from dtnt_pipeline.dataset.heatmap_sets import HeatmapBatch
from dtnt_pipeline.optimize.api import neighbourhood_search, perturbation_search
from dtnt_pipeline.optimize.objective import PreparedHeatmap, prepare_for
from dtnt_pipeline.optimize.settings import Objective
from dtnt_pipeline.train import LABEL_SEARCHES, LABEL_SOURCES

# the share of goals each perturbation moves: Algorithm 1's (the chain) and the authors' label search's
MOVE_PROB = {"chain": 0.3, "independent": 0.5}


@dataclass
class Targets:
    """Per sample: best head (B,) int64, label sets (B, K, 2) float32 metres, costs (B,) of the best head's
    set and of the label (the label's is NaN for offline labels until evaluated); every head's cost (B, Hh)."""

    best_head: np.ndarray
    labels: np.ndarray
    head_cost: np.ndarray
    label_cost: np.ndarray
    costs: np.ndarray | None = None


def _prepared(batch: HeatmapBatch, b: int, objective: Objective) -> PreparedHeatmap:
    return prepare_for(*batch.heatmap(b), objective)


def head_costs(goal_sets: np.ndarray, batch: HeatmapBatch, objective: Objective) -> np.ndarray:
    """(B, Hh) expected cost of every head's set (B, Hh, K, 2) metres on each sample's whole heatmap (the mass
    the cut-off drops counted as missed, as in every reported figure: `PreparedHeatmap.report_many`)."""
    costs = np.empty(goal_sets.shape[:2])
    for b in range(batch.num_samples):
        miss, fde = _prepared(batch, b, objective).report_many(goal_sets[b], objective.miss_threshold_m)
        costs[b] = objective.mr_weight * miss + (1.0 - objective.mr_weight) * fde
    return costs


def set_errors(goal_sets: np.ndarray, batch: HeatmapBatch, objective: Objective) -> tuple[np.ndarray, np.ndarray]:
    """Expected miss rate (B,) and minFDE (B,) metres of one set per sample (B, K, 2) over the whole heatmap;
    NaN rows give NaN."""
    miss, fde = np.full(len(goal_sets), np.nan), np.full(len(goal_sets), np.nan)
    for b in range(batch.num_samples):
        if not np.isfinite(goal_sets[b]).all():
            continue
        m, f = _prepared(batch, b, objective).report_many(goal_sets[b][None], objective.miss_threshold_m)
        miss[b], fde[b] = m[0], f[0]
    return miss, fde


def sample_rng(seed: int, epoch: int, sample_id: str) -> np.random.Generator:
    """The neighbourhood search's generator for one sample in one epoch (independent of batching)."""
    return np.random.default_rng((seed, epoch, zlib.crc32(sample_id.encode())))


def neighbourhood_labels(
    starts: np.ndarray, batch: HeatmapBatch, objective: Objective, *, perturbations: int, search: str = "chain",
    step_m: float = 1.0, seed: int, epoch: int,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Pseudo-labels (B, K, 2) float32 metres and their costs (B,): the best of L = `perturbations` random
    perturbations of each start set (B, K, 2) metres (never worse than the start): a chain of Algorithm 1's steps
    or independent perturbations (`search`: LABEL_SEARCHES), of step `step_m` metres (`epoch` seeds the
    generator)."""
    if search not in LABEL_SEARCHES:
        raise ValueError(f"label search must be one of {LABEL_SEARCHES}, got {search!r}")
    find = perturbation_search if search == "independent" else neighbourhood_search
    labels = np.empty(starts.shape, dtype=np.float32)
    costs = np.empty(len(starts))
    for b, sid in enumerate(batch.sample_ids):
        result = find(starts[b], *batch.heatmap(b), objective, num_perturbations=perturbations,
                      rng=sample_rng(seed, epoch, sid), move_prob=MOVE_PROB[search], step_m=step_m)  # fmt: skip
        labels[b], costs[b] = result.goals, result.expected_cost
    return labels, costs


def _offline_labels(batch: HeatmapBatch) -> np.ndarray:
    if batch.labels is None:
        raise ValueError("offline labels were asked for but the batch carries none")
    return batch.labels.cpu().numpy().astype(np.float32)


def _better_of(labels: np.ndarray, costs: np.ndarray, batch: HeatmapBatch, objective: Objective) -> None:
    """In place: each sample's label (B, K, 2) replaced by its offline label where that costs less (over the
    whole heatmap, as `head_costs`); samples without a finite offline label keep theirs."""
    offline = _offline_labels(batch)
    miss, fde = set_errors(offline.astype(np.float64), batch, objective)
    offline_cost = objective.mr_weight * miss + (1.0 - objective.mr_weight) * fde
    better = np.isfinite(offline_cost) & (offline_cost < costs)
    labels[better], costs[better] = offline[better], offline_cost[better]


def build_targets(
    goal_sets: np.ndarray, batch: HeatmapBatch, objective: Objective, source: str, *, perturbations: int,
    search: str = "chain", step_m: float = 1.0, seed: int, epoch: int,
) -> Targets:  # fmt: skip
    """Best head by expected cost and its label: neighbourhood search from its set (L = `perturbations`, kind
    `search`, step `step_m` metres: `neighbourhood_labels`), the offline label, or per sample the better of the
    two (`source` "best"; ties keep the neighbourhood label).

    goal_sets: (B, Hh, K, 2) metres, the predictions (detached).
    """
    if source not in LABEL_SOURCES:
        raise ValueError(f"label source must be one of {LABEL_SOURCES}, got {source!r}")
    costs = head_costs(goal_sets, batch, objective)
    best = np.argmin(costs, axis=1)
    head_cost = costs[np.arange(len(best)), best]
    if source == "offline":
        return Targets(best, _offline_labels(batch), head_cost, np.full(len(best), np.nan), costs)
    start = goal_sets[np.arange(len(best)), best]
    labels, label_cost = neighbourhood_labels(start, batch, objective, perturbations=perturbations, search=search,
                                              step_m=step_m, seed=seed, epoch=epoch)  # fmt: skip
    # the search compares sets on the kept mass, the costs are over the whole heatmap: with mr_weight < 1 the
    # dropped cells' minFDE can make its best set worse than the start there; the label is never worse
    worse = label_cost > head_cost
    labels[worse], label_cost[worse] = start[worse].astype(np.float32), head_cost[worse]
    if source == "best":
        _better_of(labels, label_cost, batch, objective)
    return Targets(best, labels, head_cost, label_cost, costs)


def match_labels(pred: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(B, K, 2) labels reordered so that label k is the one assigned to predicted goal k.

    The assignment minimises the summed L1 distance (Hungarian, scipy); pred and labels are (B, K, 2) metres.
    One (K, K) cost tensor is computed for the batch; the assignment loops over samples (K is small).
    """
    cost = np.abs(pred[:, :, None, :] - labels[:, None, :, :]).sum(-1)  # (B, K, K)
    order = np.empty(pred.shape[:2], dtype=np.int64)
    for b in range(len(cost)):
        rows, cols = linear_sum_assignment(cost[b])
        order[b, rows] = cols
    return np.take_along_axis(labels, order[..., None], axis=1)
