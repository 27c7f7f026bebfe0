"""The default map window follows the dataset's horizon (issue 13, item 2), on the real Waymo and AV2 samples.

Every target whose endpoint lies within 3 m of some lane of the WHOLE scenario map (brute force with shapely
on the raw map, independent of the window code) must get a goal candidate within 0.71 m (half the diagonal
of a 1 m cell) of its endpoint with the default settings of `dtnt preprocess` and `dtnt sample-goals`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely

from dtnt_pipeline.goals.run import GoalConfig, run_sample_goals
from dtnt_pipeline.raw import read_unit
from dtnt_pipeline.raw.scenario import PolylineKind, Scenario
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.schemas import goals as gs
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.vectors.window import half_width_m
from dtnt_pipeline.workdir import WorkDir

NEAR_LANE_M = 3.0
CELL_HALF_DIAGONAL_M = 0.71


def _work(fmt: str, path: Path, out: Path, window_m: float | None = None) -> Path:
    run_preprocess(PreprocessConfig(fmt, (str(path),), window_half_width_m=window_m), out, RunOptions(progress=False))
    run_sample_goals(GoalConfig(), out, RunOptions(progress=False))
    return out


def _scenarios(fmt: str, path: Path) -> list[Scenario]:
    units = [str(path)] if path.is_file() else [str(p) for p in sorted(path.rglob("scenario_*.parquet"))]
    return [s for u in units for s in read_unit(fmt, u, {}) if isinstance(s, Scenario)]


def _reachable_targets(scenarios: list[Scenario]) -> dict[str, np.ndarray]:
    """sample_id -> world endpoint, for targets ending within 3 m of a lane of the whole map."""
    out = {}
    for sc in scenarios:
        mp = sc.map_polylines
        rows = np.flatnonzero(mp.kinds == PolylineKind.LANE_CENTERLINE)
        lanes = shapely.MultiLineString([mp.points_m[mp.offsets[i] : mp.offsets[i + 1]] for i in rows])
        for t in sc.target_indices.tolist():
            valid = np.flatnonzero(sc.tracks.valid[t])
            end = sc.tracks.positions_m[t, valid[-1]]
            if valid[-1] >= sc.num_observed_steps and shapely.distance(shapely.Point(end), lanes) <= NEAR_LANE_M:
                out[f"{sc.dataset}/{sc.scenario_id}/{sc.tracks.track_ids[t]}"] = end
    return out


def _nearest_candidate_m(work: Path) -> dict[str, float]:
    vectors, goals = read_table(WorkDir(work).vectors), read_table(WorkDir(work).goals)
    ends = {}
    for row in vectors.to_pylist():
        fut, ok = np.asarray(row[vs.TARGET_FUTURE]), np.asarray(row[vs.TARGET_FUTURE_VALID])
        ends[row[vs.SAMPLE_ID]] = fut[np.flatnonzero(ok)[-1]]
    return {r[gs.SAMPLE_ID]: float(np.hypot(*(np.asarray(r[gs.GOALS]) - ends[r[gs.SAMPLE_ID]]).T).min())
            for r in goals.to_pylist()}  # fmt: skip


@pytest.mark.parametrize("fmt", ["waymo", "argoverse2"])
def test_reachable_endpoints_have_a_candidate(fmt: str, waymo_file: Path, av2_dir: Path, tmp_path: Path) -> None:
    path = waymo_file if fmt == "waymo" else av2_dir
    reachable = _reachable_targets(_scenarios(fmt, path))
    assert reachable  # Waymo: tracks 72 and 43 (track 42 ends 14 m off every lane); AV2: the focal track
    nearest = _nearest_candidate_m(_work(fmt, path, tmp_path / "work"))
    assert set(reachable) <= set(nearest)
    far = {s: round(nearest[s], 2) for s in reachable if nearest[s] > CELL_HALF_DIAGONAL_M}
    assert not far


def test_waymo_fast_target_needs_the_horizon_window(waymo_file: Path, tmp_path: Path) -> None:
    """Track row 43 ends about 106 m ahead: with --window-m 50 its nearest candidate is far, by default near."""
    (scenario,) = _scenarios("waymo", waymo_file)
    sid = f"waymo/{scenario.scenario_id}/{scenario.tracks.track_ids[43]}"
    fixed = _nearest_candidate_m(_work("waymo", waymo_file, tmp_path / "fixed", window_m=50.0))
    assert fixed[sid] > 10.0
    manifest = json.loads((WorkDir(tmp_path / "fixed").vectors / "_manifest.json").read_text())["config"]
    assert manifest["window_half_width_m"] == 50.0 and manifest["window_horizon_s"] is None
    auto = _nearest_candidate_m(_work("waymo", waymo_file, tmp_path / "auto"))
    assert auto[sid] <= CELL_HALF_DIAGONAL_M
    manifest = json.loads((WorkDir(tmp_path / "auto").vectors / "_manifest.json").read_text())["config"]
    assert manifest["window_half_width_m"] is None and manifest["window_horizon_s"] == 8.0
    assert manifest["window_min_m"] == 50.0 and manifest["window_margin_m"] == 20.0


def test_half_width_rule() -> None:
    assert half_width_m(14.7, 50.0, 8.0, 20.0) == pytest.approx(137.6)
    assert half_width_m(1.0, 50.0, 8.0, 20.0) == 50.0  # slow targets keep the least window
    assert half_width_m(float("nan"), 50.0, 6.0, 20.0) == 50.0
    assert half_width_m(30.0, 50.0, None, 20.0) == 50.0  # a fixed --window-m
