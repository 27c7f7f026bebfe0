"""workdir.check_output_path: no output inside (or equal to) a stage folder of a work directory."""

from __future__ import annotations

from pathlib import Path

import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.workdir import HEATMAPS, WorkDir, check_output_path


@pytest.fixture
def work(tmp_path: Path) -> Path:
    """A work directory with a finished vectors stage (a manifest) and a split goals stage (a job manifest)."""
    work = tmp_path / "work"
    WorkDir(work).vectors.mkdir(parents=True)
    (WorkDir(work).vectors / "_manifest.json").write_text("{}")
    WorkDir(work).goals.mkdir()
    (WorkDir(work).goals / "_manifest.shard-0-of-2.json").write_text("{}")
    return work


@pytest.mark.parametrize(
    "relative",
    ["vectors", "vectors/part-00000.parquet", "vectors/sub/dir/f.png", "goals/m.json", "heatmaps",
     "pseudo_labels/f.png", "predictions"],
)  # fmt: skip
def test_outputs_in_stage_folders_are_refused(work: Path, relative: str) -> None:
    with pytest.raises(StageError, match="a stage folder of a work directory") as caught:
        check_output_path(work / relative, "--out")
    assert str(work / relative) in str(caught.value) and "\n" not in str(caught.value)


def test_outputs_elsewhere_are_accepted(work: Path, tmp_path: Path) -> None:
    for path in (work / "predictions.parquet", work / "figures" / "f.png", HEATMAPS.dir(tmp_path / "elsewhere"),
                 work, tmp_path / "x.json"):  # fmt: skip
        check_output_path(path)  # heatmaps/ beside no vectors stage is not a work directory's stage folder
    plain = tmp_path / "project"
    plain.mkdir()
    (plain / "manifest.json").write_text("{}")  # a manifest.json without shards: not an old stage folder
    check_output_path(plain / "out.png")


def test_a_stage_folder_of_the_old_layout_is_refused(tmp_path: Path) -> None:
    old = tmp_path / "old_vectors"
    old.mkdir()
    (old / "manifest.json").write_text("{}")
    (old / "part-00000.parquet").write_bytes(b"")
    with pytest.raises(StageError, match="lies inside"):
        check_output_path(old / "p.parquet", "--out")
