"""Grid pair search: lattice cells within a radius of centerline segments, found column span by column span."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtnt_pipeline.goals.lane_geometry import TOL_M, LaneGeometry
from dtnt_pipeline.goals.ragged import EPS_M, chunks, index_ranges, ragged_arange

MAX_DENSE_CELLS = 1 << 22  # above this bounding-box size, duplicates are merged by sorting instead


EMPTY_CELLS = np.zeros((0, 2), dtype=np.int64)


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
    c0, c1 = index_ranges(np.minimum(ax, bx) - reach_m, np.maximum(ax, bx) + reach_m, spacing_m)
    seg, pos = ragged_arange(np.maximum(c1 - c0 + 1, 0))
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
    r0, r1 = index_ranges(np.minimum(y0, y1) - reach_m, np.maximum(y0, y1) + reach_m, spacing_m)
    return _Spans(seg=seg, col=col, row0=r0, rows=np.maximum(r1 - r0 + 1, 0), x=x)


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
    span, pos = ragged_arange(rows)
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
    for part in chunks(spans.rows):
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


def cell_grid(col: np.ndarray, row: np.ndarray) -> _Grid:
    """The bounding box of non-empty cell arrays (K,)."""
    i0, j0 = int(col.min()), int(row.min())
    return _Grid(i0=i0, j0=j0, width=int(col.max()) - i0 + 1, height=int(row.max()) - j0 + 1)


def unique_cells(cells: np.ndarray) -> np.ndarray:
    """(N, 2) int64 unique cells sorted row-major (by j, then i)."""
    if not len(cells):
        return EMPTY_CELLS
    grid = cell_grid(cells[:, 0], cells[:, 1])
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
        return NearCells(EMPTY_CELLS, np.zeros(0), np.zeros(0, dtype=np.int32), np.zeros(0, dtype=bool))
    grid = cell_grid(pairs.col, pairs.row)
    keys = grid.keys(pairs.col, pairs.row)
    lane = lanes.segment_lane[pairs.seg]
    unique, best, best_lane = _min_by_key(keys, pairs.d2, lane, grid.width * grid.height)
    if len(lanes.ring_lane):
        fallback = np.isin(unique, keys[~np.isin(lane, lanes.ring_lane)])
    else:
        fallback = np.ones(len(unique), dtype=bool)
    return NearCells(cells=grid.cells(unique), d2=best, lane=best_lane, fallback=fallback)
