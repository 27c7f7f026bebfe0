"""Argoverse displacement metrics: minADE, minFDE, miss rate, brier-minFDE (numpy, vectorised over samples).

Every coordinate argument is in one common frame (normally the sample's normalised frame, metres); the
metrics are invariant to the choice as long as predictions, ground truth and headings share it.

Argoverse 1 leaderboard conventions (argoverse-api
``argoverse/evaluation/eval_forecasting.py``, ``get_displacement_errors_and_miss_rate``):

- with probabilities, candidates are sorted by probability, descending and stable (equal probabilities keep
  their input order), the top k are kept and their probabilities renormalised to sum to 1; without
  probabilities the first k candidates are kept and each gets probability 1 / (number kept);
- the best candidate is the one with the minimum FDE, the first one (in the kept order) winning ties;
- minFDE is its FDE and minADE is ITS ADE (not the minimum ADE over candidates; the paper's prose says
  "minimum ADE", the leaderboard computes the ADE of the minimum-FDE candidate, and so do we);
- a miss is minFDE > threshold (strict; 2.0 m on the leaderboard);
- brier-minFDE = minFDE + (1 - p_best)^2 with p_best the renormalised probability of the best candidate.

Extensions beyond Argoverse (whose futures are always complete and whose K is always at least k):

- invalid ground-truth steps (``gt_valid`` False, or a non-finite ``gt`` point) are skipped: ADE is the mean
  over the valid steps, FDE is taken at the LAST VALID step; a sample with no valid step is not evaluated;
- a candidate is absent when its probability is NaN or any of its points at a valid ground-truth step is
  non-finite (pad missing candidates with NaN); absent candidates are never kept, so a sample with fewer
  than k candidates is scored on the ones it has; a sample with none is not evaluated;
- a sample that is not evaluated gets NaN metrics, ``best_index`` -1 and ``evaluated`` False, and the
  reducers leave it out;
- when the kept probabilities sum to 0 they are replaced by uniform ones (as Waymo's metrics do).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dtnt_pipeline.metrics.candidates import select_top_k, validate_inputs

MISS_THRESHOLD_M = 2.0
REPORT_KS = (6, 1)
SUMMARY_KEYS = ("minADE", "minFDE", "MR", "brier-minFDE")


def _candidate_errors(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ADE over valid steps and FDE at the last valid step: two (B, k) arrays in metres (junk where the
    sample has no valid step or the candidate is absent)."""
    with np.errstate(invalid="ignore"):
        diff = pred - gt[:, None]
    dist = np.hypot(diff[..., 0], diff[..., 1])  # (B, k, T)
    count = np.maximum(valid.sum(axis=1), 1)
    ade = np.where(valid[:, None, :], dist, 0.0).sum(axis=-1) / count[:, None]
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    fde = np.take_along_axis(dist, last[:, None, None], axis=2)[..., 0]
    return ade, fde


def _pick(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """values[b, index[b]] for (B, k) values and (B,) indices."""
    return np.take_along_axis(values, index[:, None], axis=1)[:, 0]


def displacement_metrics(
    pred: np.ndarray,
    probs: np.ndarray | None,
    gt: np.ndarray,
    gt_valid: np.ndarray | None,
    *,
    k: int,
    miss_threshold_m: float = MISS_THRESHOLD_M,
) -> dict[str, np.ndarray]:
    """Per-sample Argoverse 1 leaderboard metrics (conventions in the module docstring).

    Args:
        pred: (B, K, T, 2) float metres, K candidate trajectories per sample; NaN pads missing candidates.
        probs: (B, K) non-negative candidate scores (need not sum to 1; NaN marks a missing candidate), or
            None to keep the first k candidates with uniform probabilities.
        gt: (B, T, 2) float metres, ground-truth future.
        gt_valid: (B, T) bool, or None when every finite ground-truth point is valid.
        k: number of candidates kept (6 and 1 on the leaderboard); samples with fewer keep what they have.
        miss_threshold_m: a sample misses when minFDE > this (strict).

    Returns:
        (B,) arrays: ``minADE``, ``minFDE``, ``brier-minFDE`` (float64 metres), ``miss`` (float64, 1.0 / 0.0),
        ``p_best`` (renormalised probability of the best candidate), ``best_index`` (int64 index on the input
        K axis), ``evaluated`` (bool). Unevaluated samples hold NaN and best_index -1.
    """
    pred, probs, gt, valid = validate_inputs(pred, probs, gt, gt_valid)
    top = select_top_k(pred, probs, valid, k)
    ade, fde = _candidate_errors(top.pred, gt, valid)
    evaluated = np.asarray(top.present.any(axis=1) & valid.any(axis=1))
    best = np.argmin(np.where(top.present, fde, np.inf), axis=1)  # first minimum wins ties
    min_fde = np.where(evaluated, _pick(fde, best), np.nan)
    p_best = np.where(evaluated, _pick(top.probs, best), np.nan)
    return {
        "minADE": np.where(evaluated, _pick(ade, best), np.nan),
        "minFDE": min_fde,
        "miss": np.where(evaluated, (min_fde > miss_threshold_m).astype(np.float64), np.nan),
        "brier-minFDE": min_fde + (1.0 - p_best) ** 2,
        "p_best": p_best,
        "best_index": np.where(evaluated, _pick(top.order, best), -1).astype(np.int64),
        "evaluated": evaluated,
    }


def summarise(per_sample: dict[str, np.ndarray]) -> dict[str, float]:
    """Means over evaluated samples of `displacement_metrics` output.

    Args:
        per_sample: the dict returned by `displacement_metrics` (possibly concatenated over batches).

    Returns:
        ``{"minADE": m, "minFDE": m, "MR": fraction in [0, 1], "brier-minFDE": m}``; all NaN when no sample
        was evaluated.
    """
    evaluated = np.asarray(per_sample["evaluated"], dtype=bool)
    sources = {"minADE": "minADE", "minFDE": "minFDE", "MR": "miss", "brier-minFDE": "brier-minFDE"}
    if not evaluated.any():
        return {key: float("nan") for key in SUMMARY_KEYS}
    return {key: float(np.mean(np.asarray(per_sample[src])[evaluated])) for key, src in sources.items()}


def metrics_report(
    pred: np.ndarray,
    probs: np.ndarray | None,
    gt: np.ndarray,
    gt_valid: np.ndarray | None,
    *,
    miss_threshold_m: float = MISS_THRESHOLD_M,
    ks: Sequence[int] = REPORT_KS,
) -> dict[str, dict[str, float]]:
    """The leaderboard report: ``{"k6": summarise(k=6), "k1": summarise(k=1)}``.

    Args: as `displacement_metrics` (shapes (B, K, T, 2), (B, K) or None, (B, T, 2), (B, T) or None; metres);
    ``ks`` lists the k values reported, each under the key ``f"k{k}"``.
    """
    return {
        f"k{k}": summarise(displacement_metrics(pred, probs, gt, gt_valid, k=k, miss_threshold_m=miss_threshold_m))
        for k in ks
    }
