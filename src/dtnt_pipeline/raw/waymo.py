"""Waymo Open Motion Dataset reader: TFRecord files of `Scenario` protobufs -> `raw.scenario.Scenario`.

No TensorFlow: framing comes from `raw.tfrecord`, the message classes from `raw.waymo_proto`.

Conventions of the Scenario this reader returns:
- track_ids are the Waymo int ids as str; the track at `sdc_track_index` has type AgentType.AV;
- positions, headings and velocities are NaN where a state is not valid (Waymo stores filler there);
- target_indices follow `tracks_to_predict` order; `num_observed_steps = current_time_index + 1`;
- map: lane centerlines (lane_type = LaneCenter.type), road lines, road edges and crosswalk polygons
  (closed: the first point repeated at the end); `has_traffic_control` is True for lanes named by a stop
  sign or by a traffic signal state; `turn_direction`/`is_intersection` are not in the data (NONE/False);
- `extra`: "difficulty" (S,) int8 per target, "sdc_track_index" int, "objects_of_interest" (K,) int64
  track ids, "polyline_types" (P,) int8 Waymo type code of each polyline (lane, road-line or road-edge
  type; 0 for crosswalks), "record_index" int, "warnings" list of (kind, sentence).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator, Sequence
from operator import attrgetter
from pathlib import Path
from typing import Any

import numpy as np

from dtnt_pipeline.errors import InputError, StageError
from dtnt_pipeline.io.atomic import INCOMPLETE_SUFFIX
from dtnt_pipeline.raw import waymo_proto
from dtnt_pipeline.raw.scenario import (
    AgentType,
    MapPolylines,
    PolylineKind,
    Scenario,
    Tracks,
    TurnDirection,
)
from dtnt_pipeline.raw.tfrecord import TFRecord, iter_tfrecord

DATASET = "waymo"
TFRECORD_MARK = ".tfrecord"

# Track.ObjectType -> AgentType (values outside the table -> UNKNOWN)
_AGENT_TYPES = np.array(
    [AgentType.UNKNOWN, AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.CYCLIST, AgentType.OTHER],
    dtype=np.int8,
)
# MapFeature oneof name -> (PolylineKind, name of the repeated MapPoint field, fewest points kept)
_MAP_KINDS: dict[str, tuple[PolylineKind, str, int]] = {
    "lane": (PolylineKind.LANE_CENTERLINE, "polyline", 2),
    "road_line": (PolylineKind.ROAD_LINE, "polyline", 2),
    "road_edge": (PolylineKind.ROAD_EDGE, "polyline", 2),
    "crosswalk": (PolylineKind.CROSSWALK, "polygon", 3),
}
_STATE_FIELDS = (
    ("center_x", np.float64),
    ("center_y", np.float64),
    ("heading", np.float32),
    ("velocity_x", np.float32),
    ("velocity_y", np.float32),
    ("valid", np.bool_),
)
Warning_ = tuple[str, str]


# --------------------------------------------------------------------------------------------- inputs
def _is_tfrecord_name(name: str) -> bool:
    return TFRECORD_MARK in name and not name.endswith(INCOMPLETE_SUFFIX)


def find_inputs(paths: Sequence[Path]) -> list[str]:
    """TFRecord files under `paths`: files whose name contains ".tfrecord", directories searched recursively.

    Returns absolute, symlink-resolved paths, sorted and de-duplicated. Files still being written
    (`*.incomplete`) are skipped. Raises StageError when a path does not exist.
    """
    found: set[str] = set()
    for path in map(Path, paths):
        if path.is_dir():
            found.update(
                str(p.resolve()) for p in path.rglob("*") if _is_tfrecord_name(p.name) and p.is_file()
            )
        elif path.is_file():
            if _is_tfrecord_name(path.name):
                found.add(str(path.resolve()))
        else:
            raise StageError(f"input path {path} does not exist")
    return sorted(found)


# --------------------------------------------------------------------------------------------- reading
def read_waymo(path: str) -> Iterator[Scenario | InputError]:
    """Read one Waymo Motion TFRecord file: one Scenario (or one InputError) per record, in file order.

    A bad record (kinds "undecodable", "no_target", "too_few_observed", "non_finite", "bad_value",
    "duplicate_timestamp") is yielded as an InputError and reading goes on with the next record. A
    framing problem ("empty_file", "truncated_record", "crc_mismatch") is yielded and ends the file.
    """
    records = iter_tfrecord(path)
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except InputError as error:
            yield error
            return
        yield _record_to_scenario(record, path)


def _record_to_scenario(record: TFRecord, path: str) -> Scenario | InputError:
    """Decode and convert one record; a problem comes back as the InputError, not raised."""
    try:
        proto = _decode_record(record, path)
    except InputError as error:
        return error
    try:
        return scenario_from_proto(proto, source_path=path, record_index=record.index)
    except InputError as error:
        if error.scenario_id is None:
            error.scenario_id = _scenario_id(proto, path, record.index)
        return error


def _decode_record(record: TFRecord, path: str) -> Any:
    """Parse a record's payload as a Scenario; raises InputError("undecodable")."""
    where = f"{path}: record {record.index} at byte offset {record.offset}"
    try:
        proto = waymo_proto.decode_scenario(record.data)
    except waymo_proto.DecodeError as error:
        raise InputError("undecodable", f"{where}: not a Scenario protobuf ({error})") from None
    if not proto.scenario_id and len(proto.tracks) == 0:
        message = (
            f"{where}: the payload decodes but has neither a scenario_id nor tracks; "
            "is this a Waymo tf.Example file rather than the Scenario format?"
        )
        raise InputError("undecodable", message)
    return proto


