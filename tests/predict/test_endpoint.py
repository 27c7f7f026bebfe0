"""`dtnt predict --endpoint` (issue 25 part 3): by default each trajectory ends exactly at its goal, as the
authors' decoder does; `raw` keeps the completion head's own last point, exactly the output before the option.

The references are computed here, without the code under test: the world goal from the goal candidate (goals
stage, normalised frame) rotated by hand with each sample's origin and theta from the vectors stage, and the raw
output from the stage-1 building blocks (heatmaps, NMS, completion) put together as `dtnt predict` did before.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import torch

from dtnt_pipeline.dataset.pairs import open_dataset
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.evaluate import evaluate
from dtnt_pipeline.model.stage1_net import Stage1Config
from dtnt_pipeline.predict.run import PredictConfig, Predictor, file_endpoint, iter_batches, predict
from dtnt_pipeline.predict.selectors import Selector, select_goals
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.schemas import predictions as P
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.train.configs import Stage1TrainConfig
from dtnt_pipeline.train.stage1_trainer import train_stage1
from dtnt_pipeline.workdir import GOALS, VECTORS, WorkDir
from tests.support import av1_work_dir, invoke

pytestmark = pytest.mark.usefixtures("one_torch_thread")
NMS = Selector("nms", nms_threshold_m=2.0)


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory, av1_dir: Path) -> tuple[Path, Path]:
    """(work directory of 16 real Argoverse 1 samples, a 1-epoch tiny stage-1 checkpoint)."""
    shared = av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_16", limit=16)
    work = tmp_path_factory.mktemp("endpoint") / "work"
    for stage in (VECTORS.name, GOALS.name):
        shutil.copytree(shared / stage, work / stage)
    out = tmp_path_factory.mktemp("endpoint_stage1")
    train_stage1(work, out, Stage1TrainConfig(epochs=1, batch_size=8, device="cpu"), Stage1Config(hidden=16))
    return work, out / "model.pt"


def _read(path: Path) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    table = pq.read_table(path).sort_by(P.SAMPLE_ID)
    return (table.column(P.SAMPLE_ID).to_pylist(), P.padded_trajectories(table.column(P.TRAJECTORIES)),
            P.padded_vectors(table.column(P.GOALS), 2), P.padded_vectors(table.column(P.PROBABILITIES)))  # fmt: skip


def _frames(work: Path) -> dict[str, tuple[float, float, float]]:
    t = read_table(WorkDir(work).vectors, columns=[vs.SAMPLE_ID, vs.ORIGIN_X_M, vs.ORIGIN_Y_M, vs.THETA_RAD])
    d = t.to_pydict()
    return {s: (x, y, th) for s, x, y, th in zip(*d.values(), strict=True)}


def _by_hand(local: np.ndarray, x: float, y: float, theta: float) -> np.ndarray:
    """Normalised (..., 2) -> world: the inverse of (c dx - s dy, s dx + c dy), written out."""
    c, s = np.cos(theta), np.sin(theta)
    lx, ly = local[..., 0], local[..., 1]
    return np.stack([c * lx + s * ly + x, -s * lx + c * ly + y], axis=-1)


def test_by_default_the_last_point_is_the_goal_in_world_coordinates(setup: tuple[Path, Path], tmp_path: Path) -> None:
    work, stage1 = setup
    out = tmp_path / "goal.parquet"
    result = predict(work, stage1, out, PredictConfig(NMS, batch_size=8, device="cpu"))
    assert result.endpoint == "goal" and file_endpoint(out) == "goal"
    ids, paths, goals, _ = _read(out)
    frames = _frames(work)
    cands = dict(zip(*read_table(WorkDir(work).goals, columns=["sample_id", "goals"]).to_pydict().values(),
                     strict=True))  # fmt: skip
    for b, sid in enumerate(ids):
        world_cands = _by_hand(np.asarray(cands[sid], dtype=np.float64), *frames[sid])  # (N, 2)
        # NMS picks candidates: each goal is one of its sample's candidates, rotated by hand
        d = np.linalg.norm(goals[b][:, None] - world_cands[None], axis=2)
        expected = world_cands[np.argmin(d, axis=1)]
        assert d.min(axis=1).max() < 1e-6
        np.testing.assert_allclose(paths[b, :, -1], expected, rtol=0, atol=1e-6)
        np.testing.assert_allclose(paths[b, :, -1], goals[b], rtol=0, atol=1e-9)


def _old_code_path(work: Path, stage1: Path) -> dict[str, np.ndarray]:
    """sample_id -> world trajectories (K, T, 2) as `dtnt predict` wrote them before issue 25: stage-1 heatmaps,
    the selector's goals, the completion of each goal, every point rotated to the world frame."""
    predictor = Predictor.load(stage1, torch.device("cpu"))
    cfg = predictor.stage1.config
    frames = _frames(work)
    out = {}
    selector = Selector("nms", nms_threshold_m=2.0)
    for item in iter_batches(open_dataset(work), 8, cfg.future_steps, cfg.layout):
        ctx, heat = predictor.heatmaps(item.batch)
        goals, _ = select_goals(heat, selector, None)
        paths = predictor.complete(ctx, goals.float()).numpy().astype(np.float64)
        for b, sid in enumerate(item.batch.sample_ids):
            out[sid] = _by_hand(paths[b], *frames[sid])
    return out


