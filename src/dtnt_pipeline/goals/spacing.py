"""The goal lattice spacing of a work directory, as its goals manifest records it.

Every place that splits heatmap cells into sub-goals (the offline optimiser of `dtnt pseudo-label`, the
set-predictor targets, the `optimize` selector) needs the cell size, which is the spacing the goals were
sampled at (`dtnt sample-goals --spacing-m`), not a fixed 1 m.
"""

from __future__ import annotations

import math
from pathlib import Path

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.workdir import GOALS, WorkDir

# heatmaps written without a goals stage (DATA/goals absent: external or hand-made heatmaps) are on this lattice
NO_GOALS_SPACING_M = 1.0


def goal_spacing_m(data_dir: Path) -> float:
    """The lattice spacing (metres, > 0) of DATA/goals, from its manifest's config.

    NO_GOALS_SPACING_M when DATA/goals does not exist at all. Raises StageError when DATA/goals exists but is
    not a complete goals stage, or its manifest names no valid spacing.
    """
    goals_dir = WorkDir(data_dir).goals
    if not goals_dir.exists():
        return NO_GOALS_SPACING_M
    manifest = GOALS.require(goals_dir)
    spacing = manifest.get("config", {}).get("spacing_m")
    if not isinstance(spacing, int | float) or not math.isfinite(spacing) or spacing <= 0:
        raise StageError(f"{goals_dir}/_manifest.json records no valid spacing_m (got {spacing!r})")
    return float(spacing)


def same_spacing_m(data_dirs: list[Path]) -> float:
    """The goal spacing shared by several work directories (train and validation); StageError when they differ."""
    spacings = {Path(d): goal_spacing_m(d) for d in data_dirs}
    if len(set(spacings.values())) > 1:
        listed = ", ".join(f"{d}: {s:g} m" for d, s in spacings.items())
        raise StageError(f"the work directories were sampled at different goal spacings ({listed})")
    return next(iter(spacings.values()))
