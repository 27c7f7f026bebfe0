"""Lane geometry for the goal lattice: centerline segments, lane polygon rings, lanes from map vectors."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dtnt_pipeline.goals.ragged import empty_points, ragged_arange
from dtnt_pipeline.raw.scenario import PolylineKind

TOL_M = 1e-9


@dataclass(frozen=True)
class LaneGeometry:
    """The lanes of one sample in its normalised frame.

    segments: (S, 4) float64 metres ``[x0, y0, x1, y1]`` of every centerline segment, sorted by lane;
    segment_lane: (S,) int32 lane id of each segment (the map-polyline index of the centerline);
    ring_points: (Q, 2) float64 metres, the lane polygons' rings (not closed; the last point joins the first);
    ring_offsets: (G + 1,) int64 CSR offsets into ring_points; ring_lane: (G,) int32 lane id of each polygon.
    """

    segments: np.ndarray
    segment_lane: np.ndarray
    ring_points: np.ndarray
    ring_offsets: np.ndarray
    ring_lane: np.ndarray

    @property
    def num_segments(self) -> int:
        """Number of centerline segments S."""
        return int(self.segments.shape[0])

    @property
    def vertices(self) -> tuple[np.ndarray, np.ndarray]:
        """(2S, 2) float64 metres every segment end point (duplicates kept) and (2S,) int32 its lane id."""
        points = np.concatenate([self.segments[:, :2], self.segments[:, 2:]])
        return points, np.concatenate([self.segment_lane, self.segment_lane])


def polyline_segments(points: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segments of CSR polylines.

    points: (P, 2) metres; offsets: (L + 1,) int. Returns (S, 4) float64 ``[x0, y0, x1, y1]`` between
    consecutive points of each polyline and (S,) int64 index of the polyline of each (a one-point polyline
    gives one zero-length segment, an empty one none).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    offsets = np.asarray(offsets, dtype=np.int64)
    lengths = np.diff(offsets)
    owner = np.repeat(np.arange(len(lengths)), lengths)
    starts = np.flatnonzero(np.diff(owner, append=-1) == 0)
    singles = offsets[:-1][lengths == 1]
    a = np.concatenate([starts, singles])
    b = np.concatenate([starts + 1, singles])
    order = np.argsort(a, kind="stable")
    a, b = a[order], b[order]
    return np.column_stack([points[a], points[b]]), owner[a]


def lanes_from_polylines(
    centerlines: Sequence[np.ndarray],
    lane_ids: Sequence[int] | None = None,
    polygons: Mapping[int, np.ndarray] | None = None,
) -> LaneGeometry:
    """LaneGeometry from a list of centerlines.

    centerlines: L arrays (n_l, 2) metres; lane_ids: L ints (default 0..L-1); polygons: lane id -> (n, 2)
    ring metres (not closed), for the lanes that have one.
    """
    ids = np.arange(len(centerlines)) if lane_ids is None else np.asarray(lane_ids, dtype=np.int64)
    lengths = [len(c) for c in centerlines]
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    points = np.concatenate([np.asarray(c, dtype=np.float64).reshape(-1, 2) for c in centerlines] or [empty_points()])
    segments, owner = polyline_segments(points, offsets)
    order = np.argsort(ids[owner], kind="stable")
    rings = polygons or {}
    ring_lane = np.array(sorted(rings), dtype=np.int32)
    ring_list = [np.asarray(rings[int(k)], dtype=np.float64).reshape(-1, 2) for k in ring_lane]
    return LaneGeometry(
        segments=segments[order],
        segment_lane=ids[owner][order].astype(np.int32),
        ring_points=np.concatenate(ring_list) if ring_list else empty_points(),
        ring_offsets=np.concatenate([[0], np.cumsum([len(r) for r in ring_list])]).astype(np.int64),
        ring_lane=ring_lane,
    )


def ring_edges(ring_points: np.ndarray, ring_offsets: np.ndarray) -> np.ndarray:
    """(E, 4) float64 metres, the edges of CSR rings including each closing edge (last point -> first)."""
    lengths = np.diff(ring_offsets)
    keep = lengths >= 2
    owner = np.repeat(np.arange(len(lengths)), lengths)
    index = np.arange(len(owner))
    nxt = index + 1
    last = ring_offsets[1:][lengths > 0] - 1
    nxt[last] = ring_offsets[:-1][lengths > 0]
    use = keep[owner]
    return np.column_stack([ring_points[index[use]], ring_points[nxt[use]]])


def segment_d2(px: np.ndarray, py: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(K,) float64 squared distance metres^2 from points (px, py) (K,) to segments (K, 4), elementwise."""
    ax, ay, bx, by = segments[:, 0], segments[:, 1], segments[:, 2], segments[:, 3]
    dx, dy = bx - ax, by - ay
    len2 = dx * dx + dy * dy
    t = (px - ax) * dx + (py - ay) * dy
    t = np.clip(np.divide(t, len2, out=np.zeros_like(t), where=len2 > 0), 0.0, 1.0)
    ex, ey = px - (ax + t * dx), py - (ay + t * dy)
    return ex * ex + ey * ey