def test_raw_mode_is_the_old_output_and_differs_only_in_the_last_point(
    setup: tuple[Path, Path], tmp_path: Path
) -> None:
    work, stage1 = setup
    raw_file, goal_file = tmp_path / "raw.parquet", tmp_path / "goal.parquet"
    predict(work, stage1, raw_file, PredictConfig(NMS, batch_size=8, device="cpu", endpoint="raw"))
    predict(work, stage1, goal_file, PredictConfig(NMS, batch_size=8, device="cpu"))
    assert file_endpoint(raw_file) == "raw"
    ids, raw, raw_goals, raw_probs = _read(raw_file)
    old = _old_code_path(work, stage1)
    for b, sid in enumerate(ids):
        np.testing.assert_allclose(raw[b], old[sid], rtol=0, atol=1e-6)
    ids_goal, moved, goals, probs = _read(goal_file)
    assert ids_goal == ids
    np.testing.assert_array_equal(moved[:, :, :-1], raw[:, :, :-1])  # only the last point changes
    np.testing.assert_array_equal(goals, raw_goals)
    np.testing.assert_array_equal(probs, raw_probs)
    gap = np.linalg.norm(raw[:, :, -1] - raw_goals, axis=-1)
    assert gap.min() > 1e-3  # a 1-epoch completion head does not land on its goals: the option changes something
    # `dtnt evaluate` scores both: the goal-ended file's minFDE is the goals' own distance to the agent's last
    # position in the raw CSV, the raw file's that of the completion's last points
    end = _csv_endpoints(work)
    for path, last in ((goal_file, raw_goals), (raw_file, raw[:, :, -1])):
        report = evaluate(WorkDir(work).vectors, path)
        by_hand = np.mean([np.linalg.norm(last[b] - end[sid], axis=1).min() for b, sid in enumerate(ids)])
        assert report["num_predicted"] == 16 and report["k6"]["minFDE"] == pytest.approx(by_hand, abs=1e-6)


def _csv_endpoints(work: Path) -> dict[str, np.ndarray]:
    """sample_id -> the AGENT's last position in the raw Argoverse 1 CSV (world frame, metres)."""
    table = read_table(WorkDir(work).vectors, columns=[vs.SAMPLE_ID, vs.SOURCE_PATH]).to_pydict()
    out = {}
    for sid, path in zip(table[vs.SAMPLE_ID], table[vs.SOURCE_PATH], strict=True):
        frame = pd.read_csv(path)
        out[sid] = frame[frame["OBJECT_TYPE"] == "AGENT"].sort_values("TIMESTAMP")[["X", "Y"]].to_numpy()[-1]
    return out


def test_an_unknown_endpoint_is_refused_before_any_work(setup: tuple[Path, Path], tmp_path: Path) -> None:
    work, stage1 = setup
    out = tmp_path / "p.parquet"
    with pytest.raises(StageError, match="--endpoint must be one of goal, raw"):
        predict(work, stage1, out, PredictConfig(NMS, device="cpu", endpoint="goals"))
    assert not out.exists()
    code, output = invoke(["predict", "--data", str(work), "--checkpoint", str(stage1), "--out", str(out),
                           "--selector", "nms", "--endpoint", "last"])  # fmt: skip
    assert code == 2 and "--endpoint" in output and not out.exists()
    code, output = invoke(["predict", "--data", str(work), "--checkpoint", str(stage1), "--out", str(out),
                           "--selector", "nms", "--endpoint", "raw", "--device", "cpu"])  # fmt: skip
    assert code == 0 and "raw completion endpoints" in output and file_endpoint(out) == "raw"
