"""Hostile inputs against the counting (issue 24 part 3): every number accounts for every target, and every
numeric option is refused outside its bounds before any work.

Counting: Argoverse 1 files moved 20 km off their city map are skipped by preprocess (no_lanes); evaluate and
ablation treat those targets as missing predictions. The reference counts come from the raw folder (one target
per Argoverse 1 CSV) and from the predictions the test writes itself.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.evaluate import evaluate, load_ground_truth
from dtnt_pipeline.io.errors_log import read_errors
from dtnt_pipeline.io.options import RunOptions
from dtnt_pipeline.schemas.predictions import predictions_table
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.support import invoke

MOVED = 2  # of the five real Argoverse 1 CSVs, the number moved 20 km away


def _move_csv(source: Path, target: Path, dx_m: float) -> None:
    """Copy an Argoverse 1 CSV with every X shifted by dx_m (off the city's vector map)."""
    with open(source, newline="") as handle:
        rows = list(csv.DictReader(handle))
    with open(target, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({**row, "X": repr(float(row["X"]) + dx_m)})


@pytest.fixture(scope="module")
def moved_work(av1_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    """A work dir of the five real CSVs, MOVED of them 20 km away; (work, number of raw CSVs)."""
    base = tmp_path_factory.mktemp("moved")
    raw = base / "raw"
    raw.mkdir()
    csvs = sorted((av1_dir / "forecasting_sample").glob("*.csv"))
    for i, path in enumerate(csvs):
        if i < MOVED:
            _move_csv(path, raw / path.name, 20_000.0)
        else:
            shutil.copy(path, raw / path.name)
    work = base / "work"
    config = PreprocessConfig("argoverse1", (str(raw),), str(av1_dir / "map_files"))
    run_preprocess(config, work, RunOptions(progress=False, max_error_rate=1.0))
    return work, len(csvs)


def _predictions(work: Path, shifts_m: list[float], name: str) -> Path:
    """One candidate per sample of the data: its ground truth shifted sideways by shifts_m[row]."""
    gt = load_ground_truth(WorkDir(work).vectors)
    trajectories = [
        to_world(gt.future_m[b][None] + np.array([0.0, shifts_m[b]]), gt.origin_m[b, 0], gt.origin_m[b, 1],
                 gt.theta_rad[b])
        for b in range(len(gt.sample_ids))
    ]  # fmt: skip
    table = predictions_table(list(gt.sample_ids), list(gt.scenario_ids), ["t"] * len(trajectories), trajectories,
                              [np.ones(1) for _ in trajectories], [t[:, -1] for t in trajectories], "test")  # fmt: skip
    path = work / name
    pq.write_table(table, path)
    return path


def test_preprocess_skipped_the_moved_files(moved_work: tuple[Path, int]) -> None:
    """The setting the counting tests rely on: the moved files are skipped records, the others samples."""
    work, num_csvs = moved_work
    skipped = [r for r in read_errors(WorkDir(work).vectors / "_errors.jsonl") if r["skipped"]]
    assert len(skipped) == MOVED
    assert len(load_ground_truth(WorkDir(work).vectors).sample_ids) == num_csvs - MOVED


def test_evaluate_refuses_skipped_targets_by_default(moved_work: tuple[Path, int]) -> None:
    """Every sample of the data predicted, but two targets never reached it: exit 1 naming the count and ids."""
    work, _ = moved_work
    path = _predictions(work, [0.0] * 3, "all-hit.parquet")
    code, text = invoke(["evaluate", "--data", str(work), "--predictions", str(path)])
    assert code == 1
    assert f"{MOVED} target(s) were skipped by preprocess" in text and "no_lanes" in text
    assert "Traceback" not in text
    with pytest.raises(StageError, match="--allow-missing"):
        evaluate(WorkDir(work).vectors, path)


def test_allow_missing_counts_skipped_targets_as_misses(moved_work: tuple[Path, int], tmp_path: Path) -> None:
    """One 3 m miss among the three predicted: MR 1/3 over the data; (1 + MOVED) / 5 over every raw target."""
    work, num_csvs = moved_work
    path = _predictions(work, [0.0, 3.0, 0.0], "one-miss.parquet")
    out = tmp_path / "metrics.json"
    code, text = invoke(["evaluate", "--data", str(work), "--predictions", str(path), "--allow-missing",
                         "--out", str(out)])  # fmt: skip
    assert code == 0, text
    report = json.loads(out.read_text())
    expected = (1 + MOVED) / num_csvs  # every raw CSV is one target
    for k in ("k6", "k1"):
        assert report[k]["MR"] == pytest.approx(1 / 3)
        assert report[k]["MR_all_samples"] == pytest.approx(expected)
        assert report[k]["num_targets"] == num_csvs
    assert report["num_skipped_by_preprocess"] == MOVED
    assert report["num_missing_with_future"] == MOVED


def test_ablation_refuses_skipped_targets_before_any_work(moved_work: tuple[Path, int], tmp_path: Path) -> None:
    """No checkpoint exists: the skipped-target refusal comes first (exit 1, nothing written); --allow-missing
    gets past it to the checkpoint's own error."""
    work, _ = moved_work
    out = tmp_path / "ablation"
    args = ["ablation", "--data", str(work), "--checkpoint", str(tmp_path / "none.pt"), "--out", str(out)]
    code, text = invoke(args)
    assert code == 1 and f"{MOVED} target(s) were skipped by preprocess" in text
    assert not out.exists()
    code, text = invoke([*args, "--allow-missing"])
    assert code == 1 and "skipped by preprocess" not in text and "Traceback" not in text
