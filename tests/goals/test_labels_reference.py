"""Goal / lane labels and the candidate region at non-default spacing and radius, against brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dtnt_pipeline.goals.labels import endpoint, endpoint_in_region, nearest_lane, sample_labels
from dtnt_pipeline.goals.lane_geometry import lanes_from_polylines
from dtnt_pipeline.goals.lattice import goal_candidates


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = 0.0 if not ab.any() else min(1.0, max(0.0, float(np.dot(p - a, ab) / np.dot(ab, ab))))
    return float(np.hypot(*(p - (a + t * ab))))


@pytest.mark.parametrize("radius", [1.0, 3.0])
def test_endpoint_in_region_at_the_radius(radius: float) -> None:
    lanes = lanes_from_polylines([np.array([[0.0, 0.0], [10.0, 0.0]])])
    for offset in (0.3, 0.9, 1.1, 2.0, 2.9, 3.1, 5.0):
        y = np.array([4.0, offset])
        assert endpoint_in_region(lanes, y, radius, "centerline") == (offset <= radius), (offset, radius)
        beyond_end = np.array([10.0 + offset, 0.0])
        assert endpoint_in_region(lanes, beyond_end, radius, "centerline") == (offset <= radius)


@pytest.mark.parametrize("spacing, radius", [(0.5, 1.5), (2.0, 4.0), (1.0, 3.0)])
def test_labels_equal_brute_force_at_spacing_and_radius(spacing: float, radius: float) -> None:
    rng = np.random.default_rng(int(spacing * 10 + radius))
    centerlines = [np.cumsum(rng.normal(0, 3, (6, 2)), axis=0) for _ in range(3)]
    lanes = lanes_from_polylines(centerlines)
    cand = goal_candidates(lanes, spacing, radius)
    # candidates: every lattice point within the radius of a centerline (brute force over a box)
    pts = np.concatenate(centerlines)
    lo = np.floor((pts.min(0) - radius) / spacing) - 1
    hi = np.ceil((pts.max(0) + radius) / spacing) + 1
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
    grid = np.column_stack([gx.ravel(), gy.ravel()]) * spacing
    near = [min(_segment_distance(p, c[i], c[i + 1]) for c in centerlines for i in range(len(c) - 1)) for p in grid]
    want = {tuple(np.round(p / spacing).astype(int)) for p, d in zip(grid, near, strict=True) if d <= radius + 1e-9}
    got = {tuple(c) for c in cand.cells.tolist()}
    assert got == want and np.allclose(cand.points_m, cand.cells * spacing)
    for _ in range(10):
        future = np.cumsum(rng.normal(0, 2, (5, 2)), axis=0) + pts[rng.integers(len(pts))]
        valid = rng.random(5) < 0.8
        valid[rng.integers(5)] = True
        labels = sample_labels(cand, lanes, future, valid, radius, "centerline")
        y = future[np.flatnonzero(valid)[-1]]
        dist = np.hypot(*(cand.points_m - y).T)
        assert labels.goal_label == int(np.argmin(dist))
        assert labels.goal_label_dist_m == pytest.approx(dist.min(), abs=1e-12)
        lane_d = [min(_segment_distance(y, c[i], c[i + 1]) for i in range(len(c) - 1)) for c in centerlines]
        assert labels.lane_label == int(np.argmin(lane_d))
        assert labels.lane_label_dist_m == pytest.approx(min(lane_d), abs=1e-12)
        assert labels.endpoint_in_region == (min(lane_d) <= radius)


def test_lane_ties_go_to_the_lowest_id_and_endpoint_skips_invalid_and_nan() -> None:
    lanes = lanes_from_polylines([np.array([[5.0, 5.0], [9.0, 5.0]]), np.array([[0.0, 0.0], [5.0, 5.0]])],
                                 lane_ids=[7, 3])  # fmt: skip
    assert nearest_lane(lanes, np.array([5.0, 5.0])) == (3, 0.0)
    assert nearest_lane(lanes, np.array([5.0, 6.0])) == (3, 1.0)
    future = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, np.nan], [4.0, 4.0]])
    assert endpoint(future, np.array([True, True, True, False])).tolist() == [2.0, 2.0]
    assert endpoint(future, np.array([False, True, True, True])).tolist() == [4.0, 4.0]
    assert math.isnan(sample_labels(goal_candidates(lanes), lanes, future, np.zeros(4, bool), 3.0,
                                    "centerline").goal_label_dist_m)  # fmt: skip
