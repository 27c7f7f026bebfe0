"""goals/bounds.py: the candidate bounds against hand-worked counts and against the lattice itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.bounds import check_window, finest_spacing_m, lane_box_cells, window_cells
from dtnt_pipeline.goals.lane_geometry import LaneGeometry
from dtnt_pipeline.goals.lattice import goal_candidates


def test_window_cells_hand_worked() -> None:
    # the paper's setting: a 50 m window, 3 m radius, 1 m lattice: 107 cells a side (-53..53)
    assert window_cells(50.0, 3.0, 1.0) == 107 * 107
    assert window_cells(50.0, 0.0, 0.5) == 201 * 201
    assert window_cells(50.0, 3.0, 1e-6) == (106_000_000 + 1) ** 2  # exact, no float overflow


def test_lane_box_cells_hand_worked() -> None:
    points = np.array([[0.0, 0.0], [10.0, 4.0]])  # a 10 x 4 m box, dilated by 1 m: 12 x 6 m
    assert lane_box_cells(points, 1.0, 1.0) == 13 * 7
    assert lane_box_cells(np.zeros((0, 2)), 1.0, 1.0) == 0


def test_finest_spacing_fits_and_a_finer_one_does_not() -> None:
    for half, radius, limit in ((50.0, 3.0, 2_000_000), (72.4, 3.0, 20_000), (260.0, 0.0, 1_000)):
        s = finest_spacing_m(half, radius, limit)
        assert window_cells(half, radius, s) <= limit
        side = math.isqrt(limit)  # the most cells a side that fit
        assert s <= 2 * (half + radius) / (side - 1) * 1.01  # the finest such spacing, rounded up by < 1%
        assert window_cells(half, radius, 0.999 * 2 * (half + radius) / side) > limit  # side + 1 cells: too many


@pytest.mark.parametrize(("spacing", "radius"), [(5e-324, 3.0), (1.0, 1e308), (1e-300, 1e308)])
def test_extreme_floats_give_a_count_not_an_overflow(spacing: float, radius: float) -> None:
    assert window_cells(50.0, radius, spacing) > 10**20
    assert lane_box_cells(np.array([[0.0, 0.0], [1.0, 1.0]]), radius, spacing) > 10**20
    with pytest.raises(StageError, match=r"makes up to about 10\^\d+ goal candidates"):
        check_window(spacing, radius, 50.0, 2_000_000)


def test_check_window_names_the_count_and_the_limit() -> None:
    check_window(1.0, 3.0, 50.0, 11_449)  # exactly at the limit: accepted
    with pytest.raises(StageError, match=r"makes up to 11,449 goal candidates .* above the limit of 11,448"):
        check_window(1.0, 3.0, 50.0, 11_448)


def _lanes(rng: np.random.Generator, half: float) -> LaneGeometry:
    """Random polylines with every point inside the window [-half, half]^2."""
    points = rng.uniform(-half, half, (12, 2))
    segments = np.column_stack([points[:-1], points[1:]])
    lane = np.repeat(np.arange(3, dtype=np.int32), [4, 4, 3])
    empty = np.zeros((0, 2))
    return LaneGeometry(segments=segments, segment_lane=lane, ring_points=empty,
                        ring_offsets=np.zeros(1, dtype=np.int64), ring_lane=np.zeros(0, dtype=np.int32))  # fmt: skip


@pytest.mark.parametrize("seed", range(5))
def test_both_bounds_hold_for_the_real_lattice(seed: int) -> None:
    rng = np.random.default_rng(seed)
    half, radius, spacing = 20.0, float(rng.uniform(0, 4)), float(rng.uniform(0.3, 2.0))
    lanes = _lanes(rng, half)
    count = goal_candidates(lanes, spacing, radius).num
    points = lanes.segments.reshape(-1, 2)
    assert 0 < count <= lane_box_cells(points, radius, spacing) <= window_cells(half, radius, spacing)
