"""Waymo Open Motion Dataset reader: TFRecord files of `Scenario` protobufs -> `raw.scenario.Scenario`.

No TensorFlow: framing comes from `raw.tfrecord`, the message classes from `raw.waymo_proto`.

Conventions of the Scenario this reader returns:
- track_ids are the Waymo int ids as str; the track at `sdc_track_index` has type AgentType.AV;
- positions, headings and velocities are NaN where a state is not valid (Waymo stores filler there);
- target_indices follow `tracks_to_predict` order; `num_observed_steps = current_time_index + 1`;
- the time base (91 steps of 0.1 s, current_time_index 10; 11 steps in the test split) is checked per record
  (`raw.time_base`): another one skips that record ("bad_time_base");
- map: lane centerlines (lane_type = LaneCenter.type), road lines, road edges and crosswalk polygons
  (closed: the first point repeated at the end); `has_traffic_control` is True for lanes named by a stop
  sign or by a traffic signal state of the observed steps 0..current_time_index (never a later step);
  `turn_direction`/`is_intersection` are not in the data (NONE/False);
- `extra`: "difficulty" (S,) int8 per target, "sdc_track_index" int, "objects_of_interest" (K,) int64
  track ids, "polyline_types" (P,) int8 Waymo type code of each polyline (lane, road-line or road-edge
  type; 0 for crosswalks), "record_index" int, "warnings" list of (kind, sentence).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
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
from dtnt_pipeline.raw.tfrecord import TFRecord, read_records
from dtnt_pipeline.raw.time_base import check_time_base
from dtnt_pipeline.raw.waymo_checks import (
    checked_difficulty,
    checked_map_types,
    checked_object_types,
    compression_error,
    located,
    unexpected_record_error,
)
from dtnt_pipeline.raw.waymo_columns import (
    FEATURE_NUMBERS,
    MapColumns,
    TrackColumns,
    columns_from_wire,
    map_from_proto,
    tracks_from_proto,
)

DATASET = "waymo"
TFRECORD_MARK = ".tfrecord"

# Track.ObjectType -> AgentType (values outside the table -> UNKNOWN)
_AGENT_TYPES = np.array(
    [AgentType.UNKNOWN, AgentType.VEHICLE, AgentType.PEDESTRIAN, AgentType.CYCLIST, AgentType.OTHER],
    dtype=np.int8,
)
# MapFeature oneof name -> (PolylineKind, fewest points kept)
_MAP_KINDS: dict[str, tuple[PolylineKind, int]] = {
    "lane": (PolylineKind.LANE_CENTERLINE, 2),
    "road_line": (PolylineKind.ROAD_LINE, 2),
    "road_edge": (PolylineKind.ROAD_EDGE, 2),
    "crosswalk": (PolylineKind.CROSSWALK, 3),
}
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
            found.update(str(p.resolve()) for p in path.rglob("*") if _is_tfrecord_name(p.name) and p.is_file())
        elif path.is_file():
            if _is_tfrecord_name(path.name):
                found.add(str(path.resolve()))
        else:
            raise StageError(f"input path {path} does not exist")
    return sorted(found)


# --------------------------------------------------------------------------------------------- reading
def read_waymo(path: str, start: tuple[int, int] = (0, 0), count: int | None = None) -> Iterator[Scenario | InputError]:
    """Read one Waymo Motion TFRecord file: one Scenario (or one InputError) per unit, in file order.

    A bad record (kinds "undecodable", "no_target", "too_few_observed", "non_finite", "bad_value",
    "duplicate_timestamp", "bad_time_base") is yielded as an InputError and reading goes on with the next
    record; so is a framing problem of `raw.tfrecord.read_records` ("crc_mismatch": a corrupt record, or a
    corrupt header and the bytes up to the next intact one; "truncated_record", "empty_file").
    start (unit index, byte offset) and count: read only `count` units from that one on.
    """
    compressed = compression_error(path)
    if compressed is not None:
        yield compressed
        return
    for item in read_records(path, start, count):
        yield item if isinstance(item, InputError) else _record_to_scenario(item, path)


def _record_to_scenario(record: TFRecord, path: str) -> Scenario | InputError:
    """Decode and convert one record; a problem comes back as the InputError, not raised."""
    try:
        return scenario_from_bytes(
            record.data, source_path=path, record_index=record.index, record_offset=record.offset
        )
    except InputError as error:
        return located(error, path, record.index, record.offset)
    except Exception as exc:  # one bad record must never lose the records after it
        return unexpected_record_error(exc, path, record.index, record.offset)


def scenario_from_bytes(
    payload: bytes, *, source_path: str = "", record_index: int = 0, record_offset: int | None = None
) -> Scenario:
    """Convert one serialised Waymo `Scenario` (a TFRecord payload) to a `raw.scenario.Scenario`.

    The fast path: metadata from a `ScenarioHeader` parse, bulk arrays from the wire walk of
    `raw.waymo_columns`; when the walk gives up, the full message is parsed and read through the message
    API. Raises InputError: "undecodable" (not a Scenario protobuf) and the kinds of `scenario_from_proto`.
    source_path / record_index / record_offset only name the record in messages and `extra`.
    """
    where = f"{source_path}: record {record_index}"
    where += "" if record_offset is None else f" at byte offset {record_offset}"
    header = _decode(waymo_proto.decode_scenario_header, payload, where)
    walked = columns_from_wire(payload)
    if walked is None or len(walked[1].ids) != len(header.map_features):
        header = _decode(waymo_proto.decode_scenario, payload, where)
        walked = tracks_from_proto(header), map_from_proto(header)
    track_columns, map_columns = walked
    if not header.scenario_id and len(track_columns.ids) == 0:
        message = (
            f"{where}: the payload decodes but has neither a scenario_id nor tracks; "
            "is this a Waymo tf.Example file rather than the Scenario format?"
        )
        raise InputError("undecodable", message)
    return _convert(header, track_columns, map_columns, source_path, record_index)


def _decode(parse: Callable[[bytes], Any], payload: bytes, where: str) -> Any:
    """`parse(payload)`, a DecodeError turned into InputError("undecodable")."""
    try:
        return parse(payload)
    except waymo_proto.DecodeError as error:
        raise InputError("undecodable", f"{where}: not a Scenario protobuf ({error})") from None


def scenario_from_proto(proto: Any, *, source_path: str = "", record_index: int = 0) -> Scenario:
    """Convert a decoded Waymo `Scenario` message to a `raw.scenario.Scenario` (see the module doc).

    Reads the arrays through the message API (about ten times slower than `scenario_from_bytes`).
    Raises InputError (with scenario_id) for "no_target", "too_few_observed", "non_finite" (a target's
    valid state), "bad_value" (inconsistent sizes or indices) and "duplicate_timestamp".
    """
    return _convert(proto, tracks_from_proto(proto), map_from_proto(proto), source_path, record_index)


def _scenario_id(meta: Any, path: str, record_index: int) -> str:
    """The message's scenario_id, or `<file name>#<record index>` when it is empty."""
    return str(meta.scenario_id) or f"{os.path.basename(path)}#{record_index}"