def _scenario_id(proto: Any, path: str, record_index: int) -> str:
    """The proto's scenario_id, or `<file name>#<record index>` when it is empty."""
    return str(proto.scenario_id) or f"{os.path.basename(path)}#{record_index}"


def scenario_from_proto(proto: Any, *, source_path: str = "", record_index: int = 0) -> Scenario:
    """Convert a decoded Waymo `Scenario` message to a `raw.scenario.Scenario` (see the module doc).

    Raises InputError (with scenario_id) for "no_target", "too_few_observed", "non_finite" (a target's
    valid state), "bad_value" (inconsistent sizes or indices) and "duplicate_timestamp".
    """
    scenario_id = _scenario_id(proto, source_path, record_index)
    timestamps_s = _timestamps(proto, scenario_id)
    num_steps = len(timestamps_s)
    current = _current_index(proto, num_steps, scenario_id)
    tracks = _tracks_from_proto(proto, timestamps_s, scenario_id)
    targets, difficulty = _targets(proto, tracks, current, scenario_id)
    warnings: list[Warning_] = []
    tracks = _drop_non_finite_states(tracks, targets, warnings)
    map_polylines, polyline_types = map_from_proto(proto, warnings)
    extra: dict[str, object] = {
        "difficulty": difficulty,
        "sdc_track_index": int(proto.sdc_track_index),
        "objects_of_interest": np.asarray(proto.objects_of_interest, dtype=np.int64),
        "polyline_types": polyline_types,
        "record_index": record_index,
        "warnings": warnings,
    }
    return Scenario(
        scenario_id=scenario_id,
        dataset=DATASET,
        city="",
        tracks=tracks,
        map_polylines=map_polylines,
        target_indices=targets,
        num_observed_steps=current + 1,
        source_path=source_path,
        extra=extra,
    )


# --------------------------------------------------------------------------------------------- time
def _timestamps(proto: Any, scenario_id: str) -> np.ndarray:
    """(T,) float64 seconds, strictly increasing; raises InputError otherwise."""
    timestamps_s = np.asarray(proto.timestamps_seconds, dtype=np.float64)
    if len(timestamps_s) == 0:
        raise InputError("bad_value", "the scenario has no timestamps", scenario_id=scenario_id)
    steps = np.diff(timestamps_s)
    if not np.all(np.isfinite(timestamps_s)):
        raise InputError("non_finite", "a timestamp is not finite", scenario_id=scenario_id)
    if np.any(steps == 0):
        first = int(np.argmax(steps == 0)) + 1
        message = f"timestamp {first} repeats the previous one ({timestamps_s[first]} s)"
        raise InputError("duplicate_timestamp", message, scenario_id=scenario_id)
    if np.any(steps < 0):
        raise InputError("bad_value", "timestamps are not increasing", scenario_id=scenario_id)
    return timestamps_s


def _current_index(proto: Any, num_steps: int, scenario_id: str) -> int:
    """current_time_index, checked to lie in [0, T)."""
    current = int(proto.current_time_index)
    if not 0 <= current < num_steps:
        message = f"current_time_index {current} is outside the {num_steps} time steps"
        raise InputError("bad_value", message, scenario_id=scenario_id)
    return current


# --------------------------------------------------------------------------------------------- tracks
def _state_columns(proto: Any, num_steps: int, scenario_id: str) -> dict[str, np.ndarray]:
    """Each ObjectState field as an (A, T) array, read in one pass over all states per field."""
    tracks = proto.tracks
    lengths = np.fromiter((len(track.states) for track in tracks), dtype=np.int64, count=len(tracks))
    if np.any(lengths != num_steps):
        bad = int(np.argmax(lengths != num_steps))
        message = f"track {bad} has {lengths[bad]} states but the scenario has {num_steps} timestamps"
        raise InputError("bad_value", message, scenario_id=scenario_id)
    states = list(itertools.chain.from_iterable(track.states for track in tracks))
    shape = (len(tracks), num_steps)
    return {
        name: np.fromiter(map(attrgetter(name), states), dtype=dtype, count=len(states)).reshape(shape)
        for name, dtype in _STATE_FIELDS
    }


