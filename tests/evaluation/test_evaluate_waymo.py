"""`dtnt evaluate`'s `waymo` section on the real Waymo record: a perfect prediction, and a vectors stage written
before `target_future_speed_mps` existed (the end speed then comes from the positions)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.evaluation.evaluate import evaluate, load_ground_truth
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.schemas.predictions import predictions_table
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.support import rewrite_shard


def test_evaluate_on_the_real_waymo_record(waymo_file: Path, tmp_path: Path) -> None:
    work = tmp_path / "w"
    run_preprocess(PreprocessConfig("waymo", (str(waymo_file),)), work, RunOptions(progress=False))
    gt = load_ground_truth(WorkDir(work).vectors)
    assert gt.future_speed_mps is not None and np.isfinite(gt.future_speed_mps[gt.valid]).all()
    trajectories = []
    for b in range(len(gt.sample_ids)):
        local = np.nan_to_num(gt.future_m[b])[None] + np.array([[[0.0, 0.0]], [[0.0, 40.0]]])
        trajectories.append(to_world(local, gt.origin_m[b, 0], gt.origin_m[b, 1], gt.theta_rad[b]))
    n = len(trajectories)
    table = predictions_table(list(gt.sample_ids), list(gt.scenario_ids), ["t"] * n, trajectories,
                              [np.array([0.8, 0.2])] * n, [t[:, -1] for t in trajectories], "test")  # fmt: skip
    pq.write_table(table, tmp_path / "p.parquet")
    report = evaluate(WorkDir(work).vectors, tmp_path / "p.parquet")["waymo"]
    kinds = {1: "vehicle", 2: "pedestrian", 3: "cyclist"}
    assert set(report["by_type"]) == {kinds[int(t)] for t in gt.object_type}
    assert report["num_objects"] == n
    assert report["mAP_mean"] == 1.0 and report["soft_mAP_mean"] == 1.0 and report["MR_mean"] == 0.0
    assert report["minADE_mean"] == pytest.approx(0.0, abs=1e-9)


def test_work_directory_without_the_future_speed_column(waymo_file: Path, tmp_path: Path) -> None:
    """A vectors stage written before target_future_speed_mps existed still evaluates (speeds from positions)."""
    work = tmp_path / "w"
    run_preprocess(PreprocessConfig("waymo", (str(waymo_file),)), work, RunOptions(progress=False))
    old = tmp_path / "old"
    shutil.copytree(work, old)
    for shard in (WorkDir(old).vectors).glob("part-*.parquet"):
        rewrite_shard(shard, pq.read_table(shard).drop(["target_future_speed_mps"]))
    gt_old, gt_new = load_ground_truth(WorkDir(old).vectors), load_ground_truth(WorkDir(work).vectors)
    assert gt_old.future_speed_mps is None and gt_new.future_speed_mps is not None
    local = [np.nan_to_num(gt_new.future_m[b])[None] for b in range(len(gt_new.sample_ids))]
    world = [to_world(x, *gt_new.origin_m[b], gt_new.theta_rad[b]) for b, x in enumerate(local)]
    n = len(world)
    table = predictions_table(list(gt_new.sample_ids), list(gt_new.scenario_ids), ["t"] * n, world,
                              [np.ones(1)] * n, [w[:, -1] for w in world], "test")  # fmt: skip
    pq.write_table(table, tmp_path / "p.parquet")
    before = evaluate(WorkDir(old).vectors, tmp_path / "p.parquet")["waymo"]
    after = evaluate(WorkDir(work).vectors, tmp_path / "p.parquet")["waymo"]
    assert before["mAP_mean"] == after["mAP_mean"] == 1.0 and before["num_objects"] == after["num_objects"] == n
