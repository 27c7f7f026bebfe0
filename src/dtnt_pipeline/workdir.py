"""The work directory layout: the one owner of every stage's folder name and schema version.

    WORK_DIR/
      vectors/         dtnt preprocess                 schemas/vectors.py
      goals/           dtnt sample-goals               schemas/goals.py
      heatmaps/        dtnt pseudo-label (stage 1)     schemas/heatmaps.py
      pseudo_labels/   dtnt pseudo-label (optimiser)   schemas/pseudo_labels.py
    OUT/predictions/   dtnt ablation                   schemas/predictions.py

Each `Stage` takes its name (folder and manifest "stage") and schema version from its schema module; code
elsewhere names a stage directory through `WorkDir(path).vectors` (etc.) or `VECTORS.dir(path)` and checks
its manifest with `VECTORS.require(stage_dir)`; `check_output_path` refuses an output path inside a stage
folder; every consumer reads a stage through `VECTORS.open(stage_dir,
columns)` (the shards its manifest vouches for, verified: runner/stage_reader.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io.naming import PARTIAL_MANIFEST_GLOB
from dtnt_pipeline.runner.manifest import MANIFEST_FILE, require_stage
from dtnt_pipeline.runner.stage_reader import StageView, open_stage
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

    def open(self, stage_dir: Path, columns: Sequence[str] = (), *, verify_hash: bool = True) -> StageView:
        """The verified shards of `stage_dir` (runner/stage_reader.open_stage), checked to hold `columns`."""
        return open_stage(stage_dir, self.name, self.schema_version, self.command, columns=columns,
                          verify_hash=verify_hash)  # fmt: skip


VECTORS = Stage(vs.STAGE, vs.SCHEMA_VERSION, "dtnt preprocess")
GOALS = Stage(gs.STAGE, gs.SCHEMA_VERSION, "dtnt sample-goals")
HEATMAPS = Stage(hs.STAGE, hs.SCHEMA_VERSION, "dtnt pseudo-label")
PSEUDO_LABELS = Stage(pls.STAGE, pls.SCHEMA_VERSION, "dtnt pseudo-label")
PREDICTIONS = Stage(ps.STAGE, ps.SCHEMA_VERSION, "dtnt ablation")
PREDICTION_SHARDS = Stage(ps.STAGE, ps.SCHEMA_VERSION, "dtnt predict")  # predictions.parquet.shards/ of predict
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


def _is_stage_folder(folder: Path) -> bool:
    """Whether `folder` holds a stage's output (a manifest of any layout) or is the folder of a stage of a work
    directory (named after a stage, beside a vectors stage), written or not."""
    if not folder.is_dir():
        return folder.name in {s.name for s in STAGES} and (VECTORS.dir(folder.parent) / MANIFEST_FILE).exists()
    if (folder / MANIFEST_FILE).exists() or any(folder.glob(PARTIAL_MANIFEST_GLOB)):
        return True
    if (folder / "manifest.json").exists() and any(folder.glob("part-*.parquet")):  # the old layout (io/naming.py)
        return True
    return folder.name in {s.name for s in STAGES} and (VECTORS.dir(folder.parent) / MANIFEST_FILE).exists()


def check_output_path(path: Path | str, option: str = "--out") -> None:
    """StageError, before any work, when an output path (`option`) is a stage folder of a work directory or lies
    inside one: writing there would replace or shadow a stage's shards."""
    target = Path(path).absolute()
    for folder in (target, *target.parents):
        if _is_stage_folder(folder):
            where = "is" if folder == target else f"lies inside {folder}, which is"
            raise StageError(
                f"{option} {path} {where} a stage folder of a work directory (its shards and manifest): "
                "choose a path outside the work directory's stage folders"
            )
