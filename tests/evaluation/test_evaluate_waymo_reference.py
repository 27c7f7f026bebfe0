"""`evaluate()`'s Waymo branch on the real Waymo record against miss rates worked out by hand from the raw proto
(`tests.support.designed_waymo_predictions`: GT plus designed offsets in the GT heading frame of each horizon)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dtnt_pipeline.evaluation.evaluate import evaluate
from dtnt_pipeline.runner.options import RunOptions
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


def test_a_missing_object_stays_in_its_type_bucket(waymo_file: Path, waymo_work: Path) -> None:
    """One of the three objects' predictions dropped, --allow-missing: every type bucket of the full report
    stays, the missing object counts (num_missing 1, num_objects 3) and is a miss wherever its truth is known."""
    import pyarrow.parquet as pq

    path = waymo_work / "designed-all.parquet"
    designed_waymo_predictions(waymo_file, WorkDir(waymo_work).vectors, path)
    full = evaluate(WorkDir(waymo_work).vectors, path)
    table = pq.read_table(path)
    for drop in range(table.num_rows):
        part = waymo_work / f"designed-without-{drop}.parquet"
        pq.write_table(table.filter(np.arange(table.num_rows) != drop), part)
        report = evaluate(WorkDir(waymo_work).vectors, part, allow_missing=True)
        section = report["waymo"]
        assert set(section["by_type"]) == set(full["waymo"]["by_type"])
        assert section["num_objects"] == 3 and section["num_missing"] == 1
        for key in ("MR_3s", "MR_5s", "MR_8s"):
            worse = [section["by_type"][t][key] >= full["waymo"]["by_type"][t][key] for t in section["by_type"]]
            assert all(worse)
