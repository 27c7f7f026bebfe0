"""dtnt evaluate's Argoverse 1 columns on the real samples: p-minADE / p-minFDE / p-MR by hand, DAC on rasters
generated here (the public sample ships none) against a loop reference, and "not available" without them."""

from __future__ import annotations

import json
import math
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

OFFSETS = [(3.0, 0.0), (0.0, 1.5), (2.5, 0.0)]  # in each sample's frame: FDE 3.0, 1.5, 2.5
PROBS = [0.3, 0.5, 0.2]  # the stored first candidate is not the most probable one


@pytest.fixture(scope="module")
def work(av1_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("eval_av1")
    inputs = (str(av1_dir / "forecasting_sample"),)
    run_preprocess(PreprocessConfig("argoverse1", inputs, str(av1_dir / "map_files")), out, RunOptions(progress=False))
    return out


@pytest.fixture(scope="module")
def predictions(work: Path) -> Path:
    gt = load_ground_truth(WorkDir(work).vectors)
    trajectories = []
    for b in range(len(gt.sample_ids)):
        local = np.stack([gt.future_m[b] + np.array(o) for o in OFFSETS])
        trajectories.append(to_world(local, gt.origin_m[b, 0], gt.origin_m[b, 1], gt.theta_rad[b]))
    n = len(gt.sample_ids)
    table = predictions_table(list(gt.sample_ids), list(gt.scenario_ids), ["t"] * n, trajectories,
                              [np.array(PROBS)] * n, [t[:, -1] for t in trajectories], "test")  # fmt: skip
    pq.write_table(table, work / "p.parquet")
    return work / "p.parquet"


MATRIX_NAME = "npyimage_to_city_se2_2019_05_28.npy"


def _write_rasters(map_dir: Path, predictions: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per city a raster holding candidate 0's and 2's cells, candidate 1's cleared, with a shift matrix."""
    table = pq.read_table(predictions)
    gt_cities = dict(zip(table.column("sample_id").to_pylist(), _cities(predictions), strict=True))
    trajectories = [np.asarray(t) for t in table.column("trajectories").to_pylist()]
    rasters = {}
    for city in sorted(set(gt_cities.values())):
        mine = [t for t, c in zip(trajectories, gt_cities.values(), strict=True) if c == city]
        points = np.concatenate([t.reshape(-1, 2) for t in mine])
        low = np.floor(points.min(axis=0)) - 10
        size = (np.ceil(points.max(axis=0) - low) + 10).astype(int)
        matrix = np.array([[1.0, 0.0, -low[0]], [0.0, 1.0, -low[1]], [0.0, 0.0, 1.0]])
        raster = np.zeros((size[1], size[0]), dtype=np.uint8)
        for value, index in ((1, 0), (1, 2), (0, 1)):
            cells = (np.round(np.concatenate([t[index] for t in mine])) - low).astype(int)
            raster[cells[:, 1], cells[:, 0]] = value
        np.save(map_dir / f"{city}_1000_driveable_area_mat_2019_05_28.npy", raster)
        np.save(map_dir / f"{city}_1000_{MATRIX_NAME}", matrix)
        rasters[city] = (raster, matrix)
    return rasters


def _cities(predictions: Path) -> list[str]:
    gt = load_ground_truth(WorkDir(predictions.parent).vectors)
    index = {s: i for i, s in enumerate(gt.sample_ids)}
    return [str(gt.cities[index[s]]) for s in pq.read_table(predictions).column("sample_id").to_pylist()]


def _reference_dac(predictions: Path, rasters: dict, k: int) -> float:
    """argoverse-api's get_drivable_area_compliance with loops: first min(k, K) stored trajectories."""
    table = pq.read_table(predictions)
    scores = []
    for trajectories, city in zip(table.column("trajectories").to_pylist(), _cities(predictions), strict=True):
        raster, matrix = rasters[city]
        guesses = trajectories[: min(k, len(trajectories))]
        ok = 0
        for trajectory in guesses:
            inside = []
            for x, y in trajectory:
                column = int(matrix[0][0] * round(x) + matrix[0][1] * round(y) + matrix[0][2])
                row = int(matrix[1][0] * round(x) + matrix[1][1] * round(y) + matrix[1][2])
                on = 0 < row < raster.shape[0] and 0 < column < raster.shape[1] and raster[row][column] == 1
                inside.append(on)
            ok += all(inside)
        scores.append(ok / len(guesses))
    return sum(scores) / len(scores)


def test_probability_weighted_columns_by_hand(work: Path, predictions: Path) -> None:
    report = evaluate(WorkDir(work).vectors, predictions)
    k6, k1 = report["k6"], report["k1"]
    # K=6: best is candidate 1 (FDE = ADE = 1.5 m, p 0.5): penalty -ln 0.5
    assert k6["p-minFDE"] == pytest.approx(1.5 - math.log(0.5))
    assert k6["p-minADE"] == pytest.approx(1.5 - math.log(0.5))
    assert k6["p-MR"] == pytest.approx(0.5) and k6["brier-minADE"] == pytest.approx(1.5 + 0.25)
    # K=1: the most probable (candidate 1) alone, renormalised to 1: no penalty
    assert k1["p-minFDE"] == pytest.approx(1.5) and k1["p-MR"] == pytest.approx(0.0)
    # the real sample ships no raster: DAC is null, and said so
    assert k6["DAC"] is None and k1["DAC"] is None
    assert report["DAC_note"].startswith("not available: no driveable-area raster in MAP_DIR")
    assert "MIA_<id>_driveable_area_mat_2019_05_28.npy" in report["DAC_note"]


def test_dac_on_generated_rasters_equals_the_reference(work: Path, predictions: Path, tmp_path: Path) -> None:
    rasters = _write_rasters(tmp_path, predictions)
    report = evaluate(WorkDir(work).vectors, predictions, map_dir=tmp_path)
    assert report["DAC_note"] == str(tmp_path)
    for k in (6, 1):
        assert report[f"k{k}"]["DAC"] == pytest.approx(_reference_dac(predictions, rasters, k))
    assert report["k1"]["DAC"] == pytest.approx(1.0)  # candidate 0 is stored first, and on the area
    assert report["k6"]["DAC"] == pytest.approx(2 / 3)  # candidate 1's cells were cleared


def _printed(text: str) -> dict:
    """The JSON report in the CLI's output (the runner mixes in stderr: the missing-fingerprint warning)."""
    return json.JSONDecoder().raw_decode(text[text.index("{") :])[0]


def test_cli_prints_the_columns_and_why_dac_is_missing(work: Path, predictions: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.json"
    code, text = invoke(["evaluate", "--data", str(work), "--predictions", str(predictions), "--out", str(out)])
    assert code == 0, text
    printed = _printed(text)  # the printed report says why DAC is null
    assert printed["DAC_note"].startswith("not available: no driveable-area raster in MAP_DIR")
    assert printed == json.loads(out.read_text()) and printed["k6"]["p-MR"] == pytest.approx(0.5)
    _write_rasters(tmp_path, predictions)
    code, text = invoke(["evaluate", "--data", str(work), "--predictions", str(predictions), "--map-dir",
                         str(tmp_path), "--out", str(out)])  # fmt: skip
    assert code == 0, text
    assert _printed(text)["DAC_note"] == str(tmp_path)
    assert json.loads(out.read_text())["k6"]["DAC"] == pytest.approx(2 / 3)


def test_a_raster_without_its_matrix_or_unreadable_is_one_error(work: Path, predictions: Path, tmp_path: Path) -> None:
    _write_rasters(tmp_path, predictions)
    city = _cities(predictions)[0]
    (tmp_path / f"{city}_1000_{MATRIX_NAME}").unlink()
    with pytest.raises(StageError, match=r"has no .*npyimage_to_city_se2"):
        evaluate(WorkDir(work).vectors, predictions, map_dir=tmp_path)
    (tmp_path / f"{city}_1000_{MATRIX_NAME}").write_bytes(b"not numpy")
    with pytest.raises(StageError, match="cannot read the SE\\(2\\) matrix"):
        evaluate(WorkDir(work).vectors, predictions, map_dir=tmp_path)
    np.save(tmp_path / f"{city}_1000_{MATRIX_NAME}", np.eye(2))
    with pytest.raises(StageError, match="3 x 3"):
        evaluate(WorkDir(work).vectors, predictions, map_dir=tmp_path)
    (tmp_path / f"{city}_1000_driveable_area_mat_2019_05_28.npy").write_bytes(b"junk")
    with pytest.raises(StageError, match="cannot read the driveable-area raster"):
        evaluate(WorkDir(work).vectors, predictions, map_dir=tmp_path)


def test_the_matrix_may_be_a_text_file(work: Path, predictions: Path, tmp_path: Path) -> None:
    rasters = _write_rasters(tmp_path, predictions)
    for city, (_, matrix) in rasters.items():
        (tmp_path / f"{city}_1000_{MATRIX_NAME}").unlink()
        np.savetxt(tmp_path / f"{city}_1000_{MATRIX_NAME}".replace(".npy", ".txt"), matrix)
    report = evaluate(WorkDir(work).vectors, predictions, map_dir=tmp_path)
    assert report["k6"]["DAC"] == pytest.approx(_reference_dac(predictions, rasters, 6))
