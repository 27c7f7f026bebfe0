"""Refusal branches: training on and evaluating a test split (no future) are refused with a reason."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.evaluate import evaluate, load_ground_truth
from dtnt_pipeline.goals.run import GoalConfig, run_sample_goals
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.schemas.predictions import predictions_table
from dtnt_pipeline.train.configs import Stage1TrainConfig
from dtnt_pipeline.train.stage1_trainer import train_stage1
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir


@pytest.fixture(scope="module")
def test_split(av1_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three real Argoverse 1 sequences cut to their 20 observed timestamps (the test-split form), preprocessed
    with goals (written to a temporary directory only)."""
    raw = tmp_path_factory.mktemp("test_split_raw")
    for path in sorted((av1_dir / "forecasting_sample").rglob("*.csv"))[:3]:
        with open(path, newline="") as handle:
            rows = list(csv.DictReader(handle))
        times = sorted({float(r["TIMESTAMP"]) for r in rows})[:20]
        keep = [r for r in rows if float(r["TIMESTAMP"]) <= times[-1]]
        with open(raw / path.name, "w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(keep)
    work = tmp_path_factory.mktemp("test_split")
    result = run_preprocess(
        PreprocessConfig("argoverse1", (str(raw),), str(av1_dir / "map_files")), work, RunOptions(progress=False)
    )
    assert result.num_skipped == 0
    run_sample_goals(GoalConfig(), work, RunOptions(progress=False))
    return work


def test_training_on_a_test_split_is_refused(test_split: Path, tmp_path: Path) -> None:
    gt = load_ground_truth(WorkDir(test_split).vectors)
    assert len(gt.sample_ids) == 3 and gt.future_m.shape[1] == 0
    with pytest.raises(StageError, match="no future trajectories to train on"):
        train_stage1(test_split, tmp_path / "run", Stage1TrainConfig(epochs=1, device="cpu"))
    assert not (tmp_path / "run" / "model.pt").exists()


def test_evaluating_a_test_split_is_refused(test_split: Path, tmp_path: Path) -> None:
    gt = load_ground_truth(WorkDir(test_split).vectors)
    n = len(gt.sample_ids)
    trajectories = [np.zeros((1, 30, 2)) for _ in range(n)]
    table = predictions_table(list(gt.sample_ids), list(gt.scenario_ids), ["t"] * n, trajectories,
                              [np.ones(1)] * n, [t[:, -1] for t in trajectories], "test")  # fmt: skip
    pq.write_table(table, tmp_path / "p.parquet")
    with pytest.raises(StageError, match="predictions have 30 steps, the data's future has 0"):
        evaluate(WorkDir(test_split).vectors, tmp_path / "p.parquet")
