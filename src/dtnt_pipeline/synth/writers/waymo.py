"""Waymo writer: `Scenario` protobufs (raw.waymo_proto) in TFRecord files (raw.tfrecord).

Layout: `DIR/synthetic.tfrecord-<k>-of-<n>` (five digits each), one file per chunk of scenarios (64) in
scenario order. Each Scenario: 91 timestamps (0.0 .. 9.0 s), current_time_index 10, one track per agent
(object_type 1 vehicle, 2 pedestrian; invalid states zero-filled with valid=false), sdc_track_index the ego,
tracks_to_predict = [the target, then up to max_targets - 1 nearby vehicles tracked over the whole past],
91 empty dynamic_map_states, and map features within MAP_CROP_RADIUS_M of
the target: lane centers (entry/exit lanes, neighbours, boundary references), road lines between
same-direction lanes, road edges / centre lines on the outer sides, crosswalks and a stop sign at every
stop line (which the reader turns into has_traffic_control).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dtnt_pipeline.raw import waymo_proto as wp
from dtnt_pipeline.raw.scenario import AgentType
from dtnt_pipeline.raw.tfrecord import write_tfrecord
from dtnt_pipeline.synth import geometry, naming
from dtnt_pipeline.synth.scenario import SynthScenario
from dtnt_pipeline.synth.sites import Site
from dtnt_pipeline.synth.writers import MAP_CROP_RADIUS_M, crop_center, lanes_near

FILE_STEM = "synthetic.tfrecord"
VEHICLE, LANE_SURFACE_STREET = 1, 2
BROKEN_SINGLE_WHITE, SOLID_DOUBLE_YELLOW, ROAD_EDGE_BOUNDARY = 1, 7, 1
HEIGHT_M, PEDESTRIAN_HEIGHT_M = 1.6, 1.75
_OBJECT_TYPES: dict[int, int] = {AgentType.VEHICLE: 1, AgentType.AV: 1, AgentType.PEDESTRIAN: 2, AgentType.CYCLIST: 3}
MPS_TO_MPH = 2.236936
LANE_SPACING_M = 1.0
TARGET_RADIUS_M = 50.0  # extra targets near the target: the map is cropped around it
STOP_SIGN_ID_BASE, CROSSWALK_ID_BASE = 950_000_000, 960_000_000


def file_name(index: int, count: int) -> str:
    """Name of TFRecord file `index` of `count`."""
    return f"{FILE_STEM}-{index:05d}-of-{count:05d}"


def _polyline(target: Any, xy: np.ndarray) -> None:
    for x, y in xy.tolist():
        target.add(x=x, y=y, z=0.0)


def _track(proto: Any, synth: SynthScenario, a: int) -> None:
    tr = synth.scenario.tracks
    kind = int(tr.object_types[a])
    track = proto.tracks.add(id=int(tr.track_ids[a]), object_type=_OBJECT_TYPES.get(kind, VEHICLE))
    height = HEIGHT_M if kind in (AgentType.VEHICLE, AgentType.AV) else PEDESTRIAN_HEIGHT_M
    length, width = synth.object_size_m[a].tolist()
    xy = np.nan_to_num(tr.positions_m[a]).tolist()
    heading = np.nan_to_num(tr.headings_rad[a]).tolist()
    vel = np.nan_to_num(tr.velocities_mps[a]).tolist()
    for t, ok in enumerate(tr.valid[a].tolist()):
        if ok:
            track.states.add(
                center_x=xy[t][0], center_y=xy[t][1], center_z=0.0, length=length, width=width, height=height,
                heading=heading[t], velocity_x=vel[t][0], velocity_y=vel[t][1], valid=True,
            )  # fmt: skip
        else:
            track.states.add(valid=False)


def _boundary_ids(site: Site, lane: int) -> tuple[int, int]:
    """Feature ids of the lane's left line and right line: a lane divider is the left line of the lane to
    its right, written once."""
    g = site.graph
    right = int(g.right_neighbor[lane])
    left_id = naming.lane_id(site.index, lane) * 10 + 1
    right_id = naming.lane_id(site.index, right) * 10 + 1 if right >= 0 else naming.lane_id(site.index, lane) * 10 + 2
    return left_id, right_id


def _lane_feature(proto: Any, site: Site, lane: int, preds: tuple[int, ...], points: np.ndarray) -> None:
    g = site.graph
    feature = proto.map_features.add(id=naming.lane_id(site.index, lane))
    center = feature.lane
    center.speed_limit_mph = float(g.speed_limit_mps[lane]) * MPS_TO_MPH
    center.type = LANE_SURFACE_STREET
    _polyline(center.polyline, points)
    center.entry_lanes.extend(naming.lane_id(site.index, p) for p in preds)
    center.exit_lanes.extend(naming.lane_id(site.index, s) for s in g.successors[lane])
    last = len(points) - 1
    for side, neighbour in (
        (center.left_neighbors, g.left_neighbor[lane]),
        (center.right_neighbors, g.right_neighbor[lane]),
    ):
        if neighbour >= 0:
            side.add(feature_id=naming.lane_id(site.index, int(neighbour)), self_start_index=0, self_end_index=last,
                     neighbor_start_index=0, neighbor_end_index=last)  # fmt: skip
    if not g.is_intersection[lane]:
        left_id, right_id = _boundary_ids(site, lane)
        left_type = BROKEN_SINGLE_WHITE if g.left_neighbor[lane] >= 0 else SOLID_DOUBLE_YELLOW
        right_type = BROKEN_SINGLE_WHITE if g.right_neighbor[lane] >= 0 else ROAD_EDGE_BOUNDARY
        center.left_boundaries.add(lane_start_index=0, lane_end_index=last, boundary_feature_id=left_id,
                                   boundary_type=left_type)  # fmt: skip
        center.right_boundaries.add(lane_start_index=0, lane_end_index=last, boundary_feature_id=right_id,
                                    boundary_type=right_type)  # fmt: skip


def _boundary_features(proto: Any, site: Site, lane: int) -> None:
    """The lane's left line (centre line or lane divider) and, on the outer side, its road edge."""
    g = site.graph
    if g.is_intersection[lane]:
        return
    left, right = (geometry.resample(b, 2 * LANE_SPACING_M) for b in g.boundaries(lane))
    left_id, right_id = _boundary_ids(site, lane)
    line = proto.map_features.add(id=left_id).road_line
    line.type = BROKEN_SINGLE_WHITE if g.left_neighbor[lane] >= 0 else SOLID_DOUBLE_YELLOW
    _polyline(line.polyline, left)
    if g.right_neighbor[lane] < 0:
        edge = proto.map_features.add(id=right_id).road_edge
        edge.type = ROAD_EDGE_BOUNDARY
        _polyline(edge.polyline, right)


