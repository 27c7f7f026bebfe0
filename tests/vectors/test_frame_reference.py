"""Frames and headings against the raw files, computed here without the pipeline's frame code.

The normalised frame is checked with a rotation written out in this file (``x' = c dx - s dy``,
``y' = s dx + c dy``), never with `vectors.frame.rotation`, so a rotation bug cannot cancel out; the AV1
heading is recomputed from the raw CSV (world frame) with the documented rule, the AV2 / Waymo headings are
the recorded ones of the raw parquet / proto.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from dtnt_pipeline.io.arrow import row_array
from dtnt_pipeline.raw.tfrecord import iter_tfrecord
from dtnt_pipeline.raw.waymo_proto import decode_scenario
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.frame import estimate_heading, to_normalised
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.support import av1_work_dir, stage_rows


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _rotate_into(world: np.ndarray, origin: tuple[float, float], theta: float) -> np.ndarray:
    """World (T, 2) -> normalised, written out by hand (independent of vectors.frame)."""
    c, s = math.cos(theta), math.sin(theta)
    dx, dy = world[:, 0] - origin[0], world[:, 1] - origin[1]
    return np.column_stack([c * dx - s * dy, s * dx + c * dy])


def _raw_av1_agent(path: Path) -> np.ndarray:
    """(50, 2) AGENT positions of a raw Argoverse 1 CSV in timestamp order (csv module, no pandas)."""
    with open(path, newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if r["OBJECT_TYPE"] == "AGENT"]
    rows.sort(key=lambda r: float(r["TIMESTAMP"]))
    return np.array([(float(r["X"]), float(r["Y"])) for r in rows])


def _documented_heading(history: np.ndarray) -> float:
    """The heading rule of the docs, world frame: last point minus the point 5 steps earlier; when that moved
    < 0.2 m, last minus first; when that moved < 0.2 m too, pi / 2."""
    for start in (len(history) - 6, 0):
        dx, dy = history[-1] - history[start]
        if math.hypot(dx, dy) >= 0.2:
            return math.atan2(dy, dx)
    return math.pi / 2


@pytest.fixture(scope="module")
def av1_table(tmp_path_factory: pytest.TempPathFactory, av1_dir: Path) -> pa.Table:
    return stage_rows(WorkDir(av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_all")).vectors)


def test_av1_theta_is_the_raw_world_heading(av1_table: pa.Table, av1_dir: Path) -> None:
    paths = {p.stem: p for p in av1_dir.rglob("*.csv")}
    for i in range(av1_table.num_rows):
        agent = _raw_av1_agent(paths[av1_table[S.SCENARIO_ID][i].as_py()])
        heading = _documented_heading(agent[:20])
        theta = av1_table[S.THETA_RAD][i].as_py()
        assert abs(_wrap(theta - (math.pi / 2 - heading))) < 1e-9
        assert (av1_table[S.ORIGIN_X_M][i].as_py(), av1_table[S.ORIGIN_Y_M][i].as_py()) == pytest.approx(
            tuple(agent[19])
        )
        origin = tuple(agent[19])
        future = row_array(av1_table.column(S.TARGET_FUTURE), i)
        history = row_array(av1_table.column(S.TARGET_HISTORY), i)
        np.testing.assert_allclose(future, _rotate_into(agent[20:], origin, theta), atol=1e-6)
        np.testing.assert_allclose(history, _rotate_into(agent[:20], origin, theta), atol=1e-6)


def test_av1_vectors_and_speed_from_the_raw_csv(av1_table: pa.Table, av1_dir: Path) -> None:
    paths = {p.stem: p for p in av1_dir.rglob("*.csv")}
    for i in range(av1_table.num_rows):
        path = paths[av1_table[S.SCENARIO_ID][i].as_py()]
        agent = _raw_av1_agent(path)
        with open(path, newline="") as handle:
            times = sorted(float(r["TIMESTAMP"]) for r in csv.DictReader(handle) if r["OBJECT_TYPE"] == "AGENT")
        origin, theta = tuple(agent[19]), av1_table[S.THETA_RAD][i].as_py()
        local = _rotate_into(agent[:20], origin, theta)
        vectors = row_array(av1_table.column(S.AGENT_VECTORS), i)
        owner = row_array(av1_table.column(S.AGENT_VECTOR_POLYLINE), i)
        target = vectors[owner == 0]
        assert len(target) == 19  # the target is polyline 0, one vector per consecutive pair of steps
        np.testing.assert_allclose(target[:, :2], local[:-1], atol=1e-3)
        np.testing.assert_allclose(target[:, 2:4], local[1:], atol=1e-3)
        np.testing.assert_allclose(target[:, 5], np.array(times[1:20]) - times[19], atol=1e-5)
        speed = math.hypot(*(agent[19] - agent[18])) / (times[19] - times[18])
        assert av1_table[S.TARGET_SPEED_MPS][i].as_py() == pytest.approx(speed, rel=1e-9)


def test_to_world_and_to_normalised_on_hand_worked_points() -> None:
    # origin (1, 2), heading +x (theta = pi / 2): world (1, 3) lies 1 m left of the target -> (-1, 0)
    np.testing.assert_allclose(to_normalised(np.array([[1.0, 3.0], [2.0, 2.0]]), 1.0, 2.0, math.pi / 2),
                               [[-1.0, 0.0], [0.0, 1.0]], atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(to_world(np.array([[-1.0, 0.0], [0.0, 1.0]]), 1.0, 2.0, math.pi / 2),
                               [[1.0, 3.0], [2.0, 2.0]], atol=1e-12)  # fmt: skip
    # heading 30 degrees: a point 2 m ahead along the heading goes to (0, 2)
    theta = math.pi / 2 - math.radians(30)
    ahead = np.array([[10 + 2 * math.cos(math.radians(30)), -5 + 2 * math.sin(math.radians(30))]])
    np.testing.assert_allclose(to_normalised(ahead, 10.0, -5.0, theta), [[0.0, 2.0]], atol=1e-12)
    np.testing.assert_allclose(to_world(np.array([[0.0, 2.0]]), 10.0, -5.0, theta), ahead, atol=1e-12)


def test_estimate_heading_window_fallback_and_stationary() -> None:
    valid = np.ones(8, dtype=bool)
    # points[7] - points[2] is along +x; a window one step longer (from points[1]) or shorter (points[3]) is not
    track = np.array([[0, 0], [0, 5], [0, 10], [1, 11], [2, 10], [3, 10], [4, 10], [5, 10]], dtype=float)
    assert estimate_heading(track, valid) == pytest.approx(0.0)
    assert _documented_heading(track) == pytest.approx(0.0)
    # stalled at the end (< 0.2 m over the window): the whole history decides
    stalled = np.array([[0, 0], [3, 3], [6, 6], [6, 6.05], [6, 6.1], [6.05, 6.1], [6.1, 6.1], [6.1, 6.1]])
    assert estimate_heading(stalled, valid) == pytest.approx(math.atan2(6.1, 6.1))
    # 0.19 m in all: stationary -> pi / 2; exactly 0.2 m along -x counts as moving
    assert estimate_heading(np.array([[0, 0], [0.19, 0]] + [[0.19, 0]] * 6), valid) == pytest.approx(math.pi / 2)
    exact = np.array([[0.2, 0]] * 2 + [[0.0, 0]] * 6)
    assert estimate_heading(exact, valid) == pytest.approx(math.pi)
    # invalid steps are skipped; a single valid point gives pi / 2
    mask = np.array([True, False, False, True, True, False, False, False])
    assert estimate_heading(track, mask) == pytest.approx(math.atan2(10, 2))
    assert estimate_heading(track, np.eye(8, dtype=bool)[0]) == pytest.approx(math.pi / 2)
    mask = np.array([True, True, True, False, False, False, False, True])
    assert estimate_heading(track, mask) == pytest.approx(math.atan2(10, 5))


def test_argoverse2_heading_and_frame_from_the_raw_parquet(av2_dir: Path, tmp_path: Path) -> None:
    run_preprocess(PreprocessConfig(format="argoverse2", inputs=(str(av2_dir),)), tmp_path, RunOptions(progress=False))
    table = stage_rows(WorkDir(tmp_path).vectors)
    raw = pd.read_parquet(next(av2_dir.rglob("scenario_*.parquet")))
    focal = raw[raw.track_id == raw.focal_track_id.iloc[0]].set_index("timestep").reindex(range(110))
    theta = table[S.THETA_RAD][0].as_py()
    assert abs(_wrap(theta - (math.pi / 2 - focal.heading[49]))) < 1e-9
    origin = (focal.position_x[49], focal.position_y[49])
    assert (table[S.ORIGIN_X_M][0].as_py(), table[S.ORIGIN_Y_M][0].as_py()) == pytest.approx(origin, abs=1e-9)
    world = focal[["position_x", "position_y"]].to_numpy()
    valid = np.isfinite(world[50:, 0])
    future = row_array(table.column(S.TARGET_FUTURE), 0)
    np.testing.assert_allclose(future[valid], _rotate_into(world[50:], origin, theta)[valid], atol=1e-6)
    headings = row_array(table.column(S.TARGET_FUTURE_HEADING_RAD), 0)
    want = np.array([_wrap(h + theta) for h in focal.heading.to_numpy()[50:]])
    np.testing.assert_allclose(np.vectorize(_wrap)(headings[valid] - want[valid]), 0.0, atol=1e-9)
    speed = math.hypot(focal.velocity_x[49], focal.velocity_y[49])
    assert table[S.TARGET_SPEED_MPS][0].as_py() == pytest.approx(speed, rel=1e-9)
    assert table[S.DT_S][0].as_py() == pytest.approx(0.1)


def test_waymo_heading_and_frame_from_the_raw_proto(waymo_file: Path, tmp_path: Path) -> None:
    run_preprocess(PreprocessConfig(format="waymo", inputs=(str(waymo_file),)), tmp_path, RunOptions(progress=False))
    table = stage_rows(WorkDir(tmp_path).vectors)
    proto = decode_scenario(next(iter(iter_tfrecord(waymo_file))).data)
    now = proto.current_time_index
    ids = table.column(S.TARGET_TRACK_ID).to_pylist()
    turning = 0.0
    for request in proto.tracks_to_predict:
        states = proto.tracks[request.track_index].states
        i = ids.index(str(proto.tracks[request.track_index].id))
        theta = table[S.THETA_RAD][i].as_py()
        assert abs(_wrap(theta - (math.pi / 2 - states[now].heading))) < 1e-6
        origin = (states[now].center_x, states[now].center_y)
        world = np.array([(s.center_x, s.center_y) for s in states[now + 1 :]])
        valid = np.array([bool(s.valid) for s in states[now + 1 :]])
        future = row_array(table.column(S.TARGET_FUTURE), i)
        np.testing.assert_allclose(future[valid], _rotate_into(world, origin, theta)[valid], atol=1e-4)
        headings = row_array(table.column(S.TARGET_FUTURE_HEADING_RAD), i)
        raw = np.array([s.heading for s in states[now + 1 :]])
        error = np.vectorize(_wrap)(headings[valid] - (raw[valid] + theta))
        np.testing.assert_allclose(error, 0.0, atol=1e-5)
        assert np.isnan(headings[~valid]).all()
        turning = max(turning, float(np.ptp(raw[valid])))
        speed = math.hypot(states[now].velocity_x, states[now].velocity_y)
        assert table[S.TARGET_SPEED_MPS][i].as_py() == pytest.approx(speed, rel=1e-6)
    assert table[S.DT_S][0].as_py() == pytest.approx(float(np.median(np.diff(proto.timestamps_seconds))))
    assert turning > 0.1  # at least one target's heading changes over its future
