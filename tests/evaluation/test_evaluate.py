"""dtnt evaluate on Argoverse 1 samples (generated and real) with hand-made predictions of known error."""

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
    out = tmp_path_factory.mktemp("eval")
    inputs = (str(av1_source / "forecasting_sample"),)
    config = PreprocessConfig("argoverse1", inputs, str(av1_source / "map_files"))
    run_preprocess(config, out, RunOptions(progress=False))
    return out


def _write(work: Path, offsets_m: list[tuple[float, float]], probs: list[float], name: str) -> Path:
    """Predictions = the ground truth shifted laterally by each offset, in the sample's own frame."""
    gt = load_ground_truth(WorkDir(work).vectors)
    trajectories, goals = [], []
    for b in range(len(gt.sample_ids)):
        local = np.stack([gt.future_m[b] + np.array(o) for o in offsets_m])
        world = to_world(local, gt.origin_m[b, 0], gt.origin_m[b, 1], gt.theta_rad[b])
        trajectories.append(world)
        goals.append(world[:, -1])
    n = len(gt.sample_ids)
    table = predictions_table(list(gt.sample_ids), list(gt.scenario_ids), ["t"] * n, trajectories,
                              [np.array(probs)] * n, goals, "test")  # fmt: skip
    path = work / name
    pq.write_table(table, path)
    return path


def test_metrics_of_shifted_ground_truth(work: Path) -> None:
    # candidate 0: 3 m off, p=0.5; candidate 1: 1.5 m off, p=0.3; candidate 2: 2.5 m off, p=0.2
    path = _write(work, [(3.0, 0.0), (0.0, 1.5), (2.5, 0.0)], [0.5, 0.3, 0.2], "p.parquet")
    report = evaluate(WorkDir(work).vectors, path)
    assert report["num_samples"] == report["num_predicted"] == 5
    k6, k1 = report["k6"], report["k1"]
    assert k6["minFDE"] == pytest.approx(1.5) and k6["minADE"] == pytest.approx(1.5)
    assert k6["MR"] == 0.0 and k6["brier-minFDE"] == pytest.approx(1.5 + 0.7**2)
    assert k1["minFDE"] == pytest.approx(3.0) and k1["MR"] == 1.0
    assert k1["brier-minFDE"] == pytest.approx(3.0)


def test_truth_draws_give_expected_metrics(work: Path, tmp_path: Path) -> None:
    path = _write(work, [(0.0, 0.0)], [1.0], "exact.parquet")
    gt = load_ground_truth(WorkDir(work).vectors)
    # truth: half of the draws at the real endpoint, half 10 m to the side -> E[MR] = 0.5, E[minFDE] = 5
    endpoints = []
    for b in range(len(gt.sample_ids)):
        end = gt.future_m[b, -1]
        local = np.stack([end, end + np.array([10.0, 0.0])])
        endpoints.append(to_world(local, gt.origin_m[b, 0], gt.origin_m[b, 1], gt.theta_rad[b]).tolist())
    import pyarrow as pa

    truth = pa.table({"scenario_id": list(gt.scenario_ids), "future_endpoints": endpoints,
                      "target_now": gt.origin_m.tolist()})  # fmt: skip
    pq.write_table(truth, tmp_path / "truth.parquet")
    out = tmp_path / "m.json"
    code, text = invoke(["evaluate", "--data", str(work), "--predictions", str(path), "--truth",
                         str(tmp_path / "truth.parquet"), "--out", str(out)])  # fmt: skip
    assert code == 0, text
    report = json.loads(out.read_text())
    assert report["k6"]["minFDE"] == pytest.approx(0.0, abs=1e-9)
    assert report["expected"]["k6"]["expected_MR"] == pytest.approx(0.5)
    assert report["expected"]["k6"]["expected_minFDE"] == pytest.approx(5.0)


def test_unknown_sample_is_refused(work: Path, tmp_path: Path) -> None:
    table = predictions_table(["nope"], ["x"], ["t"], [np.zeros((1, 30, 2))], [np.ones(1)], [np.zeros((1, 2))], "t")
    pq.write_table(table, tmp_path / "bad.parquet")
    with pytest.raises(StageError, match="not in the data"):
        evaluate(WorkDir(work).vectors, tmp_path / "bad.parquet")


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def test_plots(work: Path, tmp_path: Path) -> None:
    first = _write(work, [(3.0, 0.0), (0.0, 1.5)], [0.5, 0.5], "plot-a.parquet")
    second = _write(work, [(0.5, 0.0)], [1.0], "plot-b.parquet")
    code, text = invoke(["evaluate", "--data", str(work), "--predictions", str(first), "--also", str(second),
                         "--plots", str(tmp_path / "figs")])  # fmt: skip
    assert code == 0, text
    for name in ("fde_histogram.png", "best.png", "worst.png"):
        width, height = _png_size(tmp_path / "figs" / name)
        assert width > 300 and height > 200
    assert not (tmp_path / "figs" / "mr_vs_budget.png").exists()  # no heatmaps in this work dir


def _raw_truth(work: Path, path: Path, shift_m: float = 0.0, with_now: bool = True) -> Path:
    """A truth file whose target_now is the AGENT's position at its 20th timestamp, read from the raw CSVs (the
    first scenario's moved `shift_m` east); future_endpoints: that position, once."""
    import pandas as pd
    import pyarrow as pa

    from dtnt_pipeline.runner.stage_reader import read_table
    from dtnt_pipeline.schemas import vectors as S

    table = read_table(WorkDir(work).vectors, columns=[S.SCENARIO_ID, S.SOURCE_PATH]).to_pydict()
    now = []
    for source in table[S.SOURCE_PATH]:
        frame = pd.read_csv(source)
        now.append(frame[frame["OBJECT_TYPE"] == "AGENT"].sort_values("TIMESTAMP")[["X", "Y"]].to_numpy()[19])
    now[0] = now[0] + np.array([shift_m, 0.0])
    columns = {"scenario_id": table[S.SCENARIO_ID], "future_endpoints": [[list(xy)] for xy in now]}
    if with_now:
        columns["target_now"] = [list(xy) for xy in now]
    pq.write_table(pa.table(columns), path)
    return path


def test_a_truth_file_of_other_samples_is_refused(work: Path, tmp_path: Path) -> None:
    """Another run's truth.parquet with the same scenario ids gave a silent expected minFDE of 92 m: the truth's
    target_now must be where the samples' targets are at "now" (within 5 cm)."""
    predictions = _write(work, [(0.0, 0.0)], [1.0], "p.parquet")
    assert "expected" in evaluate(WorkDir(work).vectors, predictions, _raw_truth(work, tmp_path / "t.parquet"))
    shifted = _raw_truth(work, tmp_path / "shifted.parquet", shift_m=0.5)
    with pytest.raises(StageError, match=r"shifted\.parquet does not describe these samples: the target of 1 "):
        evaluate(WorkDir(work).vectors, predictions, shifted)
    close = _raw_truth(work, tmp_path / "close.parquet", shift_m=0.01)  # CSV rounding, not another run
    assert "expected" in evaluate(WorkDir(work).vectors, predictions, close)
    bare = _raw_truth(work, tmp_path / "bare.parquet", with_now=False)
    with pytest.raises(StageError, match=r"lacks the column\(s\) target_now"):
        evaluate(WorkDir(work).vectors, predictions, bare)
