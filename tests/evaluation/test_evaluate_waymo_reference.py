"""`evaluate()`'s Waymo branch on the real Waymo record against miss rates worked out by hand from the raw proto
(`tests.support.designed_waymo_predictions`: GT plus designed offsets in the GT heading frame of each horizon)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dtnt_pipeline.evaluation.evaluate import evaluate
from dtnt_pipeline.io.options import RunOptions
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.support import designed_waymo_predictions


@pytest.fixture(scope="module")
def waymo_work(waymo_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("waymo_eval")
    run_preprocess(PreprocessConfig(format="waymo", inputs=(str(waymo_file),)), work, RunOptions(progress=False))
    return work


def test_evaluate_waymo_branch_on_the_real_record(waymo_file: Path, waymo_work: Path) -> None:
    path = waymo_work / "designed.parquet"
    rates, final = designed_waymo_predictions(waymo_file, WorkDir(waymo_work).vectors, path)
    report = evaluate(WorkDir(waymo_work).vectors, path)
    assert report["num_predicted"] == 3 and report["waymo"]["num_objects"] == 3
    assert {key: report["waymo"][key] for key in rates} == pytest.approx(rates, abs=1e-9)
    assert rates["MR_3s"] > 0 and rates["MR_8s"] < 1  # the design separates the horizons
    assert report["k6"]["minFDE"] == pytest.approx(np.mean(final), abs=1e-4)
    for threshold in (0.5, 3.0):
        other = evaluate(WorkDir(waymo_work).vectors, path, miss_threshold_m=threshold)
        assert other["miss_threshold_m"] == threshold
        assert other["k6"]["MR"] == pytest.approx(np.mean([f > threshold for f in final]))
        # the Waymo rule has its own thresholds
        assert {key: other["waymo"][key] for key in rates} == pytest.approx(rates, abs=1e-9)
