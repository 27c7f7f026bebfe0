"""The work directory layout: the one owner of every stage's folder name and schema version.

    WORK_DIR/
      vectors/         dtnt preprocess                 schemas/vectors.py
      goals/           dtnt sample-goals               schemas/goals.py
      heatmaps/        dtnt pseudo-label (stage 1)     schemas/heatmaps.py
      pseudo_labels/   dtnt pseudo-label (optimiser)   schemas/pseudo_labels.py
    OUT/predictions/   dtnt ablation                   schemas/predictions.py

Each `Stage` takes its name (folder and manifest "stage") and schema version from its schema module; code
elsewhere names a stage directory through `WorkDir(path).vectors` (etc.) or `VECTORS.dir(path)` and checks
its manifest with `VECTORS.require(stage_dir)`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dtnt_pipeline.io.manifest import require_stage
from dtnt_pipeline.schemas import goals as gs
from dtnt_pipeline.schemas import heatmaps as hs
from dtnt_pipeline.schemas import predictions as ps
from dtnt_pipeline.schemas import pseudo_labels as pls
from dtnt_pipeline.schemas import vectors as vs


@dataclass(frozen=True)
class Stage:
    """One stage's output: its folder / manifest name, the schema version it writes and the command that
    writes it (named in the messages that ask for it)."""

    name: str
    schema_version: int
    command: str

    def dir(self, work_dir: Path | str) -> Path:
        """This stage's folder inside `work_dir`."""
        return Path(work_dir) / self.name

    def require(self, stage_dir: Path) -> dict[str, Any]:
        """The complete manifest of `stage_dir`, checked to be this stage at this schema version (StageError)."""
        return require_stage(stage_dir, self.name, self.schema_version, self.command)


VECTORS = Stage(vs.STAGE, vs.SCHEMA_VERSION, "dtnt preprocess")
GOALS = Stage(gs.STAGE, gs.SCHEMA_VERSION, "dtnt sample-goals")
HEATMAPS = Stage(hs.STAGE, hs.SCHEMA_VERSION, "dtnt pseudo-label")
PSEUDO_LABELS = Stage(pls.STAGE, pls.SCHEMA_VERSION, "dtnt pseudo-label")
PREDICTIONS = Stage(ps.STAGE, ps.SCHEMA_VERSION, "dtnt ablation")
STAGES = (VECTORS, GOALS, HEATMAPS, PSEUDO_LABELS, PREDICTIONS)


@dataclass(frozen=True, init=False)
class WorkDir:
    """A work directory (`--data` / `--out` of the stage commands) and the folders of its stages."""

    path: Path

    def __init__(self, path: Path | str) -> None:
        object.__setattr__(self, "path", Path(path))

    @property
    def vectors(self) -> Path:
        """WORK_DIR/vectors (dtnt preprocess)."""
        return VECTORS.dir(self.path)

    @property
    def goals(self) -> Path:
        """WORK_DIR/goals (dtnt sample-goals)."""
        return GOALS.dir(self.path)

    @property
    def heatmaps(self) -> Path:
        """WORK_DIR/heatmaps (dtnt pseudo-label, stage-1 heatmaps)."""
        return HEATMAPS.dir(self.path)

    @property
    def pseudo_labels(self) -> Path:
        """WORK_DIR/pseudo_labels (dtnt pseudo-label, optimised goal sets)."""
        return PSEUDO_LABELS.dir(self.path)

    @property
    def predictions(self) -> Path:
        """OUT/predictions (dtnt ablation: one file per selector)."""
        return PREDICTIONS.dir(self.path)
