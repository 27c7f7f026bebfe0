"""Bounds on the goal lattice of one sample, checked before any lattice is built (docs/bounds.md).

The candidates of a sample lie within `radius_m` of its lanes, and its lanes lie in (or cross) its map window,
so the lattice cells of the window's square, dilated by the radius, bound the candidates from the options
alone: `window_cells(half_width_m, radius_m, spacing_m) = (floor(2 (W + r) / s) + 1)^2`. `dtnt sample-goals`
refuses a run whose largest window would exceed the cap (`--max-candidates`, default bounds.MAX_CANDIDATES) before
it reads a shard, with the number and the finest spacing that fits. A lane crossing the window can reach
beyond it, so each sample is also checked on the cells of its lanes' bounding box, dilated by the radius
(`lane_box_cells`): a sample above the cap is a recorded skip (`too_large`) before its lattice is built.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from dtnt_pipeline.errors import StageError

# MAX_CANDIDATES (2,000,000, kept with every other cap in dtnt_pipeline.bounds): about 16 MB of float32 points
# per sample in the goals shard and as many heatmap probabilities, and ~100 B per candidate of working memory
# while the lattice is built; the paper's setting (1 m spacing, 3 m radius, a 50 m window) makes at most 11,449.


def _cells(extent_m: Fraction, spacing_m: float) -> int:
    """Lattice cells along a closed extent of `extent_m` metres: exact integer arithmetic on the floats' values,
    so --spacing-m 5e-324 or --radius-m 1e308 give a (huge) count, never an overflow."""
    return math.floor(extent_m / Fraction(spacing_m)) + 1


def window_cells(half_width_m: float, radius_m: float, spacing_m: float) -> int:
    """Lattice cells in the square of half-width `half_width_m + radius_m`: at most this many candidates."""
    side = _cells(2 * (Fraction(half_width_m) + Fraction(radius_m)), spacing_m)
    return side * side


def finest_spacing_m(half_width_m: float, radius_m: float, limit: int) -> float | None:
    """The smallest spacing (metres, rounded up to 3 significant digits) whose window_cells fit `limit`; None
    when no float spacing would (a radius near the float range)."""
    exact = 2 * (Fraction(half_width_m) + Fraction(radius_m)) / max(math.isqrt(limit) - 1, 1)
    try:
        spacing = float(exact)
    except OverflowError:
        return None
    if not 0 < spacing < 1e300:
        return None if spacing else 0.0
    digits = 2 - math.floor(math.log10(spacing))
    rounded = math.ceil(Fraction(spacing) * Fraction(10) ** digits) / Fraction(10) ** digits
    return float(rounded)


def check_window(spacing_m: float, radius_m: float, half_width_m: float, limit: int) -> None:
    """StageError, before any work, when a sample's lattice could exceed `limit` candidates (module doc)."""
    count = window_cells(half_width_m, radius_m, spacing_m)
    if count <= limit:
        return
    finest = finest_spacing_m(half_width_m, radius_m, limit)
    coarser = f"use --spacing-m {finest:g} or more, " if finest is not None else ""
    raise StageError(
        f"--spacing-m {spacing_m:g} with --radius-m {radius_m:g} in a map window of half-width {half_width_m:g} m "
        f"(the largest of the samples) makes up to {count_text(count)} goal candidates per sample, above the limit of "
        f"{limit:,} (--max-candidates): "
        f"{coarser}a smaller --radius-m, or raise --max-candidates"
    )


def count_text(count: int) -> str:
    """A count for a message: 11,449 exactly up to 10^15, else its order of magnitude ("about 10^42")."""
    return f"{count:,}" if count <= 10**15 else f"about 10^{len(str(count)) - 1}"


def lane_box_cells(points_m: np.ndarray, radius_m: float, spacing_m: float) -> int:
    """Lattice cells of the bounding box of a sample's lane points (N, 2) metres (centerline ends and polygon
    rings) dilated by `radius_m`: at most this many candidates (0 without any point)."""
    points = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
    if not len(points):
        return 0
    low, high = points.min(axis=0), points.max(axis=0)
    width, height = (
        Fraction(float(b)) - Fraction(float(a)) + 2 * Fraction(radius_m) for a, b in zip(low, high, strict=True)
    )
    return _cells(width, spacing_m) * _cells(height, spacing_m)
