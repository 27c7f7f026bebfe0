"""Polygon rasterising: the lattice cells inside (or within TOL_M of) lane polygon rings, by the even-odd rule."""

from __future__ import annotations

import numpy as np

from dtnt_pipeline.goals.grid_search import EMPTY_CELLS, near_pairs, unique_cells
from dtnt_pipeline.goals.lane_geometry import ring_edges
from dtnt_pipeline.goals.ragged import ragged_arange, wide_ranges


def _row_crossings(edges: np.ndarray, ring: np.ndarray, spacing_m: float) -> tuple[np.ndarray, ...]:
    """Crossings of lattice rows with ring edges (half-open rule: y0 <= y < y1 or y1 <= y < y0).

    edges: (E, 4) metres; ring: (E,) int polygon of each edge. Returns (C,) ring, row j and crossing x metres.
    """
    first, last = wide_ranges(np.minimum(edges[:, 1], edges[:, 3]), np.maximum(edges[:, 1], edges[:, 3]), spacing_m)
    edge, pos = ragged_arange(last - first + 1)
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
    first, last = wide_ranges(start, stop, spacing_m)
    span, pos = ragged_arange(last - first + 1)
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
        return EMPTY_CELLS
    lengths = np.diff(ring_offsets)
    owner = np.repeat(np.arange(len(lengths)), lengths)[np.repeat(lengths >= 2, lengths)]
    ring, row, x = _row_crossings(edges, owner, spacing_m)
    inside = _interior_cells(ring, row, x, spacing_m) if len(x) else EMPTY_CELLS
    boundary = near_pairs(edges, spacing_m, 0.0)
    return unique_cells(np.concatenate([inside, np.column_stack([boundary.col, boundary.row])]))
