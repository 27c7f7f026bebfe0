"""Which samples of the data a predictions file covers, and the miss rate over every sample with a future.

A sample "lacks a prediction" when it has at least one valid future step and either has no row in the
predictions file (skipped by `dtnt predict` as no_lanes / no_goals, or left out) or its row holds no
candidate. Leaderboards count such a sample as a miss; `all_samples_miss_rate` does the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtnt_pipeline.errors import StageError


@dataclass(frozen=True)
class Coverage:
    """Predicted and missing samples among those with a future; indices into the ground truth's rows."""

    num_with_future: int
    predicted: np.ndarray  # (M,) int64 ground-truth rows with a future and an evaluated prediction
    missing: np.ndarray  # (num_with_future - M,) int64 ground-truth rows with a future and no prediction


def coverage(has_future: np.ndarray, rows: np.ndarray, evaluated: np.ndarray) -> Coverage:
    """Split the samples with a future into predicted and missing.

    Args:
        has_future: (B,) bool, one per ground-truth sample: at least one valid future step.
        rows: (R,) int64 ground-truth row of each prediction.
        evaluated: (R,) bool, the prediction has a candidate and its sample a future (`displacement_metrics`).
    """
    covered = np.zeros(len(has_future), dtype=bool)
    covered[rows[np.asarray(evaluated, dtype=bool)]] = True
    return Coverage(
        num_with_future=int(has_future.sum()),
        predicted=np.flatnonzero(has_future & covered),
        missing=np.flatnonzero(has_future & ~covered),
    )


def require_complete(cover: Coverage, sample_ids: np.ndarray) -> None:
    """Raise StageError naming the count and an example id when a sample with a future lacks a prediction."""
    if len(cover.missing) == 0:
        return
    example = sample_ids[cover.missing[0]]
    raise StageError(
        f"{len(cover.missing)} of {cover.num_with_future} sample(s) with a future have no prediction "
        f"(e.g. {example}); they would be left out of MR and minFDE. Pass --allow-missing to evaluate "
        "anyway, counting each as a miss in MR_all_samples"
    )


def all_samples_miss_rate(miss: np.ndarray, evaluated: np.ndarray, cover: Coverage) -> float:
    """MR over every sample with a future: misses of the evaluated predictions plus every missing sample.

    Args:
        miss: (R,) float 1.0 / 0.0 per prediction (NaN where not evaluated), from `displacement_metrics`.
        evaluated: (R,) bool.
        cover: the `coverage` of the same predictions.
    Returns:
        The fraction in [0, 1]; NaN when no sample has a future.
    """
    if cover.num_with_future == 0:
        return float("nan")
    misses = float(np.asarray(miss)[np.asarray(evaluated, dtype=bool)].sum()) + len(cover.missing)
    return misses / cover.num_with_future
