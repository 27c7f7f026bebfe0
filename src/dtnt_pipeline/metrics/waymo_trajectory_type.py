"""Waymo Open Motion trajectory-type buckets of a ground-truth track (the mAP buckets).

Followed: waymo-research/waymo-open-dataset @ 99a4cb3f, ``src/waymo_open_dataset/metrics/motion_metrics_utils.cc``
``ClassifyTrack`` and the ``TrajectoryType`` enum of ``motion_metrics_utils.h``. The start state is the current
step, the end state the LAST VALID state after it; positions, headings and speeds come from the track:

- STATIONARY when max(start speed, end speed) < 2.0 m/s and the start-to-end displacement < 3.0 m;
- else, with the displacement rotated by minus the start heading (x along the heading, y to its left) and the
  heading change wrapped to [-pi, pi): |heading change| < pi / 6 gives STRAIGHT when |dy| < 2.5 m, else
  STRAIGHT_RIGHT (dy < 0) or STRAIGHT_LEFT;
- otherwise dy < 0 gives RIGHT_U_TURN (dx < 0) or RIGHT_TURN, dy >= 0 gives LEFT_U_TURN (dx < 0) or LEFT_TURN.

`motion_metrics.cc` (``ComputeMeanAveragePrecision``) then bins RIGHT_U_TURN with RIGHT_TURN: `map_bucket`.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

MAX_SPEED_FOR_STATIONARY_MPS = 2.0
MAX_DISPLACEMENT_FOR_STATIONARY_M = 3.0
MAX_LATERAL_DISPLACEMENT_FOR_STRAIGHT_M = 2.5
MIN_LONGITUDINAL_DISPLACEMENT_FOR_U_TURN_M = 0.0
MAX_ABS_HEADING_DIFF_FOR_STRAIGHT_RAD = np.pi / 6.0
UNCLASSIFIED = -1


class TrajectoryType(IntEnum):
    """The official enum values (`motion_metrics_utils.h`)."""

    STATIONARY = 0
    STRAIGHT = 1
    STRAIGHT_LEFT = 2
    STRAIGHT_RIGHT = 3
    LEFT_U_TURN = 4
    LEFT_TURN = 5
    RIGHT_U_TURN = 6
    RIGHT_TURN = 7


NUM_TYPES = len(TrajectoryType)


def _wrap(angle_rad: np.ndarray) -> np.ndarray:
    return (angle_rad + np.pi) % (2 * np.pi) - np.pi


def classify_trajectories(
    start_xy_m: np.ndarray,
    start_heading_rad: np.ndarray,
    start_speed_mps: np.ndarray,
    end_xy_m: np.ndarray,
    end_heading_rad: np.ndarray,
    end_speed_mps: np.ndarray,
) -> np.ndarray:
    """(B,) int8 TrajectoryType of B tracks from their start (current) and end (last valid) states.

    Args: (B, 2) positions in metres and (B,) headings (rad, from +x) and speeds (m/s), all in one frame.
    Returns UNCLASSIFIED (-1) where an input is not finite (no valid end state, unknown heading or speed).
    """
    delta = np.asarray(end_xy_m, np.float64) - np.asarray(start_xy_m, np.float64)
    start_heading = np.asarray(start_heading_rad, np.float64)
    c, s = np.cos(start_heading), np.sin(start_heading)
    dx = c * delta[:, 0] + s * delta[:, 1]
    dy = -s * delta[:, 0] + c * delta[:, 1]
    heading_diff = _wrap(np.asarray(end_heading_rad, np.float64) - start_heading)
    max_speed = np.maximum(np.asarray(start_speed_mps, np.float64), np.asarray(end_speed_mps, np.float64))
    displacement = np.hypot(delta[:, 0], delta[:, 1])
    known = np.isfinite(dx) & np.isfinite(dy) & np.isfinite(heading_diff) & np.isfinite(max_speed)
    left_turn = np.where(dx < MIN_LONGITUDINAL_DISPLACEMENT_FOR_U_TURN_M, TrajectoryType.LEFT_U_TURN,
                         TrajectoryType.LEFT_TURN)  # fmt: skip
    right_turn = np.where(dx < MIN_LONGITUDINAL_DISPLACEMENT_FOR_U_TURN_M, TrajectoryType.RIGHT_U_TURN,
                          TrajectoryType.RIGHT_TURN)  # fmt: skip
    turning = np.where(dy < 0, right_turn, left_turn)
    sideways = np.where(dy < 0, TrajectoryType.STRAIGHT_RIGHT, TrajectoryType.STRAIGHT_LEFT)
    straight = np.where(np.abs(dy) < MAX_LATERAL_DISPLACEMENT_FOR_STRAIGHT_M, TrajectoryType.STRAIGHT, sideways)
    moving = np.where(np.abs(heading_diff) < MAX_ABS_HEADING_DIFF_FOR_STRAIGHT_RAD, straight, turning)
    stationary = (max_speed < MAX_SPEED_FOR_STATIONARY_MPS) & (displacement < MAX_DISPLACEMENT_FOR_STATIONARY_M)
    kind = np.where(stationary, TrajectoryType.STATIONARY, moving)
    return np.where(known, kind, UNCLASSIFIED).astype(np.int8)


def map_bucket(trajectory_type: np.ndarray) -> np.ndarray:
    """(B,) mAP bucket of each TrajectoryType: RIGHT_U_TURN is binned with RIGHT_TURN; -1 stays -1."""
    kind = np.asarray(trajectory_type).astype(np.int8)
    return np.where(kind == TrajectoryType.RIGHT_U_TURN, np.int8(TrajectoryType.RIGHT_TURN), kind).astype(np.int8)


def last_valid(values: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The value at each row's last valid step: ((B, ...) values, (B,) bool has one) from (B, T, ...) / (B, T)."""
    valid = np.asarray(valid, dtype=bool)
    b, t = valid.shape
    has = np.asarray(valid.any(axis=1), dtype=bool)
    if not t:
        return np.full((b, *np.shape(values)[2:]), np.nan), has
    index = t - 1 - np.argmax(valid[:, ::-1], axis=1)
    picked: np.ndarray = np.asarray(values)[np.arange(b), index].astype(np.float64)
    picked[~has] = np.nan
    return picked, has
