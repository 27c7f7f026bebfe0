"""Which lanes cover each goal candidate: the lane filter's rule (pure numpy geometry).

A candidate survives lane filtering when it lies in the sampling region of ANY kept lane (the paper's rule),
not only when its nearest lane is kept. The sampling region of one lane, per `--region`:

- ``centerline``: the lattice points within ``radius_m`` (+ TOL_M) of the lane's centerline (segment distance);
- ``polygon``: the points inside (or within TOL_M of) the lane's polygon; a lane without a polygon falls back
  to its centerline buffer, as in `lattice.goal_candidates`;
- ``both``: the union of the two.

So the union of the lanes' regions is exactly the candidate set of `lattice.goal_candidates`, and every
candidate is covered by at least one lane. The result is CSR: for candidate n, the lane ids
``lanes[offsets[n] : offsets[n + 1]]``, sorted ascending, without duplicates.

`nearest_lane_by_segment` is the lane label's distance: the same point-to-segment distance as the
candidates' `goal_lane`, ties to the lowest lane id.
"""

from __future__ import annotations

import numpy as np

from dtnt_pipeline.goals.grid_search import near_pairs
from dtnt_pipeline.goals.lane_geometry import LaneGeometry
from dtnt_pipeline.goals.lattice import Candidates, nearest_centerline
from dtnt_pipeline.goals.rasterise import polygon_cells


def _pairs_to_csr(cand: np.ndarray, lane: np.ndarray, num: int) -> tuple[np.ndarray, np.ndarray]:
    """(num + 1,) int64 offsets and (C,) int32 lanes of unique (candidate, lane) pairs, sorted."""
    width = int(lane.max(initial=0)) + 1
    key = np.unique(cand.astype(np.int64) * width + lane)
    owner, lanes = key // width, (key % width).astype(np.int32)
    offsets = np.zeros(num + 1, dtype=np.int64)
    np.cumsum(np.bincount(owner, minlength=num), out=offsets[1:])
    return offsets, lanes


def _candidate_index(candidates: Candidates, cells: np.ndarray) -> np.ndarray:
    """(K,) index into the candidates of each cell (K, 2) int64, -1 where it is not a candidate."""
    if not candidates.num or not len(cells):
        return np.full(len(cells), -1, dtype=np.int64)
    own = candidates.cells
    i0, j0 = int(own[:, 0].min()), int(own[:, 1].min())
    width = int(own[:, 0].max()) - i0 + 1
    keys = (own[:, 1] - j0) * width + (own[:, 0] - i0)  # increasing: candidates are sorted row-major
    inside = (cells[:, 0] >= i0) & (cells[:, 0] < i0 + width) & (cells[:, 1] >= j0)
    query = (cells[:, 1] - j0) * width + (cells[:, 0] - i0)
    pos = np.minimum(np.searchsorted(keys, query), len(keys) - 1)
    return np.where(inside & (keys[pos] == query), pos, -1)


def _buffer_pairs(
    candidates: Candidates, lanes: LaneGeometry, radius_m: float, only: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """(candidate, lane) pairs of the centerline buffers (of the lanes in `only` when given)."""
    pairs = near_pairs(lanes.segments, candidates.spacing_m, radius_m)
    lane = lanes.segment_lane[pairs.seg]
    cand = _candidate_index(candidates, np.column_stack([pairs.col, pairs.row]))
    keep = cand >= 0
    if only is not None:
        keep &= np.isin(lane, only)
    return cand[keep], lane[keep]


def _polygon_pairs(candidates: Candidates, lanes: LaneGeometry) -> tuple[np.ndarray, np.ndarray]:
    """(candidate, lane) pairs of the lane polygons, one ring at a time."""
    cands, owners = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int32)]
    for g, lane in enumerate(lanes.ring_lane.tolist()):
        a, b = int(lanes.ring_offsets[g]), int(lanes.ring_offsets[g + 1])
        cells = polygon_cells(lanes.ring_points[a:b], np.array([0, b - a]), candidates.spacing_m)
        cand = _candidate_index(candidates, cells)
        cands.append(cand[cand >= 0])
        owners.append(np.full(int((cand >= 0).sum()), lane, dtype=np.int32))
    return np.concatenate(cands), np.concatenate(owners)


def covering_lanes(
    candidates: Candidates, lanes: LaneGeometry, radius_m: float, region: str
) -> tuple[np.ndarray, np.ndarray]:
    """The lanes whose sampling region holds each candidate (see the module docstring).

    candidates: from `lattice.goal_candidates(lanes, spacing, radius_m, region)`. Returns offsets (N + 1,)
    int64 and lanes (C,) int32, CSR over the candidates.
    """
    has_polygons = region != "centerline" and len(lanes.ring_lane) > 0
    if not has_polygons:
        cand, lane = _buffer_pairs(candidates, lanes, radius_m, None)
    else:
        without = np.setdiff1d(np.unique(lanes.segment_lane), lanes.ring_lane)
        buf_c, buf_l = _buffer_pairs(candidates, lanes, radius_m, None if region == "both" else without)
        poly_c, poly_l = _polygon_pairs(candidates, lanes)
        cand, lane = np.concatenate([buf_c, poly_c]), np.concatenate([buf_l, poly_l])
    return _pairs_to_csr(cand, lane.astype(np.int64), candidates.num)


def nearest_lane_by_segment(lanes: LaneGeometry, y: np.ndarray) -> tuple[int, float]:
    """The lane whose centerline is nearest y (2,) metres by segment distance (ties: lowest id), and the distance.

    (-1, NaN) without a centerline segment.
    """
    if not lanes.num_segments:
        return -1, float("nan")
    dist, lane = nearest_centerline(np.asarray(y, dtype=np.float64).reshape(1, 2), lanes)
    return int(lane[0]), float(dist[0])
