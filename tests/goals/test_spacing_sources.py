"""The lattice spacing has one reader (`goals.spacing.lattice_spacing_m`) and no fallback, on generated data:
the goals manifest's spacing_m and the heatmaps manifest's cell_size_m (written with the heatmaps) are read
as recorded; a stage that lacks it, or records no valid one, is refused with one line naming the manifest and
the command to re-run; pseudo-label and train-setpred take the cell from the heatmaps they read."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.run import GoalConfig
from dtnt_pipeline.goals.spacing import DEFAULT_SPACING_M, lattice_spacing_m, same_spacing_m
from dtnt_pipeline.optimize.settings import DEFAULT_OBJECTIVE, Budget
from dtnt_pipeline.pseudolabel.goal_sets import PseudoLabelConfig, run_pseudo_labels
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.train.configs import SetpredTrainConfig
from dtnt_pipeline.train.setpred_trainer import train_setpred
from dtnt_pipeline.workdir import GOALS, HEATMAPS, VECTORS, Stage, WorkDir
from tests.support import synthetic_heatmap, write_heatmaps


def _manifest(work: Path, stage: Stage, config: dict[str, Any]) -> Path:
    """A complete (shard-less) manifest of `stage` in WORK with `config`."""
    folder = stage.dir(work)
    folder.mkdir(parents=True, exist_ok=True)
    body = {"stage": stage.name, "schema_version": stage.schema_version, "complete": True, "config": config}
    (folder / "_manifest.json").write_text(json.dumps(body))
    return folder


def test_the_one_default_is_the_goals_stage_default_and_the_objectives() -> None:
    assert DEFAULT_SPACING_M == GoalConfig().spacing_m == DEFAULT_OBJECTIVE.cell_size_m == 1.0


@pytest.mark.parametrize("spacing", [0.5, 2.0, 3])
def test_each_manifest_is_read_as_recorded(tmp_path: Path, spacing: float) -> None:
    _manifest(tmp_path, VECTORS, {})
    _manifest(tmp_path, GOALS, {"spacing_m": spacing})
    _manifest(tmp_path, HEATMAPS, {"cell_size_m": spacing * 2})
    assert lattice_spacing_m(tmp_path) == spacing
    assert lattice_spacing_m(tmp_path, HEATMAPS) == spacing * 2
    assert isinstance(lattice_spacing_m(tmp_path), float)


@pytest.mark.parametrize("value", [None, 0, -1.0, float("nan"), "1.0", True])
@pytest.mark.parametrize(("stage", "key", "command"), [(GOALS, "spacing_m", "dtnt sample-goals"),
                                                      (HEATMAPS, "cell_size_m", "dtnt pseudo-label")])  # fmt: skip
def test_no_valid_spacing_is_one_line_naming_the_manifest_and_the_fix(
    tmp_path: Path, stage: Stage, key: str, command: str, value: object
) -> None:
    _manifest(tmp_path, VECTORS, {})
    folder = _manifest(tmp_path, stage, {} if value is None else {key: value})
    with pytest.raises(StageError) as info:
        lattice_spacing_m(tmp_path, stage)
    message = str(info.value)
    assert "\n" not in message and str(folder / "_manifest.json") in message
    assert f"({key}: " in message and f"re-run `{command}` with --overwrite" in message


def test_a_missing_stage_names_the_command_that_writes_it(tmp_path: Path) -> None:
    with pytest.raises(StageError, match=r"vectors has no _manifest.json: run `dtnt preprocess` first"):
        lattice_spacing_m(tmp_path)  # nothing at all: the first command
    _manifest(tmp_path, VECTORS, {})
    with pytest.raises(StageError, match=r"goals has no _manifest.json: run `dtnt sample-goals` first"):
        lattice_spacing_m(tmp_path)  # was 1 m ("hand-made heatmaps") before issue 26
    with pytest.raises(StageError, match=r"heatmaps has no _manifest.json: run `dtnt pseudo-label` first"):
        lattice_spacing_m(tmp_path, HEATMAPS)


def test_train_and_validation_must_share_it(tmp_path: Path) -> None:
    for name, spacing in (("a", 1.0), ("b", 1.0), ("c", 2.0)):
        _manifest(tmp_path / name, HEATMAPS, {"cell_size_m": spacing})
    assert same_spacing_m([tmp_path / "a", tmp_path / "b"], HEATMAPS) == 1.0
    with pytest.raises(StageError, match=r"different goal spacings \(.*a: 1 m, .*c: 2 m\)"):
        same_spacing_m([tmp_path / "a", tmp_path / "c"], HEATMAPS)


def _heatmaps(work: Path, cell_size_m: float) -> Path:
    rng = np.random.default_rng(0)
    write_heatmaps(work, [(f"s-{i}", *synthetic_heatmap(rng)) for i in range(3)], cell_size_m=cell_size_m)
    return WorkDir(work).heatmaps


def test_pseudo_labels_split_the_cells_the_heatmaps_record(tmp_path: Path) -> None:
    """Heatmaps on a 0.5 m lattice and no goals stage: the optimiser's cell is the heatmaps' (was 1 m)."""
    config = PseudoLabelConfig(heatmaps_dir=str(_heatmaps(tmp_path, 0.5)), budget=Budget(time_ms=None, max_evals=50))
    run_pseudo_labels(config, tmp_path, RunOptions(progress=False))
    recorded = json.loads((WorkDir(tmp_path).pseudo_labels / "_manifest.json").read_text())["config"]
    assert recorded["objective"]["cell_size_m"] == 0.5
    assert recorded["budget"] == {"time_ms": None, "max_evals": 50, "seed": 0}


def _drop_spacing(heatmaps_dir: Path) -> None:
    path = heatmaps_dir / "_manifest.json"
    manifest = json.loads(path.read_text())
    del manifest["config"]["cell_size_m"]
    path.write_text(json.dumps(manifest))


def test_heatmaps_without_a_recorded_spacing_are_refused_by_their_readers(tmp_path: Path) -> None:
    heatmaps = _heatmaps(tmp_path, 1.0)
    _drop_spacing(heatmaps)
    fix = r"heatmaps/_manifest.json records no valid lattice spacing \(cell_size_m: None\): re-run `dtnt pseudo-label`"
    with pytest.raises(StageError, match=fix):
        run_pseudo_labels(PseudoLabelConfig(heatmaps_dir=str(heatmaps)), tmp_path, RunOptions(progress=False))
    assert not WorkDir(tmp_path).pseudo_labels.exists()  # refused before any work
    with pytest.raises(StageError, match=fix):
        train_setpred(tmp_path, tmp_path / "stage1.pt", tmp_path / "run", SetpredTrainConfig(device="cpu"))
    assert not (tmp_path / "run").exists()
