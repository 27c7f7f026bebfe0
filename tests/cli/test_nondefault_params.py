"""Public parameters at non-default values, end to end through the CLI: goal spacing and radius, the miss
threshold of `dtnt evaluate`, the Waymo horizons."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from dtnt_pipeline.io.arrow import row_array
from dtnt_pipeline.runner.manifest import read_manifest
from dtnt_pipeline.schemas import goals as G
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.workdir import WorkDir
from tests.support import av1_work_dir, designed_waymo_predictions, invoke, stage_rows


def _segment_d(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(P,) distance (m) from each point to the nearest segment [x0, y0, x1, y1] (brute force, in chunks)."""
    if len(points) > 1000:
        return np.concatenate([_segment_d(points[i : i + 1000], segments) for i in range(0, len(points), 1000)])
    a, b = segments[None, :, :2], segments[None, :, 2:]
    ab = b - a
    denom = np.where((ab**2).sum(-1) > 0, (ab**2).sum(-1), 1.0)
    t = np.clip(((points[:, None] - a) * ab).sum(-1) / denom, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.sqrt(((points[:, None] - closest) ** 2).sum(-1)).min(axis=1)


@pytest.mark.parametrize("spacing, radius", [(0.5, 1.5), (2.0, 4.0)])
def test_sample_goals_cli_spacing_and_radius(spacing: float, radius: float, av1_dir: Path, tmp_path: Path,
                                             tmp_path_factory: pytest.TempPathFactory) -> None:  # fmt: skip
    shared = av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_16", limit=16)
    shutil.copytree(WorkDir(shared).vectors, WorkDir(tmp_path).vectors)
    code, output = invoke(["sample-goals", "--data", str(tmp_path), "--spacing-m", str(spacing),
                           "--radius-m", str(radius)])  # fmt: skip
    assert code == 0, output
    manifest = read_manifest(WorkDir(tmp_path).goals)
    assert manifest is not None and manifest["config"]["spacing_m"] == spacing
    assert manifest["config"]["radius_m"] == radius
    vectors, goals = stage_rows(WorkDir(tmp_path).vectors), stage_rows(WorkDir(tmp_path).goals)
    for i in range(4):
        kinds = np.asarray(vectors[S.MAP_POLYLINE_KIND][i].as_py())
        owner = row_array(vectors.column(S.MAP_VECTOR_POLYLINE), i)
        segments = row_array(vectors.column(S.MAP_VECTORS), i)[kinds[owner] == 0, :4].astype(np.float64)
        points = row_array(goals.column(G.GOALS), i).astype(np.float64)
        np.testing.assert_allclose(points / spacing, np.round(points / spacing), atol=1e-4)
        assert _segment_d(points, segments).max() <= radius + 1e-3
        # in a 40 m box around the target, every lattice point within the radius is a candidate (and no other)
        lo, hi = np.round(-20 / spacing), np.round(20 / spacing)
        gx, gy = np.meshgrid(np.arange(lo, hi + 1), np.arange(lo, hi + 1), indexing="ij")
        grid = np.column_stack([gx.ravel(), gy.ravel()]) * spacing
        d = _segment_d(grid, segments)
        inside = (np.abs(points) <= hi * spacing + 1e-6).all(axis=1).sum()
        assert (d <= radius - 1e-3).sum() <= inside <= (d <= radius + 1e-3).sum()
        labels = goals[G.GOAL_LABEL_DIST_M][i].as_py()
        if goals[G.ENDPOINT_IN_REGION][i].as_py():  # the nearest lattice point is at most half a diagonal away
            assert labels <= spacing * np.sqrt(2) / 2 + 1e-6


@pytest.fixture(scope="module")
def waymo_work(waymo_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("waymo_cli")
    code, output = invoke(["preprocess", "--format", "waymo", "--input", str(waymo_file), "--data", str(work)])
    assert code == 0, output
    return work


def test_evaluate_cli_miss_threshold(waymo_file: Path, waymo_work: Path, tmp_path: Path) -> None:
    path = tmp_path / "designed.parquet"
    rates, final = designed_waymo_predictions(waymo_file, WorkDir(waymo_work).vectors, path)
    for threshold in (0.5, 2.0, 5.0):
        out = tmp_path / f"m{threshold}.json"
        code, output = invoke(["evaluate", "--data", str(waymo_work), "--predictions", str(path),
                               "--miss-threshold-m", str(threshold), "--out", str(out)])  # fmt: skip
        assert code == 0, output
        report = json.loads(out.read_text())
        assert report["miss_threshold_m"] == threshold
        assert report["k6"]["MR"] == pytest.approx(np.mean([f > threshold for f in final]))
        assert {key: report["waymo"][key] for key in rates} == pytest.approx(rates, abs=1e-9)
