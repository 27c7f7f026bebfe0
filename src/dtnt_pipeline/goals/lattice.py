"""Dense goal candidates: lattice points near lane centerlines or inside lane polygons (pure numpy geometry).

The lattice of spacing ``s`` is aligned with the origin of the sample's normalised frame: cell ``(i, j)``
(integers) is the point ``(i * s, j * s)``, so ``(0, 0)`` is always a lattice point.

Regions (``region``):

- ``centerline`` (the paper): lattice points within ``radius_m`` of any lane centerline (point-to-segment
  distance to the polyline, so the region is the centerline buffered with round caps and joins).
- ``polygon``: for a lane that has a polygon (its left boundary followed by its reversed right boundary), the
  lattice points inside that polygon; a lane without a polygon falls back to its centerline buffer.
- ``both``: the union of the centerline buffer of every lane and every lane polygon.

Tie rule and tolerance: the regions are closed sets. A lattice point at distance ``d`` from a centerline is
kept iff ``d <= radius_m + TOL_M`` (``TOL_M = 1e-9`` m), so every point with ``d <= radius_m`` is kept (the
float64 rounding error of ``d`` is about 1e-13 m for coordinates of a few hundred metres) and every point with
``d > radius_m + 2e-9`` m is dropped. A polygon keeps the points inside it by the even-odd rule (so a
self-intersecting ring is still well defined) and the points within ``TOL_M`` of its boundary.

Candidates are returned sorted by cell, row-major: by ``j`` (y), then ``i`` (x). ``goal_lane`` is the lane of
the nearest centerline segment (ties: the lowest lane id).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtnt_pipeline.goals import ragged
from dtnt_pipeline.goals.grid_search import NearCells, cell_grid, near_cells, unique_cells
from dtnt_pipeline.goals.lane_geometry import LaneGeometry, segment_d2
from dtnt_pipeline.goals.rasterise import polygon_cells
from dtnt_pipeline.goals.spacing import DEFAULT_SPACING_M

REGIONS = ("centerline", "polygon", "both")


@dataclass(frozen=True)
class Candidates:
    """Goal candidates of one sample.

    cells: (N, 2) int64 lattice indices ``(i, j)``; points_m: (N, 2) float64 metres ``cells * spacing_m``;
    lane: (N,) int32 lane id of the nearest centerline; spacing_m: the lattice spacing.
    """

    cells: np.ndarray
    points_m: np.ndarray
    lane: np.ndarray
    spacing_m: float

    @property
    def num(self) -> int:
        """Number of candidates N."""
        return int(self.cells.shape[0])


def _brute_nearest(points: np.ndarray, lanes: LaneGeometry) -> tuple[np.ndarray, np.ndarray]:
    """(N,) squared distance metres^2 to the nearest centerline and its lane (lowest id on ties), chunked."""
    num_seg = lanes.num_segments
    best = np.full(len(points), np.inf)
    lane = np.zeros(len(points), dtype=np.int32)
    step = max(1, ragged.MAX_PAIRS_PER_CHUNK // max(1, num_seg))
    for start in range(0, len(points), step):
        p = points[start : start + step]
        d2 = segment_d2(
            np.repeat(p[:, 0], num_seg), np.repeat(p[:, 1], num_seg), np.tile(lanes.segments, (len(p), 1))
        ).reshape(len(p), num_seg)
        m = d2.min(axis=1)
        tied = np.where(d2 == m[:, None], lanes.segment_lane[None, :], np.iinfo(np.int32).max)
        best[start : start + len(p)], lane[start : start + len(p)] = m, tied.min(axis=1)
    return best, lane


def nearest_centerline(points_m: np.ndarray, lanes: LaneGeometry) -> tuple[np.ndarray, np.ndarray]:
    """For points (N, 2) metres: (N,) float64 metres to the nearest centerline and (N,) int32 its lane.

    Exact brute force over all segments (chunked); ties go to the lowest lane id. Needs at least one segment.
    """
    if not lanes.num_segments:
        raise ValueError("nearest_centerline needs at least one centerline segment")
    d2, lane = _brute_nearest(np.asarray(points_m, dtype=np.float64).reshape(-1, 2), lanes)
    return np.sqrt(d2), lane


def _lanes_of(cells: np.ndarray, near: NearCells, lanes: LaneGeometry, spacing_m: float) -> np.ndarray:
    """(N,) int32 nearest lane of sorted cells: from `near` where it holds the cell, else by brute force."""
    both = np.concatenate([near.cells, cells])
    grid = cell_grid(both[:, 0], both[:, 1])
    near_keys = grid.keys(near.cells[:, 0], near.cells[:, 1])
    keys = grid.keys(cells[:, 0], cells[:, 1])
    pos = np.minimum(np.searchsorted(near_keys, keys), max(len(near_keys) - 1, 0))
    found = near_keys[pos] == keys if len(near_keys) else np.zeros(len(keys), dtype=bool)
    lane = near.lane[pos] if len(near_keys) else np.zeros(len(keys), dtype=np.int32)
    if not found.all():
        _, lane[~found] = _brute_nearest(cells[~found] * spacing_m, lanes)
    return lane.astype(np.int32)


def goal_candidates(
    lanes: LaneGeometry, spacing_m: float = DEFAULT_SPACING_M, radius_m: float = 3.0, region: str = "centerline"
) -> Candidates:
    """The dense goal candidates of one sample (see the module docstring for regions, ties and order).

    lanes: the sample's lanes; spacing_m: lattice spacing (metres, > 0); radius_m: distance to a centerline
    (metres, >= 0); region: one of REGIONS. The candidates may be empty (no lane, or polygons with no cell).
    """
    if region not in REGIONS:
        raise ValueError(f"region must be one of {REGIONS}, got {region!r}")
    if not spacing_m > 0 or not radius_m >= 0:
        raise ValueError(f"need spacing_m > 0 and radius_m >= 0, got {spacing_m} and {radius_m}")
    if not (np.isfinite(lanes.segments).all() and np.isfinite(lanes.ring_points).all()):
        raise ValueError("lane coordinates must be finite")
    near = near_cells(lanes, spacing_m, radius_m)
    if region == "centerline" or not len(lanes.ring_lane):
        cells, lane = near.cells, near.lane
    else:
        buffer = near.cells if region == "both" else near.cells[near.fallback]
        cells = unique_cells(np.concatenate([buffer, polygon_cells(lanes.ring_points, lanes.ring_offsets, spacing_m)]))
        lane = _lanes_of(cells, near, lanes, spacing_m) if len(cells) else near.lane[:0]
    return Candidates(cells=cells, points_m=cells * spacing_m, lane=lane, spacing_m=spacing_m)
