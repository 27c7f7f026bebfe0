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

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

TOL_M = 1e-9
EPS_M = 1e-6  # safety margin of the enumeration (far above float64 error), removed by the exact test
REGIONS = ("centerline", "polygon", "both")
MAX_PAIRS_PER_CHUNK = 1 << 21  # bounds the memory of one pass (about 100 MB of temporaries)
MAX_DENSE_CELLS = 1 << 22  # above this bounding-box size, duplicates are merged by sorting instead

_EMPTY_CELLS = np.zeros((0, 2), dtype=np.int64)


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
    points = np.concatenate([np.asarray(c, dtype=np.float64).reshape(-1, 2) for c in centerlines] or [_pts()])
    segments, owner = polyline_segments(points, offsets)
    order = np.argsort(ids[owner], kind="stable")
    rings = polygons or {}
    ring_lane = np.array(sorted(rings), dtype=np.int32)
    ring_list = [np.asarray(rings[int(k)], dtype=np.float64).reshape(-1, 2) for k in ring_lane]
    return LaneGeometry(
        segments=segments[order],
        segment_lane=ids[owner][order].astype(np.int32),
        ring_points=np.concatenate(ring_list) if ring_list else _pts(),
        ring_offsets=np.concatenate([[0], np.cumsum([len(r) for r in ring_list])]).astype(np.int64),
        ring_lane=ring_lane,
    )


def _pts() -> np.ndarray:
    return np.zeros((0, 2), dtype=np.float64)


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