def _map(proto: Any, synth: SynthScenario) -> None:
    site, g = synth.site, synth.site.graph
    center = crop_center(synth)
    lanes = lanes_near(g, center, MAP_CROP_RADIUS_M)
    preds = g.predecessors()
    for lane in lanes.tolist():
        _lane_feature(proto, site, lane, preds[lane], geometry.resample(g.centerline(lane), LANE_SPACING_M))
    for lane in lanes.tolist():
        _boundary_features(proto, site, lane)
    for lane in lanes.tolist():
        if g.stop_at_end[lane]:
            sign = proto.map_features.add(id=STOP_SIGN_ID_BASE + naming.lane_id(site.index, lane) % 10**8).stop_sign
            sign.lane.append(naming.lane_id(site.index, lane))
            x, y = g.centerline(lane)[-1].tolist()
            sign.position.x, sign.position.y, sign.position.z = x, y, 0.0
    for c, quad in enumerate(g.crosswalks):
        if np.hypot(*(quad.mean(axis=0) - center)) <= MAP_CROP_RADIUS_M:
            cw = proto.map_features.add(id=CROSSWALK_ID_BASE + 100 * site.index + c).crosswalk
            _polyline(cw.polygon, quad)


def predicted_tracks(synth: SynthScenario, max_targets: int = 1) -> list[int]:
    """Track indices for `tracks_to_predict`: the target (track 0), then up to `max_targets - 1` other vehicles
    (not the ego) valid at every observed step and within TARGET_RADIUS_M of the target now (so the cropped map covers
    their map window), in track order (like the real files, several targets per scenario)."""
    tracks = synth.scenario.tracks
    ego = int(synth.scenario.extra["ego_index"])  # type: ignore[call-overload]
    now = synth.scenario.num_observed_steps - 1
    near = np.hypot(*(tracks.positions_m[:, now] - tracks.positions_m[0, now]).T) <= TARGET_RADIUS_M
    others = [a for a in range(1, tracks.num_tracks) if a != ego and near[a]
              and tracks.object_types[a] == AgentType.VEHICLE and bool(tracks.valid[a, : now + 1].all())]  # fmt: skip
    return [0, *others[: max(0, max_targets - 1)]]


def scenario_proto(synth: SynthScenario, max_targets: int = 1) -> Any:
    """The Waymo `Scenario` message of one synthetic scenario (`max_targets`: see predicted_tracks)."""
    sc = synth.scenario
    proto = wp.Scenario()
    proto.scenario_id = sc.scenario_id
    proto.timestamps_seconds.extend(sc.tracks.timestamps_s.tolist())
    proto.current_time_index = sc.num_observed_steps - 1
    for a in range(sc.tracks.num_tracks):
        _track(proto, synth, a)
    for _ in range(sc.tracks.num_steps):
        proto.dynamic_map_states.add()
    _map(proto, synth)
    proto.sdc_track_index = int(sc.extra["ego_index"])  # type: ignore[call-overload]
    for track in predicted_tracks(synth, max_targets):
        proto.tracks_to_predict.add(track_index=track, difficulty=1)
    return proto


def write_records(path: Path, synths: list[SynthScenario], max_targets: int = 1) -> Path:
    """Write the scenarios, in order, as one TFRecord file at `path` (`max_targets`: see predicted_tracks)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_tfrecord(path, (wp.encode_scenario(scenario_proto(s, max_targets)) for s in synths))
    return path
