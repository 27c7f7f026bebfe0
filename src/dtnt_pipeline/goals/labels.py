"""Training labels of one sample: the goal and lane nearest the ground-truth endpoint (pure numpy).

The endpoint ``y`` is the last valid, finite point of the target's future (normalised frame, metres); without
one every label is unknown (-1 / NaN / False).

- ``goal_label``: index of the candidate nearest ``y`` (Euclidean; ties: the lowest index), with its distance.
- ``lane_label``: the lane whose centerline is nearest ``y`` by point-to-segment distance (ties: the lowest
  lane id), with that distance: the same definition as the candidates' ``goal_lane`` and the lane filter's
  sampling radius (`goals.lane_cover`), so the lane the scorer learns is one whose region holds ``y`` when any
  does. (The paper's ``min_i ||l_i - y||^2`` over vertices, `nearest_lane`, disagrees with it on long
  segments.)
- ``endpoint_in_region``: whether ``y`` lies in the candidate region of `lattice.goal_candidates` (same tie
  rule and tolerance: within radius + TOL_M of a centerline, or inside / within TOL_M of a lane polygon).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtnt_pipeline.goals.lane_cover import nearest_lane_by_segment
from dtnt_pipeline.goals.lane_geometry import TOL_M, LaneGeometry, ring_edges, segment_d2
from dtnt_pipeline.goals.lattice import Candidates


@dataclass(frozen=True)
class Labels:
    """The labels of one sample (see the module docstring); -1 / NaN / False when the endpoint is unknown."""

    goal_label: int = -1
    goal_label_dist_m: float = float("nan")
    lane_label: int = -1
    lane_label_dist_m: float = float("nan")
    endpoint_in_region: bool = False


def endpoint(future_m: np.ndarray, valid: np.ndarray) -> np.ndarray | None:
    """(2,) float64 metres, the last valid finite point of future_m (T, 2) with valid (T,) bool, else None."""
    future = np.asarray(future_m, dtype=np.float64).reshape(-1, 2)
    ok = np.asarray(valid, dtype=bool).reshape(-1)[: len(future)] & np.isfinite(future).all(axis=1)
    index = np.flatnonzero(ok)
    return future[index[-1]] if len(index) else None


def nearest_goal(points_m: np.ndarray, y: np.ndarray) -> tuple[int, float]:
    """Index of the point of points_m (N, 2) metres nearest y (2,), and its distance in metres.

    (-1, NaN) when N = 0.
    """
    if not len(points_m):
        return -1, float("nan")
    d2 = np.sum((np.asarray(points_m, dtype=np.float64) - y) ** 2, axis=1)
    index = int(np.argmin(d2))  # first minimum: the lowest index wins ties
    return index, float(np.sqrt(d2[index]))


def nearest_lane(lanes: LaneGeometry, y: np.ndarray) -> tuple[int, float]:
    """The lane id minimising min_i ||l_i - y||^2 over its points, and sqrt of that minimum in metres."""
    points, lane = lanes.vertices
    if not len(points):
        return -1, float("nan")
    d2 = np.sum((points - y) ** 2, axis=1)
    best = d2.min()
    return int(lane[d2 == best].min()), float(np.sqrt(best))


def in_rings(y: np.ndarray, ring_points: np.ndarray, ring_offsets: np.ndarray) -> np.ndarray:
    """(G,) bool: y (2,) metres inside each CSR ring (even-odd rule, half-open crossings) or within TOL_M."""
    lengths = np.diff(ring_offsets)
    edges = ring_edges(ring_points, ring_offsets)
    owner = np.repeat(np.arange(len(lengths)), lengths)[np.repeat(lengths >= 2, lengths)]
    ax, ay, bx, by = (edges[:, k] for k in range(4))
    cross = (ay > y[1]) != (by > y[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        x = ax + (y[1] - ay) * (bx - ax) / (by - ay)
    right = cross & (x > y[0])
    inside = np.bincount(owner[right], minlength=len(lengths)) % 2 == 1
    near = segment_d2(np.full(len(edges), y[0]), np.full(len(edges), y[1]), edges) <= TOL_M**2
    on_edge = np.bincount(owner[near], minlength=len(lengths)) > 0
    return inside | on_edge


def endpoint_in_region(lanes: LaneGeometry, y: np.ndarray, radius_m: float, region: str) -> bool:
    """Whether y (2,) metres lies in the candidate region of `region` (see lattice.goal_candidates)."""
    buffer_lanes = lanes.segment_lane
    mask = np.ones(lanes.num_segments, dtype=bool)
    if region == "polygon":
        mask = ~np.isin(buffer_lanes, lanes.ring_lane)
    segments = lanes.segments[mask]
    d2 = segment_d2(np.full(len(segments), y[0]), np.full(len(segments), y[1]), segments)
    if np.any(d2 <= (radius_m + TOL_M) ** 2):
        return True
    if region == "centerline" or not len(lanes.ring_lane):
        return False
    return bool(in_rings(y, lanes.ring_points, lanes.ring_offsets).any())


def sample_labels(
    candidates: Candidates,
    lanes: LaneGeometry,
    future_m: np.ndarray,
    valid: np.ndarray,
    radius_m: float,
    region: str,
) -> Labels:
    """All labels of one sample.

    candidates: its goal candidates; lanes: its lanes; future_m: (T, 2) float64 metres target future
    (normalised); valid: (T,) bool; radius_m, region: as given to goal_candidates.
    """
    y = endpoint(future_m, valid)
    if y is None:
        return Labels()
    goal, goal_dist = nearest_goal(candidates.points_m, y)
    lane, lane_dist = nearest_lane_by_segment(lanes, y)
    return Labels(
        goal_label=goal,
        goal_label_dist_m=goal_dist,
        lane_label=lane,
        lane_label_dist_m=lane_dist,
        endpoint_in_region=endpoint_in_region(lanes, y, radius_m, region),
    )
