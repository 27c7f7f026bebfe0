"""The goal lattice spacing: its one default, and the one function that reads a work directory's.

Every place that splits heatmap cells into sub-goals (the offline optimiser of `dtnt pseudo-label`, the
set-predictor targets, the `optimize` selector, `--head-choice refined`) and the heatmap cut-off (per 1 m^2,
scaled by the cell area) needs the cell size, which is the spacing the goals were sampled at (`dtnt
sample-goals --spacing-m`), not a fixed 1 m. The goals manifest records it (`spacing_m`) and the heatmaps
manifest again (`cell_size_m`, written with the heatmaps), so a consumer of the heatmaps reads it where it reads
them. A stage that finds no valid spacing stops with one line naming the manifest and the command to re-run;
there is no fallback.
"""

from __future__ import annotations

import math
from pathlib import Path

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io.naming import MANIFEST_FILE
from dtnt_pipeline.workdir import GOALS, HEATMAPS, VECTORS, Stage

DEFAULT_SPACING_M = 1.0  # the paper's lattice: the default of `dtnt sample-goals --spacing-m` (GoalConfig)

# where each stage's manifest config records the spacing its rows are on
SPACING_FIELDS = {GOALS.name: "spacing_m", HEATMAPS.name: "cell_size_m"}


def lattice_spacing_m(data_dir: Path, stage: Stage = GOALS, *, stage_dir: Path | None = None) -> float:
    """The lattice spacing (metres, > 0) of DATA's goals as `stage`'s manifest records it: GOALS (its
    spacing_m: for what runs stage 1 on the goals) or HEATMAPS (its cell_size_m: for what reads the heatmaps).
    stage_dir: the stage's folder when it is not DATA/<stage>.

    StageError, naming the manifest and the fix, when the stage is missing or incomplete or its manifest
    records no valid spacing (for a missing goals stage of a directory without vectors either: the vectors',
    whose command comes first).
    """
    stage_dir = stage.dir(Path(data_dir)) if stage_dir is None else Path(stage_dir)
    if stage is GOALS and not (stage_dir / MANIFEST_FILE).exists():
        VECTORS.require(VECTORS.dir(Path(data_dir)))
    manifest = stage.require(stage_dir)
    key = SPACING_FIELDS[stage.name]
    spacing = manifest.get("config", {}).get(key)
    if isinstance(spacing, bool) or not isinstance(spacing, int | float) or not math.isfinite(spacing) or spacing <= 0:
        raise StageError(
            f"{stage_dir / MANIFEST_FILE} records no valid lattice spacing ({key}: {spacing!r}): re-run "
            f"`{stage.command}` with --overwrite to write it"
        )
    return float(spacing)


def same_spacing_m(data_dirs: list[Path], stage: Stage = GOALS) -> float:
    """The lattice spacing shared by several work directories (train and validation) as `stage` records it;
    StageError when they differ."""
    spacings = {Path(d): lattice_spacing_m(d, stage) for d in data_dirs}
    if len(set(spacings.values())) > 1:
        listed = ", ".join(f"{d}: {s:g} m" for d, s in spacings.items())
        raise StageError(f"the work directories were sampled at different goal spacings ({listed})")
    return next(iter(spacings.values()))
