"""The ``waymo`` section of `dtnt evaluate`: the vectors stage's columns -> `waymo_motion_report` inputs.

Every array is in each sample's normalised frame (target at the origin heading along +y at the current step):
the metrics are invariant to that rigid motion. The start state of the trajectory-type classification is
the current step (origin, heading pi / 2, ``target_speed_mps``), the end state the last valid future step
(``target_future``, ``target_future_heading_rad``, ``target_future_speed_mps``; where that speed is unknown,
as in work directories written before the column existed, the speed between the last two valid future
steps stands in).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dtnt_pipeline.metrics.waymo_motion import (
    CHALLENGE_CONFIG,
    ObjectInputs,
    WaymoMotionConfig,
    prediction_future_indices,
    waymo_motion_report,
)
from dtnt_pipeline.metrics.waymo_trajectory_type import classify_trajectories, last_valid


def _finite_difference_speed(future_m: np.ndarray, valid: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
    """(B,) speed between the last two valid future steps (NaN with fewer than two)."""
    b, t = valid.shape
    rank = np.cumsum(valid, axis=1)
    total = rank[:, -1:] if t else np.zeros((b, 1), dtype=np.int64)
    speed = np.full(b, np.nan)
    if t == 0:
        return speed
    last = np.argmax(valid & (rank == total), axis=1)
    prev = np.argmax(valid & (rank == total - 1), axis=1)
    ok = total[:, 0] >= 2
    rows = np.arange(b)
    gap = (last - prev) * dt_s
    with np.errstate(invalid="ignore", divide="ignore"):
        step = np.hypot(*(future_m[rows, last] - future_m[rows, prev]).T) / gap
    speed[ok] = step[ok]
    return speed


def trajectory_types(
    future_m: np.ndarray,
    valid: np.ndarray,
    heading_rad: np.ndarray,
    speed_mps: np.ndarray,
    future_speed_mps: np.ndarray | None,
    dt_s: np.ndarray,
) -> np.ndarray:
    """(B,) int8 TrajectoryType of each sample's ground truth (normalised frame; (B, T, 2), (B, T) arrays)."""
    end_xy, has_end = last_valid(future_m, valid)
    end_heading, _ = last_valid(heading_rad, valid)
    end_speed = np.full(len(valid), np.nan)
    if future_speed_mps is not None:
        end_speed, _ = last_valid(future_speed_mps, valid)
    fallback = ~np.isfinite(end_speed) & has_end
    end_speed[fallback] = _finite_difference_speed(future_m, valid, dt_s)[fallback]
    b = len(valid)
    return classify_trajectories(np.zeros((b, 2)), np.full(b, np.pi / 2), speed_mps, end_xy, end_heading, end_speed)


def waymo_section(
    pred_m: np.ndarray,
    probs: np.ndarray,
    future_m: np.ndarray,
    valid: np.ndarray,
    heading_rad: np.ndarray,
    speed_mps: np.ndarray,
    future_speed_mps: np.ndarray | None,
    object_type: np.ndarray,
    dt_s: np.ndarray,
    config: WaymoMotionConfig = CHALLENGE_CONFIG,
    missing: np.ndarray | None = None,
) -> dict[str, Any] | None:
    """The Waymo report of B samples, or None when their futures are not ``track_future_samples`` long.

    pred_m: (B, K, T, 2) candidates (any order: the top ``max_predictions`` by probability are scored, in
    that order); probs: (B, K) (the confidences); future_m: (B, T, 2); valid, heading_rad: (B, T);
    speed_mps: (B,) at the current step; future_speed_mps: (B, T) or None; object_type: (B,) AgentType;
    dt_s: (B,) future step; missing: (B,) bool, the sample has no prediction (its ``pred_m`` rows are
    ignored; it is a miss and an unmatched ground truth: `waymo_motion`), None: none is missing.
    """
    if future_m.shape[1] != config.track_future_samples or pred_m.shape[2] != config.track_future_samples:
        return None
    order = np.argsort(-np.nan_to_num(probs, nan=-np.inf), axis=1, kind="stable")[:, : config.max_predictions]
    index = prediction_future_indices(config)
    ranked = np.take_along_axis(pred_m, order[:, :, None, None], axis=1)[:, :, index]
    inputs = ObjectInputs(
        pred_m=ranked,
        confidence=np.take_along_axis(probs, order, axis=1),
        gt_m=future_m[:, index],
        gt_valid=valid[:, index],
        gt_heading_rad=heading_rad[:, index],
        speed_mps=speed_mps,
        object_type=object_type,
        trajectory_type=trajectory_types(future_m, valid, heading_rad, speed_mps, future_speed_mps, dt_s),
        missing=missing,
    )
    return waymo_motion_report(inputs, config)
