"""dtnt preprocess on the real Argoverse 2 and Waymo samples: counts, frame, round trip to the raw files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import shapely

from dtnt_pipeline.io.arrow import row_array
from dtnt_pipeline.raw.tfrecord import iter_tfrecord
from dtnt_pipeline.raw.waymo_proto import decode_scenario
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.support import stage_rows


def _run(fmt: str, path: Path, work: Path) -> pa.Table:
    result = run_preprocess(PreprocessConfig(format=fmt, inputs=(str(path),)), work, RunOptions(progress=False))
    assert result.num_skipped == 0
    return stage_rows(WorkDir(work).vectors)


def _check_frame(table: pa.Table, i: int, raw_future: np.ndarray, raw_valid: np.ndarray) -> None:
    history = row_array(table.column(S.TARGET_HISTORY), i)
    future = row_array(table.column(S.TARGET_FUTURE), i)
    valid = np.asarray(table.column(S.TARGET_FUTURE_VALID)[i].as_py())
    assert np.abs(history[-1]).max() < 1e-4
    moving = history[np.isfinite(history[:, 0])]
    step = moving[-1] - moving[-3]
    if np.hypot(*step) > 0.5:  # the target moves forward along +y
        assert step[1] > 0 and abs(step[0]) < 0.35 * step[1]
    np.testing.assert_array_equal(valid, raw_valid)
    origin = (table[S.ORIGIN_X_M][i].as_py(), table[S.ORIGIN_Y_M][i].as_py())
    world = to_world(future[valid], *origin, table[S.THETA_RAD][i].as_py())
    np.testing.assert_allclose(world, raw_future[raw_valid], atol=1e-3)


def test_argoverse2(av2_dir: Path, tmp_path: Path) -> None:
    table = _run("argoverse2", av2_dir, tmp_path)
    assert table.num_rows == 1
    parquet = next(av2_dir.rglob("scenario_*.parquet"))
    raw = pd.read_parquet(parquet)
    focal = raw[raw.track_id == raw.focal_track_id.iloc[0]].set_index("timestep").reindex(range(110))
    assert table[S.TARGET_TRACK_ID][0].as_py() == raw.focal_track_id.iloc[0]
    future = focal[["position_x", "position_y"]].to_numpy()[50:]
    _check_frame(table, 0, future, np.isfinite(future[:, 0]))
    # the normalised heading of the target at the last observed step is +y
    theta = table[S.THETA_RAD][0].as_py()
    assert abs(((focal.heading.iloc[49] + theta) - np.pi / 2 + np.pi) % (2 * np.pi) - np.pi) < 1e-9


def test_waymo(waymo_file: Path, tmp_path: Path) -> None:
    table = _run("waymo", waymo_file, tmp_path)
    proto = decode_scenario(next(iter(iter_tfrecord(waymo_file))).data)
    targets = [p.track_index for p in proto.tracks_to_predict]
    assert table.num_rows == len(targets) == 3
    ids = table.column(S.TARGET_TRACK_ID).to_pylist()
    current = proto.current_time_index
    for index in targets:
        track = proto.tracks[index]
        i = ids.index(str(track.id))
        states = track.states
        xy = np.array([(s.center_x, s.center_y) for s in states])[current + 1 :]
        valid = np.array([s.valid for s in states])[current + 1 :]
        _check_frame(table, i, xy, valid)
        theta = table[S.THETA_RAD][i].as_py()
        assert abs(((states[current].heading + theta) - np.pi / 2 + np.pi) % (2 * np.pi) - np.pi) < 1e-5


def test_waymo_map_window(waymo_file: Path, tmp_path: Path) -> None:
    from dtnt_pipeline.raw.waymo import read_waymo

    table = _run("waymo", waymo_file, tmp_path)
    scenario = next(s for s in read_waymo(str(waymo_file)) if not isinstance(s, Exception))
    assert not isinstance(scenario, Exception)
    polylines = scenario.map_polylines
    for i in range(table.num_rows):
        ox, oy = table[S.ORIGIN_X_M][i].as_py(), table[S.ORIGIN_Y_M][i].as_py()
        half = max(50.0, table[S.TARGET_SPEED_MPS][i].as_py() * 8.0 + 20.0)  # the default horizon rule, 8 s
        box = shapely.box(ox - half, oy - half, ox + half, oy + half)
        expected = {
            (str(polylines.ids[j]), int(polylines.kinds[j]))
            for j in range(polylines.num_polylines)
            if len(polylines.polyline(j)) >= 2 and shapely.LineString(polylines.polyline(j)).intersects(box)
        }
        kept = set(zip(table[S.MAP_POLYLINE_ID][i].as_py(), table[S.MAP_POLYLINE_KIND][i].as_py(), strict=True))
        assert kept == expected and len(kept) > 10