def _tracks_from_proto(proto: Any, timestamps_s: np.ndarray, scenario_id: str) -> Tracks:
    """Tracks on the scenario's time grid; NaN positions/headings/velocities where a state is invalid."""
    columns = _state_columns(proto, len(timestamps_s), scenario_id)
    valid = columns["valid"]
    invalid = ~valid
    positions_m = np.stack([columns["center_x"], columns["center_y"]], axis=-1)
    velocities_mps = np.stack([columns["velocity_x"], columns["velocity_y"]], axis=-1).astype(np.float64)
    headings_rad = columns["heading"].astype(np.float64)
    positions_m[invalid] = np.nan
    velocities_mps[invalid] = np.nan
    headings_rad[invalid] = np.nan
    return Tracks(
        track_ids=np.array([str(track.id) for track in proto.tracks], dtype=object),
        object_types=_object_types(proto),
        positions_m=positions_m,
        valid=valid,
        headings_rad=headings_rad,
        velocities_mps=velocities_mps,
        timestamps_s=timestamps_s,
    )


def _object_types(proto: Any) -> np.ndarray:
    """(A,) int8 AgentType; the sdc track (if its index is valid) is AgentType.AV."""
    codes = np.fromiter(
        (track.object_type for track in proto.tracks), dtype=np.int64, count=len(proto.tracks)
    )
    known = (codes >= 0) & (codes < len(_AGENT_TYPES))
    types = np.where(known, _AGENT_TYPES[np.where(known, codes, 0)], AgentType.UNKNOWN).astype(np.int8)
    sdc = int(proto.sdc_track_index)
    if proto.HasField("sdc_track_index") and 0 <= sdc < len(types):
        types[sdc] = AgentType.AV
    return types


def _targets(proto: Any, tracks: Tracks, current: int, scenario_id: str) -> tuple[np.ndarray, np.ndarray]:
    """(S,) int64 target track indices (proto order) and (S,) int8 difficulty; raises InputError."""
    required = proto.tracks_to_predict
    if len(required) == 0:
        raise InputError("no_target", "tracks_to_predict is empty", scenario_id=scenario_id)
    targets = np.array([r.track_index for r in required], dtype=np.int64)
    difficulty = np.array([r.difficulty for r in required], dtype=np.int8)
    outside = (targets < 0) | (targets >= tracks.num_tracks)
    if np.any(outside):
        message = f"tracks_to_predict names track index {targets[outside][0]} of {tracks.num_tracks} tracks"
        raise InputError("bad_value", message, scenario_id=scenario_id)
    not_now = ~tracks.valid[targets, current]
    if np.any(not_now):
        bad = int(targets[not_now][0])
        message = (
            f"target track {tracks.track_ids[bad]} (index {bad}) is not valid at the current step {current}"
        )
        raise InputError("too_few_observed", message, scenario_id=scenario_id)
    return targets, difficulty


def _drop_non_finite_states(tracks: Tracks, targets: np.ndarray, warnings: list[Warning_]) -> Tracks:
    """Mark valid states with non-finite x/y invalid (a warning per track); raises for a target's."""
    bad = tracks.valid & ~np.all(np.isfinite(tracks.positions_m), axis=-1)
    if not np.any(bad):
        return tracks
    bad_targets = targets[np.any(bad[targets], axis=1)]
    if len(bad_targets):
        track = tracks.track_ids[bad_targets[0]]
        message = f"target track {track} has a valid state with non-finite coordinates"
        raise InputError("non_finite", message)
    for row in np.flatnonzero(np.any(bad, axis=1)):
        count = int(bad[row].sum())
        warnings.append(
            (
                "non_finite",
                f"track {tracks.track_ids[row]}: {count} valid states with "
                "non-finite coordinates marked invalid",
            )
        )
    valid = tracks.valid & ~bad
    positions_m = tracks.positions_m.copy()
    positions_m[bad] = np.nan
    return Tracks(
        track_ids=tracks.track_ids,
        object_types=tracks.object_types,
        positions_m=positions_m,
        valid=valid,
        headings_rad=np.where(bad, np.nan, tracks.headings_rad),
        velocities_mps=np.where(bad[..., None], np.nan, tracks.velocities_mps),
        timestamps_s=tracks.timestamps_s,
    )


# --------------------------------------------------------------------------------------------- map
def _traffic_controlled_lanes(proto: Any) -> set[int]:
    """Lane feature ids named by a stop sign or by any traffic signal state."""
    lanes = {state.lane for dynamic in proto.dynamic_map_states for state in dynamic.lane_states}
    for feature in proto.map_features:
        if feature.WhichOneof("feature_data") == "stop_sign":
            lanes.update(feature.stop_sign.lane)
    return lanes


