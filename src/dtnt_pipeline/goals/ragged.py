"""Ragged-array helpers for the goal lattice: flattened ranges, lattice index ranges, chunking by pair count."""

from __future__ import annotations

import numpy as np

EPS_M = 1e-6  # safety margin of the enumeration (far above float64 error), removed by the exact test


MAX_PAIRS_PER_CHUNK = 1 << 21  # bounds the memory of one pass (about 100 MB of temporaries)


def empty_points() -> np.ndarray:
    """(0, 2) float64: no points."""
    return np.zeros((0, 2), dtype=np.float64)


def ragged_arange(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For counts (K,): (sum,) owner index and (sum,) position 0..count-1 within the owner."""
    owner = np.repeat(np.arange(len(counts)), counts)
    starts = np.cumsum(counts) - counts
    return owner, np.arange(int(counts.sum())) - starts[owner]


def wide_ranges(lo: np.ndarray, hi: np.ndarray, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(K,) first and last lattice index of [lo, hi] widened by one cell (an exact test follows)."""
    first = np.floor(lo / spacing_m).astype(np.int64) - 1
    last = np.ceil(hi / spacing_m).astype(np.int64) + 1
    return first, np.maximum(last, first)


def index_ranges(lo: np.ndarray, hi: np.ndarray, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(K,) first and last lattice index k with lo - EPS_M <= k * spacing_m <= hi + EPS_M (may be empty)."""
    first = np.ceil((lo - EPS_M) / spacing_m).astype(np.int64)
    last = np.floor((hi + EPS_M) / spacing_m).astype(np.int64)
    return first, last


def chunks(counts: np.ndarray) -> list[slice]:
    """Slices of consecutive items whose counts sum to at most MAX_PAIRS_PER_CHUNK (one item at least)."""
    ends = np.cumsum(counts)
    bounds, start = [], 0
    while start < len(counts):
        base = ends[start - 1] if start else 0
        stop = max(int(np.searchsorted(ends, base + MAX_PAIRS_PER_CHUNK, side="right")), start + 1)
        bounds.append(slice(start, stop))
        start = stop
    return bounds