def vector_polyline_points(
    map_vectors: np.ndarray, vector_polyline: np.ndarray, num_polylines: int
) -> tuple[np.ndarray, np.ndarray]:
    """CSR points of the map polylines of a vectors row.

    map_vectors: (V, >=4) metres ``[x0, y0, x1, y1, ...]`` sorted by polyline; vector_polyline: (V,) int.
    Returns points (P, 2) float64 metres (each polyline's vector starts, then its last vector's end) and
    offsets (num_polylines + 1,) int64; a polyline with no vector has no point.
    """
    vec = np.asarray(map_vectors, dtype=np.float64).reshape(len(vector_polyline), -1)
    owner = np.asarray(vector_polyline, dtype=np.int64)
    is_last = np.diff(owner, append=-1) != 0
    keys = np.concatenate([2 * np.arange(len(owner)), 2 * np.flatnonzero(is_last) + 1])
    points = np.concatenate([vec[:, 0:2], vec[is_last, 2:4]])[np.argsort(keys, kind="stable")]
    counts = np.bincount(owner, minlength=num_polylines) + np.bincount(owner[is_last], minlength=num_polylines)
    return points, np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def _lane_rings(
    points: np.ndarray, offsets: np.ndarray, kinds: np.ndarray, parents: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR rings (points, offsets, lane ids sorted) of the centerlines having both boundary sides.

    A ring is the left boundaries' points (pieces in polyline order) followed by the right boundaries' path
    (pieces in polyline order) reversed.
    """
    bounds = np.flatnonzero(
        ((kinds == PolylineKind.LANE_BOUNDARY_LEFT) | (kinds == PolylineKind.LANE_BOUNDARY_RIGHT))
        & (parents >= 0)
        & (np.diff(offsets) > 0)
    )
    bounds = bounds[kinds[parents[bounds]] == PolylineKind.LANE_CENTERLINE]
    side = np.zeros((2, len(kinds)), dtype=bool)
    side[kinds[bounds] - 1, parents[bounds]] = True
    bounds = bounds[side[0, parents[bounds]] & side[1, parents[bounds]]]
    is_right = kinds[bounds] == PolylineKind.LANE_BOUNDARY_RIGHT
    bounds = bounds[np.lexsort((np.where(is_right, -bounds, bounds), is_right, parents[bounds]))]
    lengths = offsets[bounds + 1] - offsets[bounds]
    piece, pos = ragged_arange(lengths)
    right = kinds[bounds][piece] == PolylineKind.LANE_BOUNDARY_RIGHT
    index = np.where(right, offsets[bounds + 1][piece] - 1 - pos, offsets[bounds][piece] + pos)
    lane = np.unique(parents[bounds])
    per_lane = np.bincount(parents[bounds], weights=lengths, minlength=len(kinds))[lane].astype(np.int64)
    ring_offsets = np.concatenate([[0], np.cumsum(per_lane)]).astype(np.int64)
    return points[index], ring_offsets, lane.astype(np.int32)


def lanes_from_map_vectors(
    map_vectors: np.ndarray,
    vector_polyline: np.ndarray,
    kinds: np.ndarray,
    parents: np.ndarray,
    with_polygons: bool = True,
) -> LaneGeometry:
    """LaneGeometry of a vectors row: every kind-0 polyline is a lane, its id is its map-polyline index.

    map_vectors: (V, 5) metres; vector_polyline: (V,) int; kinds: (M,) PolylineKind; parents: (M,) int
    (boundary -> its centerline). A lane's polygon is its left boundaries' points (in polyline order) followed
    by its right boundaries' points reversed; lanes lacking either side have none. with_polygons=False skips
    building them (centerline region).
    """
    kinds = np.asarray(kinds)
    owner = np.asarray(vector_polyline, dtype=np.int64)
    vec = np.asarray(map_vectors, dtype=np.float64).reshape(len(owner), -1)
    is_lane = kinds[owner] == PolylineKind.LANE_CENTERLINE
    ring_points, ring_offsets, ring_lane = empty_points(), np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int32)
    if with_polygons and np.any(kinds > 0):
        points, offsets = vector_polyline_points(vec, owner, len(kinds))
        ring_points, ring_offsets, ring_lane = _lane_rings(points, offsets, kinds, np.asarray(parents))
    return LaneGeometry(
        segments=vec[is_lane, :4],
        segment_lane=owner[is_lane].astype(np.int32),
        ring_points=ring_points,
        ring_offsets=ring_offsets,
        ring_lane=ring_lane,
    )
