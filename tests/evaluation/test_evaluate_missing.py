"""dtnt evaluate counts samples without a prediction (issue 13, item 5), on generated and real Argoverse 1 samples."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.evaluate import evaluate, load_ground_truth
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.schemas.predictions import predictions_table
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.support import invoke


@pytest.fixture(scope="module")
def work(av1_source: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("eval-missing")
    inputs = (str(av1_source / "forecasting_sample"),)
    config = PreprocessConfig("argoverse1", inputs, str(av1_source / "map_files"))
    run_preprocess(config, out, RunOptions(progress=False))
    return out


def _write(work: Path, shifts_m: dict[int, float | None], name: str) -> Path:
    """One candidate per listed sample: its ground truth shifted sideways by shifts_m[row] (None: a row with no
    candidate); others absent."""
    gt = load_ground_truth(WorkDir(work).vectors)
    rows = sorted(shifts_m)
    trajectories = []
    for b in rows:
        shift = shifts_m[b]
        local = np.zeros((0, *gt.future_m[b].shape)) if shift is None else gt.future_m[b][None] + np.array([0.0, shift])
        trajectories.append(to_world(local, gt.origin_m[b, 0], gt.origin_m[b, 1], gt.theta_rad[b]))
    table = predictions_table([gt.sample_ids[b] for b in rows], [gt.scenario_ids[b] for b in rows],
                              ["t"] * len(rows), trajectories, [np.ones(len(t)) for t in trajectories],
                              [t[:, -1] for t in trajectories], "test")  # fmt: skip
    path = work / name
    pq.write_table(table, path)
    return path


def test_missing_prediction_exits_1_by_default(work: Path) -> None:
    """Two of the five samples absent: exit 1, the count and the first missing id named."""
    gt = load_ground_truth(WorkDir(work).vectors)
    assert len(gt.sample_ids) == 5 and gt.valid.any(axis=1).all()
    path = _write(work, {0: 0.0, 2: 3.0, 4: 0.0}, "three.parquet")
    code, text = invoke(["evaluate", "--data", str(work), "--predictions", str(path)])
    assert code == 1
    assert "2 of 5 sample(s) with a future have no prediction" in text
    assert str(gt.sample_ids[1]) in text
    with pytest.raises(StageError, match="--allow-missing"):
        evaluate(WorkDir(work).vectors, path)


def test_allow_missing_counts_missing_as_miss(work: Path, tmp_path: Path) -> None:
    """Predicted: two hits and one 3 m miss (MR 1/3); all samples: (1 miss + 2 missing) / 5."""
    path = _write(work, {0: 0.0, 2: 3.0, 4: 0.0}, "three-b.parquet")
    out = tmp_path / "metrics.json"
    code, text = invoke(["evaluate", "--data", str(work), "--predictions", str(path), "--allow-missing",
                         "--out", str(out)])  # fmt: skip
    assert code == 0, text
    report = json.loads(out.read_text())
    for k in ("k6", "k1"):
        assert report[k]["MR"] == pytest.approx(1 / 3)
        assert report[k]["num_evaluated"] == 3
        assert report[k]["MR_all_samples"] == pytest.approx(3 / 5)
        assert report[k]["num_with_future"] == 5
    assert report["num_missing_with_future"] == 2
    assert report["num_without_prediction"] == 2


def test_complete_predictions_agree(work: Path) -> None:
    """Every sample predicted: default run passes and both miss rates are the same (2 of 5 miss by 2.5 m)."""
    path = _write(work, {0: 0.0, 1: 2.5, 2: 0.5, 3: 2.5, 4: 1.9}, "all.parquet")
    report = evaluate(WorkDir(work).vectors, path)
    assert report["k6"]["MR"] == pytest.approx(0.4) == report["k6"]["MR_all_samples"]
    assert report["k6"]["num_evaluated"] == report["k6"]["num_with_future"] == 5
    assert report["num_missing_with_future"] == 0


def test_empty_prediction_row_is_missing(work: Path) -> None:
    """A row with no candidate counts as missing too, not as evaluated; a NaN candidate is refused outright
    (a diverged model, issue 18), never counted."""
    nan = _write(work, {0: 0.0, 1: 0.0, 2: 0.0, 3: 0.0, 4: float("nan")}, "nan.parquet")
    with pytest.raises(StageError, match="non-finite trajectory point"):
        evaluate(WorkDir(work).vectors, nan, allow_missing=True)
    path = _write(work, {0: 0.0, 1: 0.0, 2: 0.0, 3: 0.0, 4: None}, "empty.parquet")
    assert pq.read_table(path).column("probabilities")[4].as_py() == []
    with pytest.raises(StageError, match="1 of 5"):
        evaluate(WorkDir(work).vectors, path)
    report = evaluate(WorkDir(work).vectors, path, allow_missing=True)
    assert report["k6"]["MR"] == 0.0 and report["k6"]["MR_all_samples"] == pytest.approx(0.2)