def _convert(
    meta: Any, track_columns: TrackColumns, map_columns: MapColumns, source_path: str, record_index: int
) -> Scenario:
    """Build the Scenario from the metadata message (Scenario or ScenarioHeader) and the bulk columns."""
    scenario_id = _scenario_id(meta, source_path, record_index)
    timestamps_s = _timestamps(meta, scenario_id)
    current = _current_index(meta, len(timestamps_s), scenario_id)
    check_time_base(DATASET, timestamps_s, current + 1, f"scenario {scenario_id}", scenario_id)
    warnings: list[Warning_] = []
    tracks = _tracks(meta, track_columns, timestamps_s, scenario_id, warnings)
    _require_unique_track_ids(tracks.track_ids, scenario_id)
    targets, difficulty = _targets(meta, tracks, current, scenario_id)
    tracks = _drop_non_finite_states(tracks, targets, warnings, scenario_id)
    map_polylines, polyline_types = _map(meta, map_columns, current, warnings)
    extra: dict[str, object] = {
        "difficulty": difficulty,
        "sdc_track_index": int(meta.sdc_track_index),
        "objects_of_interest": np.asarray(meta.objects_of_interest, dtype=np.int64),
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


def _require_unique_track_ids(track_ids: np.ndarray, scenario_id: str) -> None:
    """InputError("duplicate") when two tracks of one scenario share an id: a sample is named by its
    scenario and track ids, so the scenario cannot be used (the file's other records are unaffected)."""
    ids, counts = np.unique(track_ids.astype(str), return_counts=True)
    repeated = ids[counts > 1]
    if len(repeated):
        raise InputError(
            "duplicate",
            f"scenario {scenario_id} has {int(counts[counts > 1][0])} tracks with id {repeated[0]} "
            f"({len(repeated)} repeated track id(s) in all); track ids must be unique in a scenario, so it is skipped",
            scenario_id=scenario_id,
        )


# --------------------------------------------------------------------------------------------- time
def _timestamps(meta: Any, scenario_id: str) -> np.ndarray:
    """(T,) float64 seconds, strictly increasing; raises InputError otherwise."""
    timestamps_s = np.asarray(meta.timestamps_seconds, dtype=np.float64)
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


def _current_index(meta: Any, num_steps: int, scenario_id: str) -> int:
    """current_time_index, checked to lie in [0, T)."""
    current = int(meta.current_time_index)
    if not 0 <= current < num_steps:
        message = f"current_time_index {current} is outside the {num_steps} time steps"
        raise InputError("bad_value", message, scenario_id=scenario_id)
    return current


# --------------------------------------------------------------------------------------------- tracks
def _state_grid(columns: TrackColumns, num_steps: int, scenario_id: str) -> dict[str, np.ndarray]:
    """ObjectState fields as (A, T) arrays ("valid" included); raises InputError on ragged tracks."""
    lengths = columns.lengths
    if np.any(lengths != num_steps):
        bad = int(np.argmax(lengths != num_steps))
        message = f"track {bad} has {lengths[bad]} states but the scenario has {num_steps} timestamps"
        raise InputError("bad_value", message, scenario_id=scenario_id)
    shape = (len(lengths), num_steps)
    grid = {name: values.reshape(shape) for name, values in columns.values.items()}
    grid["valid"] = columns.valid.reshape(shape)
    return grid


def _tracks(
    meta: Any, columns: TrackColumns, timestamps_s: np.ndarray, scenario_id: str, warnings: list[Warning_]
) -> Tracks:
    """Tracks on the scenario's time grid; NaN positions/headings/velocities where a state is invalid."""
    grid = _state_grid(columns, len(timestamps_s), scenario_id)
    valid = grid["valid"]
    invalid = ~valid
    positions_m = np.stack([grid["center_x"], grid["center_y"]], axis=-1)
    velocities_mps = np.stack([grid["velocity_x"], grid["velocity_y"]], axis=-1).astype(np.float64)
    headings_rad = grid["heading"].astype(np.float64)
    positions_m[invalid] = np.nan
    velocities_mps[invalid] = np.nan
    headings_rad[invalid] = np.nan
    return Tracks(
        track_ids=np.array([str(track_id) for track_id in columns.ids.tolist()], dtype=object),
        object_types=_object_types(checked_object_types(columns.object_types, warnings), meta),
        positions_m=positions_m,
        valid=valid,
        headings_rad=headings_rad,
        velocities_mps=velocities_mps,
        timestamps_s=timestamps_s,
    )


def _object_types(codes: np.ndarray, meta: Any) -> np.ndarray:
    """(A,) int8 AgentType from (A,) Track.object_type codes; the sdc track is AgentType.AV."""
    known = (codes >= 0) & (codes < len(_AGENT_TYPES))
    types = np.where(known, _AGENT_TYPES[np.where(known, codes, 0)], AgentType.UNKNOWN).astype(np.int8)
    sdc = int(meta.sdc_track_index)
    if meta.HasField("sdc_track_index") and 0 <= sdc < len(types):
        types[sdc] = AgentType.AV
    return types


def _targets(meta: Any, tracks: Tracks, current: int, scenario_id: str) -> tuple[np.ndarray, np.ndarray]:
    """(S,) int64 target track indices (proto order) and (S,) int8 difficulty; raises InputError."""
    required = meta.tracks_to_predict
    if len(required) == 0:
        raise InputError("no_target", "tracks_to_predict is empty", scenario_id=scenario_id)
    targets = np.array([r.track_index for r in required], dtype=np.int64)
    difficulty = checked_difficulty([int(r.difficulty) for r in required], scenario_id)
    outside = (targets < 0) | (targets >= tracks.num_tracks)
    if np.any(outside):
        message = f"tracks_to_predict names track index {targets[outside][0]} of {tracks.num_tracks} tracks"
        raise InputError("bad_value", message, scenario_id=scenario_id)
    not_now = ~tracks.valid[targets, current]
    if np.any(not_now):
        bad = int(targets[not_now][0])
        message = f"target track {tracks.track_ids[bad]} (index {bad}) is not valid at the current step {current}"
        raise InputError("too_few_observed", message, scenario_id=scenario_id)
    return targets, difficulty


def _drop_non_finite_states(tracks: Tracks, targets: np.ndarray, warnings: list[Warning_], scenario_id: str) -> Tracks:
    """Mark valid states with non-finite x/y invalid (a warning per track); raises for a target's."""
    bad = tracks.valid & ~np.all(np.isfinite(tracks.positions_m), axis=-1)
    if not np.any(bad):
        return tracks
    bad_targets = targets[np.any(bad[targets], axis=1)]
    if len(bad_targets):
        track = tracks.track_ids[bad_targets[0]]
        message = f"target track {track} has a valid state with non-finite coordinates"
        raise InputError("non_finite", message, scenario_id=scenario_id)
    for row in np.flatnonzero(np.any(bad, axis=1)).tolist():
        sentence = f"track {tracks.track_ids[row]}: {int(bad[row].sum())} valid state(s) with non-finite"
        warnings.append(("non_finite", sentence + " coordinates marked invalid"))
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
def _traffic_controlled_lanes(meta: Any, map_columns: MapColumns, current: int) -> set[int]:
    """Lane feature ids named by a stop sign or by a traffic signal state of steps 0..current.

    Later steps are the future: the test split does not carry them, and the inputs must not read them.
    """
    observed = meta.dynamic_map_states[: current + 1]
    lanes = {state.lane for dynamic in observed for state in dynamic.lane_states}
    for index in np.flatnonzero(map_columns.which == FEATURE_NUMBERS["stop_sign"]).tolist():
        lanes.update(meta.map_features[index].stop_sign.lane)
    return lanes


def _keep_features(map_columns: MapColumns, warnings: list[Warning_]) -> np.ndarray:
    """Indices of the features kept: a kind in _MAP_KINDS with enough points (a warning per drop)."""
    counts = np.diff(map_columns.offsets)
    keep = []
    for name, (kind, fewest) in _MAP_KINDS.items():
        of_kind = map_columns.which == FEATURE_NUMBERS[name]
        keep.append(np.flatnonzero(of_kind & (counts >= fewest)))
        tag = "bad_lane" if kind == PolylineKind.LANE_CENTERLINE else "bad_polyline"
        for index in np.flatnonzero(of_kind & (counts < fewest)).tolist():
            points = f"{counts[index]} point{'' if counts[index] == 1 else 's'}"
            sentence = f"{name} {map_columns.ids[index]} has {points} (at least {fewest} needed); dropped"
            warnings.append((tag, sentence))
    return np.sort(np.concatenate(keep))


def _polyline_points(map_columns: MapColumns, keep: np.ndarray, closed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) points and (P + 1,) offsets of the features `keep` (P,), in that order, in one gather.

    Where `closed` (P,) and a polygon's last point differs from its first, the first is repeated at the end.
    """
    points_m = map_columns.points_m
    starts, ends = map_columns.offsets[keep], map_columns.offsets[keep + 1]
    offsets = np.zeros(len(keep) + 1, dtype=np.int64)
    np.cumsum(ends - starts, out=offsets[1:])
    index = np.repeat(starts - offsets[:-1], ends - starts) + np.arange(offsets[-1])
    add = closed & np.any(points_m[starts] != points_m[ends - 1], axis=-1)
    if np.any(add):
        index = np.insert(index, offsets[1:][add], starts[add])
        offsets[1:] += np.cumsum(add)
    return points_m[index], offsets


def _map(meta: Any, map_columns: MapColumns, current: int, warnings: list[Warning_]) -> tuple[MapPolylines, np.ndarray]:
    """Lane centerlines, road lines, road edges and (closed) crosswalks; (P,) int8 Waymo type codes.

    Signal states count only up to step `current` (current_time_index).

    Polylines with too few points (lanes: "bad_lane") or non-finite points ("non_finite") are dropped,
    each with a (kind, sentence) appended to `warnings`.
    """
    keep = _keep_features(map_columns, warnings)
    kind_of = {FEATURE_NUMBERS[name]: kind for name, (kind, _) in _MAP_KINDS.items()}
    kinds = np.array([kind_of[which] for which in map_columns.which[keep].tolist()], dtype=np.int8)
    types = checked_map_types(map_columns.types[keep], warnings)
    feature_ids = map_columns.ids[keep]
    is_lane = kinds == PolylineKind.LANE_CENTERLINE
    controlled = np.array(sorted(_traffic_controlled_lanes(meta, map_columns, current)), dtype=np.int64)
    points_m, offsets = _polyline_points(map_columns, keep, kinds == PolylineKind.CROSSWALK)
    count = len(keep)
    map_polylines = MapPolylines(
        ids=np.array([str(i) for i in feature_ids.tolist()], dtype=object),
        kinds=kinds,
        offsets=offsets,
        points_m=points_m,
        turn_direction=np.full(count, TurnDirection.NONE, dtype=np.int8),
        is_intersection=np.zeros(count, dtype=bool),
        has_traffic_control=is_lane & np.isin(feature_ids, controlled),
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
        warnings.append(("non_finite", f"map feature {map_polylines.ids[index]} has non-finite points; dropped"))
    keep = np.flatnonzero(~bad)
    return map_polylines.subset(keep), types[keep]
