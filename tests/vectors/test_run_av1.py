"""dtnt preprocess on the real Argoverse 1 samples: counts, frame, round trip, map window."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import shapely

from dtnt_pipeline.io.arrow import row_array
from dtnt_pipeline.runner.errors_log import read_errors
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.support import stage_rows


@pytest.fixture(scope="module")
def av1_work(av1_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("av1")
    config = PreprocessConfig(format="argoverse1", inputs=(str(av1_dir),), map_dir=str(av1_dir / "map_files"))
    result = run_preprocess(config, work, RunOptions(progress=False))
    assert result.num_skipped == 0
    return work


def _raw_csvs(av1_dir: Path) -> list[Path]:
    return sorted(av1_dir.rglob("*.csv"))


def test_counts_match_inputs(av1_work: Path, av1_dir: Path) -> None:
    table = stage_rows(WorkDir(av1_work).vectors)
    assert table.num_rows == len(_raw_csvs(av1_dir)) == 43
    assert read_errors(WorkDir(av1_work).vectors / "_errors.jsonl") == []
    assert len(set(table.column(S.SAMPLE_ID).to_pylist())) == 43


def test_origin_heading_and_world_round_trip(av1_work: Path, av1_dir: Path) -> None:
    table = stage_rows(WorkDir(av1_work).vectors)
    paths = {p.stem: p for p in _raw_csvs(av1_dir)}
    for i in range(table.num_rows):
        history = row_array(table.column(S.TARGET_HISTORY), i)
        future = row_array(table.column(S.TARGET_FUTURE), i)
        assert np.abs(history[-1]).max() < 1e-4
        raw = pd.read_csv(paths[table.column(S.SCENARIO_ID)[i].as_py()])
        agent = raw[raw.OBJECT_TYPE == "AGENT"].sort_values("TIMESTAMP")
        # the heading from the raw world positions (last step minus 5 steps earlier), not the normalised ones
        xy = agent[["X", "Y"]].to_numpy()[:20]
        delta = xy[19] - xy[14] if np.hypot(*(xy[19] - xy[14])) >= 0.2 else xy[19] - xy[0]
        theta = table[S.THETA_RAD][i].as_py()
        assert abs((theta - (np.pi / 2 - np.arctan2(delta[1], delta[0])) + np.pi) % (2 * np.pi) - np.pi) < 1e-9
        assert len(future) == 30
        world = to_world(
            future,
            table[S.ORIGIN_X_M][i].as_py(),
            table[S.ORIGIN_Y_M][i].as_py(),
            table[S.THETA_RAD][i].as_py(),
        )
        np.testing.assert_allclose(world, agent[["X", "Y"]].to_numpy()[20:], atol=1e-3)
        world_hist = to_world(
            history,
            table[S.ORIGIN_X_M][i].as_py(),
            table[S.ORIGIN_Y_M][i].as_py(),
            table[S.THETA_RAD][i].as_py(),
        )
        np.testing.assert_allclose(world_hist, agent[["X", "Y"]].to_numpy()[:20], atol=1e-3)


def test_agent_vectors_use_only_the_past(av1_work: Path) -> None:
    table = stage_rows(WorkDir(av1_work).vectors)
    for i in range(table.num_rows):
        vectors = row_array(table.column(S.AGENT_VECTORS), i)
        assert vectors[:, 5].max() <= 1e-6  # t1 <= 0: no future leaks into the inputs
        is_target = np.asarray(table.column(S.AGENT_IS_TARGET)[i].as_py())
        assert is_target[0] and not is_target[1:].any()
        owner = row_array(table.column(S.AGENT_VECTOR_POLYLINE), i)
        assert (np.diff(owner) >= 0).all() and owner.max() + 1 == len(is_target)


def _city_centerlines(xml_path: Path) -> dict[str, np.ndarray]:
    root = ET.parse(xml_path).getroot()
    nodes = {n.get("id"): (float(n.get("x")), float(n.get("y"))) for n in root.iter("node")}
    return {w.get("lane_id"): np.array([nodes[nd.get("ref")] for nd in w.iter("nd")]) for w in root.iter("way")}


def test_map_window_is_exact(av1_work: Path, av1_dir: Path) -> None:
    table = stage_rows(WorkDir(av1_work).vectors)
    maps = {p.name.split("_")[2]: p for p in (av1_dir / "map_files").glob("*.xml")}
    city_lanes = {city: _city_centerlines(path) for city, path in maps.items()}
    for i in range(0, table.num_rows, 4):
        city = table[S.CITY][i].as_py()
        ox, oy = table[S.ORIGIN_X_M][i].as_py(), table[S.ORIGIN_Y_M][i].as_py()
        half = max(50.0, table[S.TARGET_SPEED_MPS][i].as_py() * 3.0 + 20.0)  # the default horizon rule, 3 s
        box = shapely.box(ox - half, oy - half, ox + half, oy + half)
        expected = {lid for lid, pts in city_lanes[city].items() if shapely.LineString(pts).intersects(box)}
        kept = set(table[S.MAP_POLYLINE_ID][i].as_py())
        assert kept == expected
        # the stored centerlines are the map's, in the normalised frame
        vectors = row_array(table.column(S.MAP_VECTORS), i)
        owner = row_array(table.column(S.MAP_VECTOR_POLYLINE), i)
        lane_ids = table[S.MAP_POLYLINE_ID][i].as_py()
        first = vectors[owner == 0]
        pts = np.vstack([first[:, :2], first[-1:, 2:4]])
        world = to_world(pts, ox, oy, table[S.THETA_RAD][i].as_py())
        np.testing.assert_allclose(world, city_lanes[city][lane_ids[0]], atol=1e-3)
