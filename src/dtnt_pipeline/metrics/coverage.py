"""Which samples of the data a predictions file covers, and the miss rate over every sample with a future.

A sample "lacks a prediction" when it has at least one valid future step and either has no row in the
predictions file (skipped by `dtnt predict` as no_lanes / no_goals, or left out) or its row holds no
candidate. Leaderboards count such a sample as a miss; `all_samples_miss_rate` does the same.

Targets that never reached the data (skipped by `dtnt preprocess`: a record with `"skipped": true` in
`vectors/_errors.jsonl`) are missing predictions too: `Coverage.num_skipped` counts them, each as a target
with a future and no prediction (a leaderboard scores every target of the split).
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
    num_skipped: int = 0  # targets preprocess skipped (not in the ground truth at all): missing too
    skipped_examples: tuple[str, ...] = ()  # a few of their ids (scenario / sample id, or the file)

    @property
    def num_targets(self) -> int:
        """Every target that should have a prediction: those with a future plus those preprocess skipped."""
        return self.num_with_future + self.num_skipped

    @property
    def num_missing(self) -> int:
        """Targets without a prediction: rows of the data without one plus the skipped targets."""
        return len(self.missing) + self.num_skipped


def coverage(
    has_future: np.ndarray,
    rows: np.ndarray,
    evaluated: np.ndarray,
    num_skipped: int = 0,
    skipped_examples: tuple[str, ...] = (),
) -> Coverage:
    """Split the samples with a future into predicted and missing.

    Args:
        has_future: (B,) bool, one per ground-truth sample: at least one valid future step.
        rows: (R,) int64 ground-truth row of each prediction.
        evaluated: (R,) bool, the prediction has a candidate and its sample a future (`displacement_metrics`).
        num_skipped: targets preprocess skipped (they have no ground-truth row); skipped_examples: their ids.
    """
    covered = np.zeros(len(has_future), dtype=bool)
    covered[rows[np.asarray(evaluated, dtype=bool)]] = True
    return Coverage(
        num_with_future=int(has_future.sum()),
        predicted=np.flatnonzero(has_future & covered),
        missing=np.flatnonzero(has_future & ~covered),
        num_skipped=int(num_skipped),
        skipped_examples=tuple(skipped_examples),
    )


def require_complete(cover: Coverage, sample_ids: np.ndarray) -> None:
    """Raise StageError naming the count and an example id when a sample with a future lacks a prediction."""
    if cover.num_missing == 0:
        return
    parts = []
    if len(cover.missing):
        example = sample_ids[cover.missing[0]]
        count = f"{len(cover.missing)} of {cover.num_with_future}"
        parts.append(f"{count} sample(s) with a future have no prediction (e.g. {example})")
    if cover.num_skipped:
        shown = ", ".join(cover.skipped_examples[:3])
        parts.append(
            f"{cover.num_skipped} target(s) were skipped by preprocess and have no prediction "
            f"(vectors/_errors.jsonl: {shown})"
        )
    raise StageError(
        f"{'; '.join(parts)}; they would be left out of MR and minFDE. Pass --allow-missing to evaluate anyway, "
        "counting each as a miss in MR_all_samples (over all "
        f"{cover.num_targets} targets)"
    )


def all_samples_miss_rate(miss: np.ndarray, evaluated: np.ndarray, cover: Coverage) -> float:
    """MR over every sample with a future: misses of the evaluated predictions plus every missing sample.

    Args:
        miss: (R,) float 1.0 / 0.0 per prediction (NaN where not evaluated), from `displacement_metrics`.
        evaluated: (R,) bool.
        cover: the `coverage` of the same predictions.
    Returns:
        The fraction in [0, 1] of `cover.num_targets` (the skipped targets included); NaN when there is none.
    """
    if cover.num_targets == 0:
        return float("nan")
    misses = float(np.asarray(miss)[np.asarray(evaluated, dtype=bool)].sum()) + cover.num_missing
    return misses / cover.num_targets