def _collect_polylines(proto: Any, warnings: list[Warning_]) -> tuple[list[Any], list[Any], list[Any]]:
    """The map features kept (kinds in _MAP_KINDS, enough points), their sub-messages and point lists."""
    features, subs, points = [], [], []
    for feature in proto.map_features:
        which = feature.WhichOneof("feature_data")
        if which not in _MAP_KINDS:
            continue
        kind, field, fewest = _MAP_KINDS[which]
        sub = getattr(feature, which)
        polyline = getattr(sub, field)
        if len(polyline) < fewest:
            tag = "bad_lane" if kind == PolylineKind.LANE_CENTERLINE else "bad_polyline"
            warnings.append(
                (tag, f"{which} {feature.id} has {len(polyline)} points (at least {fewest} needed); dropped")
            )
            continue
        features.append(feature)
        subs.append(sub)
        points.append(polyline)
    return features, subs, points


def _flat_points(point_lists: list[Any]) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) float64 points of all polylines, concatenated, and (P + 1,) int64 CSR offsets."""
    lengths = np.fromiter(map(len, point_lists), dtype=np.int64, count=len(point_lists))
    offsets = np.zeros(len(point_lists) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    flat = list(itertools.chain.from_iterable(point_lists))
    count = len(flat)
    xs = np.fromiter(map(attrgetter("x"), flat), dtype=np.float64, count=count)
    ys = np.fromiter(map(attrgetter("y"), flat), dtype=np.float64, count=count)
    return np.stack([xs, ys], axis=-1), offsets


def _close_polygons(
    points_m: np.ndarray, offsets: np.ndarray, closed: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Repeat the first point at the end of each polyline where `closed` (P,) and it is not already there."""
    if len(closed) == 0:
        return points_m, offsets
    starts, ends = offsets[:-1], offsets[1:]
    add = closed & np.any(points_m[starts] != points_m[ends - 1], axis=-1)
    if not np.any(add):
        return points_m, offsets
    index = np.insert(np.arange(len(points_m)), ends[add], starts[add])
    new_offsets = offsets.copy()
    new_offsets[1:] += np.cumsum(add)
    return points_m[index], new_offsets


def map_from_proto(proto: Any, warnings: list[Warning_]) -> tuple[MapPolylines, np.ndarray]:
    """Lane centerlines, road lines, road edges and (closed) crosswalks of a Waymo Scenario message.

    Returns the MapPolylines (points (N, 2) float64 metres, world frame) and (P,) int8 Waymo type codes.
    Polylines with too few points (lanes: "bad_lane") or non-finite points ("non_finite") are dropped,
    each with a (kind, sentence) appended to `warnings`.
    """
    features, subs, point_lists = _collect_polylines(proto, warnings)
    points_m, offsets = _flat_points(point_lists)
    kinds = np.array([_MAP_KINDS[f.WhichOneof("feature_data")][0] for f in features], dtype=np.int8)
    types = np.array([getattr(sub, "type", 0) for sub in subs], dtype=np.int8)
    ids = np.array([str(f.id) for f in features], dtype=object)
    controlled = _traffic_controlled_lanes(proto)
    is_lane = kinds == PolylineKind.LANE_CENTERLINE
    traffic = is_lane & np.array([f.id in controlled for f in features], dtype=bool)
    points_m, offsets = _close_polygons(points_m, offsets, kinds == PolylineKind.CROSSWALK)
    count = len(features)
    map_polylines = MapPolylines(
        ids=ids,
        kinds=kinds,
        offsets=offsets,
        points_m=points_m,
        turn_direction=np.full(count, TurnDirection.NONE, dtype=np.int8),
        is_intersection=np.zeros(count, dtype=bool),
        has_traffic_control=traffic,
        lane_type=np.where(is_lane, types, 0).astype(np.int8),
        parent=np.full(count, -1, dtype=np.int32),
    )
    return _drop_non_finite_polylines(map_polylines, types, warnings)


def _drop_non_finite_polylines(
    map_polylines: MapPolylines, types: np.ndarray, warnings: list[Warning_]
) -> tuple[MapPolylines, np.ndarray]:
    """Drop polylines with a non-finite point (a "non_finite" warning each)."""
    if map_polylines.num_polylines == 0:
        return map_polylines, types
    bad_point = ~np.all(np.isfinite(map_polylines.points_m), axis=-1)
    bad = np.add.reduceat(bad_point.astype(np.int64), map_polylines.offsets[:-1]) > 0
    if not np.any(bad):
        return map_polylines, types
    for index in np.flatnonzero(bad):
        warnings.append(
            ("non_finite", f"map feature {map_polylines.ids[index]} has non-finite points; dropped")
        )
    keep = np.flatnonzero(~bad)
    return map_polylines.subset(keep), types[keep]
