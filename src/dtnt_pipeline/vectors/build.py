"""Scenario -> one samples-table row per target: normalisation and VectorNet vectors (numpy, no step loops)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.raw.map_index import MapIndex
from dtnt_pipeline.raw.scenario import MapPolylines, Scenario
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.vectors.frame import estimate_heading, theta_for_heading, to_normalised, wrap_angle
from dtnt_pipeline.vectors.window import half_width_m


@dataclass(frozen=True)
class VectorConfig:
    """Vectorisation settings: the map window (argoverse-api's 'Manhattan' range; see vectors.window).

    window_half_width_m: the half-width, or with window_horizon_s the least half-width of the speed rule
    max(window_half_width_m, speed * window_horizon_s + window_margin_m).
    """

    window_half_width_m: float = 50.0
    window_horizon_s: float | None = None
    window_margin_m: float = 0.0


def sample_id(dataset: str, scenario_id: str, track_id: str) -> str:
    """The unique sample id "<dataset>/<scenario_id>/<track_id>"."""
    return f"{dataset}/{scenario_id}/{track_id}"


def target_heading(scenario: Scenario, target: int) -> float:
    """World heading (rad) of the target at the last observed step: the dataset's, else estimated."""
    now = scenario.num_observed_steps - 1
    given = scenario.tracks.headings_rad[target, now]
    if np.isfinite(given):
        return float(given)
    hist = slice(0, scenario.num_observed_steps)
    return estimate_heading(scenario.tracks.positions_m[target, hist], scenario.tracks.valid[target, hist])


def agent_vectors(
    positions_m: np.ndarray, valid: np.ndarray, times_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectors between consecutive valid observed steps of each agent.

    positions_m: (A, T_obs, 2) normalised; valid: (A, T_obs); times_s: (T_obs,) relative.
    Returns (V, 6) float32 vectors [x0, y0, x1, y1, t0, t1], (V,) int32 polyline of each vector (agents with no
    valid step dropped and the rest renumbered), and (A,) bool "agent kept". An agent seen once gets one
    zero-length vector.
    """
    agent, step = np.nonzero(valid)
    kept = np.zeros(valid.shape[0], dtype=bool)
    kept[agent] = True
    same_next = np.zeros(len(agent), dtype=bool)
    same_next[:-1] = agent[1:] == agent[:-1]
    starts = np.flatnonzero(same_next)
    counts = np.bincount(agent, minlength=valid.shape[0])
    singles = np.flatnonzero(np.isin(agent, np.flatnonzero(counts == 1)))
    a_idx = np.concatenate([starts, singles])
    b_idx = np.concatenate([starts + 1, singles])
    order = np.lexsort((step[a_idx], agent[a_idx]))
    a_idx, b_idx = a_idx[order], b_idx[order]
    p0 = positions_m[agent[a_idx], step[a_idx]]
    p1 = positions_m[agent[b_idx], step[b_idx]]
    vectors = np.column_stack([p0, p1, times_s[step[a_idx]], times_s[step[b_idx]]]).astype(np.float32)
    renumber = np.cumsum(kept) - 1
    return vectors, renumber[agent[a_idx]].astype(np.int32), kept


def map_vectors(polylines: MapPolylines, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectors between consecutive points of each polyline.

    points_m: (P_total, 2) the polylines' points already normalised. Returns (V, 5) float32
    [x0, y0, x1, y1, index_in_polyline] and (V,) int32 polyline index.
    """
    lengths = np.diff(polylines.offsets)
    owner = np.repeat(np.arange(polylines.num_polylines, dtype=np.int32), lengths)
    is_last = np.zeros(len(owner), dtype=bool)
    is_last[polylines.offsets[1:][lengths > 0] - 1] = True
    starts = np.flatnonzero(~is_last)
    index_in = starts - polylines.offsets[owner[starts]]
    vectors = np.column_stack([points_m[starts], points_m[starts + 1], index_in]).astype(np.float32)
    return vectors, owner[starts]


def _agent_order(num_tracks: int, target: int) -> np.ndarray:
    others = np.delete(np.arange(num_tracks), target)
    return np.concatenate([[target], others])


def _target_arrays(scenario: Scenario, target: int, origin: np.ndarray, theta: float) -> dict[str, Any]:
    tracks, n_obs = scenario.tracks, scenario.num_observed_steps
    pos = to_normalised(tracks.positions_m[target], origin[0], origin[1], theta)
    valid = tracks.valid[target]
    pos[~valid] = np.nan
    heading = np.asarray(wrap_angle(tracks.headings_rad[target] + theta), dtype=np.float64)
    heading[~valid] = np.nan
    vel = tracks.velocities_mps[target, n_obs - 1]
    if np.isfinite(vel).all():
        speed = float(np.hypot(vel[0], vel[1]))
    else:
        speed = _speed_from_positions(tracks.positions_m[target, :n_obs], valid[:n_obs], tracks.timestamps_s[:n_obs])
    future_speed = np.hypot(tracks.velocities_mps[target, n_obs:, 0], tracks.velocities_mps[target, n_obs:, 1])
    future_speed[~valid[n_obs:]] = np.nan
    return {
        S.TARGET_HISTORY: pos[:n_obs],
        S.TARGET_FUTURE: pos[n_obs:],
        S.TARGET_FUTURE_VALID: valid[n_obs:],
        S.TARGET_FUTURE_HEADING_RAD: heading[n_obs:],
        S.TARGET_SPEED_MPS: speed,
        S.TARGET_FUTURE_SPEED_MPS: future_speed,
    }


def _speed_from_positions(positions: np.ndarray, valid: np.ndarray, times: np.ndarray) -> float:
    idx = np.flatnonzero(valid)
    if len(idx) < 2 or times[idx[-1]] <= times[idx[-2]]:
        return 0.0
    a, b = idx[-2], idx[-1]
    return float(np.hypot(*(positions[b] - positions[a])) / (times[b] - times[a]))


def _map_columns(
    scenario: Scenario, origin: np.ndarray, theta: float, config: VectorConfig, speed_mps: float
) -> dict[str, Any]:
    index = scenario.map_index if isinstance(scenario.map_index, MapIndex) else MapIndex(scenario.map_polylines)
    half = half_width_m(speed_mps, config.window_half_width_m, config.window_horizon_s, config.window_margin_m)
    window = index.window(origin, half)
    if not np.any(scenario.map_polylines.kinds[window] == 0):
        raise InputError(
            "no_lanes",
            f"no lane centerline crosses the {half:g} m window around the target's last "
            f"observed position ({origin[0]:.1f}, {origin[1]:.1f}) in {scenario.source_path}",
            scenario_id=scenario.scenario_id,
        )
    local = scenario.map_polylines.subset(window)
    vectors, owner = map_vectors(local, to_normalised(local.points_m, origin[0], origin[1], theta))
    return {
        S.MAP_VECTORS: vectors,
        S.MAP_VECTOR_POLYLINE: owner,
        S.MAP_POLYLINE_ID: [str(i) for i in local.ids],
        S.MAP_POLYLINE_KIND: local.kinds,
        S.MAP_TURN_DIRECTION: local.turn_direction,
        S.MAP_IS_INTERSECTION: local.is_intersection,
        S.MAP_HAS_TRAFFIC_CONTROL: local.has_traffic_control,
        S.MAP_LANE_TYPE: local.lane_type,
        S.MAP_PARENT_POLYLINE: local.parent,
    }


def vectorise_sample(scenario: Scenario, target: int, config: VectorConfig) -> dict[str, Any]:
    """The samples-table row (column name -> value) for track row `target` of `scenario`."""
    tracks, n_obs = scenario.tracks, scenario.num_observed_steps
    track_id = str(tracks.track_ids[target])
    if not tracks.valid[target, n_obs - 1]:
        raise InputError(
            "too_few_observed",
            f"target {track_id} has no position at the last observed step",
            scenario_id=scenario.scenario_id,
        )
    origin = tracks.positions_m[target, n_obs - 1].astype(np.float64)
    theta = theta_for_heading(target_heading(scenario, target))
    times = tracks.timestamps_s - tracks.timestamps_s[n_obs - 1]
    order = _agent_order(tracks.num_tracks, target)
    obs_pos = to_normalised(tracks.positions_m[order, :n_obs], origin[0], origin[1], theta)
    vecs, owner, kept = agent_vectors(obs_pos, tracks.valid[order, :n_obs], times[:n_obs])
    kept_rows = order[kept]
    steps = np.diff(tracks.timestamps_s)
    row: dict[str, Any] = {
        S.SAMPLE_ID: sample_id(scenario.dataset, scenario.scenario_id, track_id),
        S.SCENARIO_ID: scenario.scenario_id,
        S.DATASET: scenario.dataset,
        S.CITY: scenario.city,
        S.TARGET_TRACK_ID: track_id,
        S.SOURCE_PATH: scenario.source_path,
        S.ORIGIN_X_M: float(origin[0]),
        S.ORIGIN_Y_M: float(origin[1]),
        S.THETA_RAD: theta,
        S.DT_S: float(np.median(steps)) if len(steps) else 0.0,
        S.NUM_OBSERVED_STEPS: n_obs,
        S.TARGET_TYPE: int(tracks.object_types[target]),
        S.TIMESTAMPS_S: times,
        S.AGENT_VECTORS: vecs,
        S.AGENT_VECTOR_POLYLINE: owner,
        S.AGENT_TRACK_ID: [str(t) for t in tracks.track_ids[kept_rows]],
        S.AGENT_TYPE: tracks.object_types[kept_rows],
        S.AGENT_IS_TARGET: kept_rows == target,
    }
    row.update(_target_arrays(scenario, target, origin, theta))
    row.update(_map_columns(scenario, origin, theta, config, row[S.TARGET_SPEED_MPS]))
    return row