def _ragged_arange(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For counts (K,): (sum,) owner index and (sum,) position 0..count-1 within the owner."""
    owner = np.repeat(np.arange(len(counts)), counts)
    starts = np.cumsum(counts) - counts
    return owner, np.arange(int(counts.sum())) - starts[owner]


def _wide_ranges(lo: np.ndarray, hi: np.ndarray, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(K,) first and last lattice index of [lo, hi] widened by one cell (an exact test follows)."""
    first = np.floor(lo / spacing_m).astype(np.int64) - 1
    last = np.ceil(hi / spacing_m).astype(np.int64) + 1
    return first, np.maximum(last, first)


def _index_ranges(lo: np.ndarray, hi: np.ndarray, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(K,) first and last lattice index k with lo - EPS_M <= k * spacing_m <= hi + EPS_M (may be empty)."""
    first = np.ceil((lo - EPS_M) / spacing_m).astype(np.int64)
    last = np.floor((hi + EPS_M) / spacing_m).astype(np.int64)
    return first, last


def segment_d2(px: np.ndarray, py: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(K,) float64 squared distance metres^2 from points (px, py) (K,) to segments (K, 4), elementwise."""
    ax, ay, bx, by = segments[:, 0], segments[:, 1], segments[:, 2], segments[:, 3]
    dx, dy = bx - ax, by - ay
    len2 = dx * dx + dy * dy
    t = (px - ax) * dx + (py - ay) * dy
    t = np.clip(np.divide(t, len2, out=np.zeros_like(t), where=len2 > 0), 0.0, 1.0)
    ex, ey = px - (ax + t * dx), py - (ay + t * dy)
    return ex * ex + ey * ey


@dataclass(frozen=True)
class _Spans:
    """Per lattice column near a segment (C,): segment, column i, first row, row count, x metres."""

    seg: np.ndarray
    col: np.ndarray
    row0: np.ndarray
    rows: np.ndarray
    x: np.ndarray


def _column_spans(segments: np.ndarray, spacing_m: float, reach_m: float) -> _Spans:
    """Lattice columns near each segment, each with a row range holding every cell within reach_m.

    For the column x = i * spacing_m the segment is clipped to |x' - x| <= reach_m + EPS_M; a cell within
    reach_m of the segment lies within reach_m (in y) of the clipped part's y range. Steep segments (|dy| >=
    1000 |dx|) use their whole y range, so no division amplifies rounding errors.
    """
    ax, ay, bx, by = (segments[:, k] for k in range(4))
    c0, c1 = _index_ranges(np.minimum(ax, bx) - reach_m, np.maximum(ax, bx) + reach_m, spacing_m)
    seg, pos = _ragged_arange(np.maximum(c1 - c0 + 1, 0))
    col = c0[seg] + pos
    x = col * spacing_m
    ax, ay, dx, dy = ax[seg], ay[seg], bx[seg] - ax[seg], by[seg] - ay[seg]
    steep = np.abs(dx) * 1e3 <= np.abs(dy)
    safe_dx = np.where(steep, 1.0, dx)
    ta = (x - reach_m - EPS_M - ax) / safe_dx
    tb = (x + reach_m + EPS_M - ax) / safe_dx
    t0 = np.where(steep, 0.0, np.clip(np.minimum(ta, tb), 0.0, 1.0))
    t1 = np.where(steep, 1.0, np.clip(np.maximum(ta, tb), 0.0, 1.0))
    y0, y1 = ay + t0 * dy, ay + t1 * dy
    r0, r1 = _index_ranges(np.minimum(y0, y1) - reach_m, np.maximum(y0, y1) + reach_m, spacing_m)
    return _Spans(seg=seg, col=col, row0=r0, rows=np.maximum(r1 - r0 + 1, 0), x=x)


def _chunks(counts: np.ndarray) -> list[slice]:
    """Slices of consecutive items whose counts sum to at most MAX_PAIRS_PER_CHUNK (one item at least)."""
    ends = np.cumsum(counts)
    bounds, start = [], 0
    while start < len(counts):
        base = ends[start - 1] if start else 0
        stop = max(int(np.searchsorted(ends, base + MAX_PAIRS_PER_CHUNK, side="right")), start + 1)
        bounds.append(slice(start, stop))
        start = stop
    return bounds


@dataclass(frozen=True)
class NearPairs:
    """(lattice cell, segment) pairs: (K,) int64 column i, row j, segment index; (K,) float64 d2 metres^2."""

    col: np.ndarray
    row: np.ndarray
    seg: np.ndarray
    d2: np.ndarray


def _span_pairs(segments: np.ndarray, spans: _Spans, part: slice, spacing_m: float) -> NearPairs:
    """Every cell of the spans in `part` with its squared distance to the span's segment."""
    rows = spans.rows[part]
    seg = spans.seg[part]
    ax, ay, bx, by = (segments[seg, k] for k in range(4))
    dx, dy = bx - ax, by - ay
    len2 = dx * dx + dy * dy
    inv = np.divide(1.0, len2, out=np.zeros_like(len2), where=len2 > 0)
    qx = spans.x[part] - ax
    span, pos = _ragged_arange(rows)
    row = spans.row0[part][span] + pos
    qy = row * spacing_m - ay[span]
    dx_p, dy_p = dx[span], dy[span]
    t = np.clip((qx[span] * dx_p + qy * dy_p) * inv[span], 0.0, 1.0)
    ex, ey = qx[span] - t * dx_p, qy - t * dy_p
    return NearPairs(col=spans.col[part][span], row=row, seg=seg[span], d2=ex * ex + ey * ey)


def near_pairs(segments: np.ndarray, spacing_m: float, radius_m: float) -> NearPairs:
    """Every (lattice cell, segment) pair at distance <= radius_m + TOL_M, grouped by segment in order.

    segments: (S, 4) float64 metres; spacing_m > 0; radius_m >= 0. Work is chunked (MAX_PAIRS_PER_CHUNK).
    """
    empty = np.zeros(0, dtype=np.int64)
    if not len(segments):
        return NearPairs(col=empty, row=empty, seg=empty, d2=np.zeros(0))
    spans = _column_spans(segments, spacing_m, radius_m + TOL_M)
    limit = (radius_m + TOL_M) ** 2
    parts = []
    for part in _chunks(spans.rows):
        pairs = _span_pairs(segments, spans, part, spacing_m)
        keep = pairs.d2 <= limit
        parts.append(NearPairs(pairs.col[keep], pairs.row[keep], pairs.seg[keep], pairs.d2[keep]))
    if not parts:
        return NearPairs(col=empty, row=empty, seg=empty, d2=np.zeros(0))
    if len(parts) == 1:
        return parts[0]
    return NearPairs(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("col", "row", "seg", "d2")))


@dataclass(frozen=True)
class _Grid:
    """The bounding box of a set of cells: origin column/row, width, height (row-major keys)."""

    i0: int
    j0: int
    width: int
    height: int

    def keys(self, col: np.ndarray, row: np.ndarray) -> np.ndarray:
        """(K,) int64 row-major keys of cells inside the box."""
        return (row - self.j0) * self.width + (col - self.i0)

    def cells(self, keys: np.ndarray) -> np.ndarray:
        """(N, 2) int64 cells (i, j) of keys."""
        return np.column_stack([keys % self.width + self.i0, keys // self.width + self.j0])


def _grid(col: np.ndarray, row: np.ndarray) -> _Grid:
    """The bounding box of non-empty cell arrays (K,)."""
    i0, j0 = int(col.min()), int(row.min())
    return _Grid(i0=i0, j0=j0, width=int(col.max()) - i0 + 1, height=int(row.max()) - j0 + 1)


def _unique_cells(cells: np.ndarray) -> np.ndarray:
    """(N, 2) int64 unique cells sorted row-major (by j, then i)."""
    if not len(cells):
        return _EMPTY_CELLS
    grid = _grid(cells[:, 0], cells[:, 1])
    keys = grid.keys(cells[:, 0], cells[:, 1])
    if grid.width * grid.height > MAX_DENSE_CELLS:
        return grid.cells(np.unique(keys))
    seen = np.zeros(grid.width * grid.height, dtype=bool)
    seen[keys] = True
    return grid.cells(np.flatnonzero(seen))


def _min_by_key(keys: np.ndarray, d2: np.ndarray, lane: np.ndarray, num_keys: int) -> tuple[np.ndarray, ...]:
    """Unique keys (K,) sorted, with per key the smallest d2 and the lowest lane reaching it.

    Dense scatter-min over the bounding box when it has at most MAX_DENSE_CELLS cells, else a sort.
    """
    if num_keys <= MAX_DENSE_CELLS:
        best = np.full(num_keys, np.inf)
        np.minimum.at(best, keys, d2)
        win = d2 == best[keys]
        lanes = np.full(num_keys, np.iinfo(np.int32).max, dtype=np.int32)
        np.minimum.at(lanes, keys[win], lane[win])
        unique = np.flatnonzero(best < np.inf)
        return unique, best[unique], lanes[unique]
    order = np.lexsort((lane, d2, keys))
    keys, d2, lane = keys[order], d2[order], lane[order]
    first = np.flatnonzero(np.diff(keys, prepend=-1) != 0)
    return keys[first], d2[first], lane[first]


@dataclass(frozen=True)
class NearCells:
    """Cells within the radius of a centerline.

    cells: (N, 2) int64 sorted row-major; d2: (N,) float64 metres^2 to the nearest centerline; lane: (N,)
    int32 its lane (lowest id on ties); fallback: (N,) bool, within the radius of a lane that has no polygon.
    """

    cells: np.ndarray
    d2: np.ndarray
    lane: np.ndarray
    fallback: np.ndarray


def near_cells(lanes: LaneGeometry, spacing_m: float, radius_m: float) -> NearCells:
    """The lattice cells within radius_m (+ TOL_M) of any centerline of `lanes`, with their nearest lane."""
    pairs = near_pairs(lanes.segments, spacing_m, radius_m)
    if not len(pairs.d2):
        return NearCells(_EMPTY_CELLS, np.zeros(0), np.zeros(0, dtype=np.int32), np.zeros(0, dtype=bool))
    grid = _grid(pairs.col, pairs.row)
    keys = grid.keys(pairs.col, pairs.row)
    lane = lanes.segment_lane[pairs.seg]
    unique, best, best_lane = _min_by_key(keys, pairs.d2, lane, grid.width * grid.height)
    if len(lanes.ring_lane):
        fallback = np.isin(unique, keys[~np.isin(lane, lanes.ring_lane)])
    else:
        fallback = np.ones(len(unique), dtype=bool)
    return NearCells(cells=grid.cells(unique), d2=best, lane=best_lane, fallback=fallback)


def _row_crossings(edges: np.ndarray, ring: np.ndarray, spacing_m: float) -> tuple[np.ndarray, ...]:
    """Crossings of lattice rows with ring edges (half-open rule: y0 <= y < y1 or y1 <= y < y0).

    edges: (E, 4) metres; ring: (E,) int polygon of each edge. Returns (C,) ring, row j and crossing x metres.
    """
    first, last = _wide_ranges(np.minimum(edges[:, 1], edges[:, 3]), np.maximum(edges[:, 1], edges[:, 3]), spacing_m)
    edge, pos = _ragged_arange(last - first + 1)
    row = first[edge] + pos
    y = row * spacing_m
    ax, ay, bx, by = (edges[edge, k] for k in range(4))
    cross = (ay > y) != (by > y)
    ax, ay, bx, by, y = ax[cross], ay[cross], bx[cross], by[cross], y[cross]
    x = ax + (y - ay) * (bx - ax) / (by - ay)
    return ring[edge[cross]], row[cross], x


def _interior_cells(ring: np.ndarray, row: np.ndarray, x: np.ndarray, spacing_m: float) -> np.ndarray:
    """(N, 2) cells with x in [x_2k, x_2k+1) of the sorted crossings of each (ring, row): even-odd interior.

    Each (ring, row) has an even number of crossings under the half-open rule, so consecutive sorted pairs
    never straddle two groups.
    """
    order = np.lexsort((x, row, ring))
    row, x = row[order], x[order]
    start, stop = x[0::2], x[1::2]
    first, last = _wide_ranges(start, stop, spacing_m)
    span, pos = _ragged_arange(last - first + 1)
    col = first[span] + pos
    px = col * spacing_m
    inside = (px >= start[span]) & (px < stop[span])
    return np.column_stack([col[inside], row[0::2][span][inside]])


def polygon_cells(ring_points: np.ndarray, ring_offsets: np.ndarray, spacing_m: float) -> np.ndarray:
    """Lattice cells (N, 2) int64, unique, sorted row-major, inside a ring (even-odd) or within TOL_M of one.

    ring_points: (Q, 2) metres; ring_offsets: (G + 1,) int64 CSR (rings not closed: the last point joins the
    first; a ring of one point gives nothing).
    """
    edges = ring_edges(ring_points, ring_offsets)
    if not len(edges):
        return _EMPTY_CELLS
    lengths = np.diff(ring_offsets)
    owner = np.repeat(np.arange(len(lengths)), lengths)[np.repeat(lengths >= 2, lengths)]
    ring, row, x = _row_crossings(edges, owner, spacing_m)
    inside = _interior_cells(ring, row, x, spacing_m) if len(x) else _EMPTY_CELLS
    boundary = near_pairs(edges, spacing_m, 0.0)
    return _unique_cells(np.concatenate([inside, np.column_stack([boundary.col, boundary.row])]))


def _brute_nearest(points: np.ndarray, lanes: LaneGeometry) -> tuple[np.ndarray, np.ndarray]:
    """(N,) squared distance metres^2 to the nearest centerline and its lane (lowest id on ties), chunked."""
    num_seg = lanes.num_segments
    best = np.full(len(points), np.inf)
    lane = np.zeros(len(points), dtype=np.int32)
    step = max(1, MAX_PAIRS_PER_CHUNK // max(1, num_seg))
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
    grid = _grid(both[:, 0], both[:, 1])
    near_keys = grid.keys(near.cells[:, 0], near.cells[:, 1])
    keys = grid.keys(cells[:, 0], cells[:, 1])
    pos = np.minimum(np.searchsorted(near_keys, keys), max(len(near_keys) - 1, 0))
    found = near_keys[pos] == keys if len(near_keys) else np.zeros(len(keys), dtype=bool)
    lane = near.lane[pos] if len(near_keys) else np.zeros(len(keys), dtype=np.int32)
    if not found.all():
        _, lane[~found] = _brute_nearest(cells[~found] * spacing_m, lanes)
    return lane.astype(np.int32)


def goal_candidates(
    lanes: LaneGeometry, spacing_m: float = 1.0, radius_m: float = 3.0, region: str = "centerline"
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
        cells = _unique_cells(np.concatenate([buffer, polygon_cells(lanes.ring_points, lanes.ring_offsets, spacing_m)]))
        lane = _lanes_of(cells, near, lanes, spacing_m) if len(cells) else near.lane[:0]
    return Candidates(cells=cells, points_m=cells * spacing_m, lane=lane, spacing_m=spacing_m)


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
    bounds = np.flatnonzero(((kinds == 1) | (kinds == 2)) & (parents >= 0) & (np.diff(offsets) > 0))
    bounds = bounds[kinds[parents[bounds]] == 0]
    side = np.zeros((2, len(kinds)), dtype=bool)
    side[kinds[bounds] - 1, parents[bounds]] = True
    bounds = bounds[side[0, parents[bounds]] & side[1, parents[bounds]]]
    is_right = kinds[bounds] == 2
    bounds = bounds[np.lexsort((np.where(is_right, -bounds, bounds), is_right, parents[bounds]))]
    lengths = offsets[bounds + 1] - offsets[bounds]
    piece, pos = _ragged_arange(lengths)
    right = kinds[bounds][piece] == 2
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
    is_lane = kinds[owner] == 0
    ring_points, ring_offsets, ring_lane = _pts(), np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int32)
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
