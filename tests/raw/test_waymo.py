"""Waymo reader: TFRecord framing, the runtime-built Scenario protobuf, and the conversion to Scenario."""

from __future__ import annotations

import struct
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dtnt_pipeline.errors import InputError, StageError
from dtnt_pipeline.raw import waymo_proto
from dtnt_pipeline.raw.scenario import AgentType, PolylineKind, Scenario
from dtnt_pipeline.raw.tfrecord import (
    HEADER_BYTES,
    encode_record,
    iter_tfrecord,
    masked_crc32c,
    write_tfrecord,
)
from dtnt_pipeline.raw.waymo import find_inputs, read_waymo, scenario_from_bytes, scenario_from_proto
from dtnt_pipeline.raw.waymo_columns import columns_from_wire, map_from_proto, tracks_from_proto

# --------------------------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="session")
def waymo_bytes(waymo_file: Path) -> bytes:
    """The whole real TFRecord file."""
    return waymo_file.read_bytes()


@pytest.fixture(scope="session")
def waymo_payload(waymo_file: Path) -> bytes:
    """The serialised Scenario of the real file's only record."""
    (record,) = list(iter_tfrecord(waymo_file))
    return record.data


@pytest.fixture(scope="session")
def real_scenario(waymo_file: Path) -> Scenario:
    """The real record read through read_waymo."""
    (item,) = list(read_waymo(str(waymo_file)))
    assert isinstance(item, Scenario), item
    return item


def _proto(payload: bytes) -> Any:
    return waymo_proto.decode_scenario(payload)


def _read_all(path: Path) -> list[Scenario | InputError]:
    return list(read_waymo(str(path)))


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _kinds(items: list[Scenario | InputError]) -> list[str]:
    return ["ok" if isinstance(item, Scenario) else item.kind for item in items]


# --------------------------------------------------------------------------------------------- real file


def test_real_file_shapes(real_scenario: Scenario) -> None:
    """One scenario, 83 tracks x 91 steps, current index 10, 3 targets, all valid now."""
    tracks = real_scenario.tracks
    assert real_scenario.dataset == "waymo" and real_scenario.city == ""
    assert real_scenario.scenario_id == "637f20cafde22ff8"
    assert tracks.num_tracks == 83 and tracks.num_steps == 91
    assert tracks.positions_m.shape == (83, 91, 2) and tracks.velocities_mps.shape == (83, 91, 2)
    assert tracks.headings_rad.shape == (83, 91) and tracks.valid.dtype == bool
    assert real_scenario.num_observed_steps == 11
    assert real_scenario.target_indices.tolist() == [72, 43, 42]
    assert tracks.valid[real_scenario.target_indices, 10].all()
    assert np.allclose(np.diff(tracks.timestamps_s), 0.1, atol=1e-3)


def test_real_file_tracks_match_proto(real_scenario: Scenario, waymo_payload: bytes) -> None:
    """Arrays hold the proto's values; invalid states are NaN; the sdc is AgentType.AV."""
    proto = _proto(waymo_payload)
    tracks = real_scenario.tracks
    state = proto.tracks[72].states[10]
    assert tracks.positions_m[72, 10].tolist() == [state.center_x, state.center_y]
    assert tracks.velocities_mps[72, 10].tolist() == [state.velocity_x, state.velocity_y]
    assert tracks.headings_rad[72, 10] == state.heading
    assert tracks.track_ids[72] == str(proto.tracks[72].id)
    invalid = ~tracks.valid
    assert invalid.any() and np.isnan(tracks.positions_m[invalid]).all()
    assert np.isfinite(tracks.positions_m[tracks.valid]).all()
    assert real_scenario.extra["sdc_track_index"] == 82
    assert tracks.object_types[82] == AgentType.AV
    assert set(tracks.object_types[:82].tolist()) <= {int(t) for t in AgentType if t != AgentType.AV}
    assert real_scenario.extra["difficulty"].tolist() == [1, 1, 2]  # type: ignore[attr-defined]


def test_real_file_map_counts(real_scenario: Scenario, waymo_payload: bytes) -> None:
    """Kept polylines plus dropped ones (each with a warning) add up to the proto's feature counts."""
    proto = _proto(waymo_payload)
    in_proto = Counter(feature.WhichOneof("feature_data") for feature in proto.map_features)
    assert sum(in_proto.values()) == 301
    kinds = Counter(real_scenario.map_polylines.kinds.tolist())
    warnings = real_scenario.extra["warnings"]
    assert isinstance(warnings, list)
    dropped = Counter(sentence.split()[0] for _, sentence in warnings)
    for name, kind in [
        ("lane", PolylineKind.LANE_CENTERLINE),
        ("road_line", PolylineKind.ROAD_LINE),
        ("road_edge", PolylineKind.ROAD_EDGE),
        ("crosswalk", PolylineKind.CROSSWALK),
    ]:
        assert kinds[kind] + dropped[name] == in_proto[name], name
    assert ("bad_lane" in {tag for tag, _ in warnings}) == (dropped["lane"] > 0)
    assert in_proto["lane"] == 199


def test_real_file_map_geometry(real_scenario: Scenario) -> None:
    """CSR offsets are consistent, every polyline has two points or more, crosswalks are closed."""
    polylines = real_scenario.map_polylines
    assert polylines.offsets[0] == 0 and polylines.offsets[-1] == len(polylines.points_m)
    assert (np.diff(polylines.offsets) >= 2).all()
    assert np.isfinite(polylines.points_m).all()
    for index in np.flatnonzero(polylines.kinds == PolylineKind.CROSSWALK):
        points = polylines.polyline(int(index))
        assert len(points) >= 4 and (points[0] == points[-1]).all()
    lanes = polylines.kinds == PolylineKind.LANE_CENTERLINE
    assert set(polylines.lane_type[lanes].tolist()) <= {0, 1, 2, 3}
    assert (polylines.lane_type[~lanes] == 0).all()
    assert polylines.has_traffic_control[lanes].any() and not polylines.has_traffic_control[~lanes].any()


def test_closed_crosswalk_is_not_closed_twice(waymo_payload: bytes, real_scenario: Scenario) -> None:
    """A crosswalk polygon that already ends on its first point keeps its points as they are."""
    proto = _proto(waymo_payload)
    crosswalk = next(f for f in proto.map_features if f.WhichOneof("feature_data") == "crosswalk")
    first = crosswalk.crosswalk.polygon[0]
    crosswalk.crosswalk.polygon.add(x=first.x, y=first.y, z=first.z)
    again = scenario_from_bytes(waymo_proto.encode_scenario(proto))
    ids = real_scenario.map_polylines.ids.tolist()
    index = ids.index(str(crosswalk.id))
    assert again.map_polylines.ids.tolist() == ids
    assert np.array_equal(again.map_polylines.polyline(index), real_scenario.map_polylines.polyline(index))


def test_real_file_crcs(waymo_bytes: bytes, waymo_file: Path) -> None:
    """Both CRCs of every record match the masked CRC-32C; the reader accepts the file."""
    offset, count = 0, 0
    while offset < len(waymo_bytes):
        length, length_crc = struct.unpack_from("<QI", waymo_bytes, offset)
        data = waymo_bytes[offset + HEADER_BYTES : offset + HEADER_BYTES + length]
        (data_crc,) = struct.unpack_from("<I", waymo_bytes, offset + HEADER_BYTES + length)
        assert masked_crc32c(waymo_bytes[offset : offset + 8]) == length_crc
        assert masked_crc32c(data) == data_crc
        offset += HEADER_BYTES + length + 4
        count += 1
    assert count == 1 == len(list(iter_tfrecord(waymo_file)))


def test_masked_crc_known_value() -> None:
    """CRC-32C("123456789") is 0xE3069283; check the masking formula on it."""
    crc = 0xE3069283
    expected = ((((crc >> 15) | (crc << 17)) & 0xFFFFFFFF) + 0xA282EAD8) & 0xFFFFFFFF
    assert masked_crc32c(b"123456789") == expected


# --------------------------------------------------------------------------------------------- framing errors


def test_truncated_file(tmp_path: Path, waymo_bytes: bytes) -> None:
    """A file cut inside the data or inside the header gives truncated_record naming record and offset."""
    for cut in (len(waymo_bytes) - 100, 7):
        (error,) = _read_all(_write(tmp_path / f"cut{cut}.tfrecord", waymo_bytes[:cut]))
        assert isinstance(error, InputError) and error.kind == "truncated_record"
        assert "record 0" in error.message and "offset 0" in error.message


def test_truncated_after_good_record(tmp_path: Path, waymo_bytes: bytes) -> None:
    """The good first record comes out, then the truncation of the second (at its byte offset)."""
    path = _write(tmp_path / "two.tfrecord", waymo_bytes + waymo_bytes[:500])
    items = _read_all(path)
    assert _kinds(items) == ["ok", "truncated_record"]
    assert f"record 1 at byte offset {len(waymo_bytes)}" in items[1].message  # type: ignore[union-attr]


def test_flipped_data_byte(tmp_path: Path, waymo_bytes: bytes) -> None:
    """A byte flipped in the payload gives crc_mismatch."""
    data = bytearray(waymo_bytes)
    data[HEADER_BYTES + 1000] ^= 0x01
    (error,) = _read_all(_write(tmp_path / "flip.tfrecord", bytes(data)))
    assert isinstance(error, InputError) and error.kind == "crc_mismatch" and "data" in error.message


def test_flipped_length_byte(tmp_path: Path, waymo_bytes: bytes) -> None:
    """A byte flipped in the length gives crc_mismatch on the header (not a huge read)."""
    data = bytearray(waymo_bytes)
    data[6] ^= 0x10
    (error,) = _read_all(_write(tmp_path / "flip_len.tfrecord", bytes(data)))
    assert isinstance(error, InputError) and error.kind == "crc_mismatch" and "length" in error.message


def test_empty_file(tmp_path: Path) -> None:
    """A zero-byte file gives empty_file."""
    (error,) = _read_all(_write(tmp_path / "empty.tfrecord", b""))
    assert isinstance(error, InputError) and error.kind == "empty_file"


def test_garbage_payload_then_good_record(tmp_path: Path, waymo_payload: bytes) -> None:
    """Valid framing around garbage -> undecodable; the good record after it still comes out."""
    garbage = b"\xff" * 64
    tf_example_like = b"\x0a\x08\x0a\x06\x0a\x04\x08\x01\x10\x02"  # decodes as 1 packed timestamp
    unknown_only = b"\x78\x01"  # field 15: unknown to Scenario
    path = tmp_path / "mixed.tfrecord"
    write_tfrecord(path, [garbage, tf_example_like, unknown_only, waymo_payload])
    items = _read_all(path)
    assert _kinds(items) == ["undecodable", "undecodable", "undecodable", "ok"]
    assert "record 0" in items[0].message and "tf.Example" in items[1].message  # type: ignore[union-attr]


# --------------------------------------------------------------------------------------------- record errors


def _mutated(payload: bytes, change: Any) -> bytes:
    proto = _proto(payload)
    change(proto)
    return waymo_proto.encode_scenario(proto)


def _clear_targets(proto: Any) -> None:
    del proto.tracks_to_predict[:]


def _invalid_now(proto: Any) -> None:
    proto.tracks[proto.tracks_to_predict[1].track_index].states[10].valid = False


def _nan_target(proto: Any) -> None:
    proto.tracks[proto.tracks_to_predict[0].track_index].states[3].center_x = float("nan")


def _nan_other(proto: Any) -> None:
    proto.tracks[0].states[5].center_y = float("inf")
    proto.map_features[0].road_edge.polyline[2].x = float("nan")


def test_record_level_errors(tmp_path: Path, waymo_payload: bytes) -> None:
    """no_target, too_few_observed and non_finite come out as InputErrors with the scenario id."""
    changes = [_clear_targets, _invalid_now, _nan_target]
    path = tmp_path / "bad.tfrecord"
    write_tfrecord(path, [*(_mutated(waymo_payload, c) for c in changes), waymo_payload])
    items = _read_all(path)
    assert _kinds(items) == ["no_target", "too_few_observed", "non_finite", "ok"]
    assert all(item.scenario_id == "637f20cafde22ff8" for item in items)


def test_non_finite_non_target_is_a_warning(waymo_payload: bytes) -> None:
    """A non-target's non-finite state is marked invalid; a non-finite map polyline is dropped."""
    proto = _proto(_mutated(waymo_payload, _nan_other))
    scenario = scenario_from_proto(proto, source_path="x.tfrecord")
    assert not scenario.tracks.valid[0, 5] and np.isnan(scenario.tracks.positions_m[0, 5]).all()
    assert str(proto.map_features[0].id) not in set(scenario.map_polylines.ids.tolist())
    assert [tag for tag, _ in scenario.extra["warnings"]].count("non_finite") == 2  # type: ignore[attr-defined]


# --------------------------------------------------------------------------------------------- round trips


def test_tfrecord_round_trip(tmp_path: Path) -> None:
    """write_tfrecord -> iter_tfrecord gives back the payloads, indices and offsets."""
    payloads = [b"", b"a", bytes(range(256)) * 40, b"\x00" * 3]
    path = tmp_path / "round.tfrecord"
    assert write_tfrecord(path, iter(payloads)) == 4
    records = list(iter_tfrecord(path))
    assert [r.data for r in records] == payloads
    assert [r.index for r in records] == [0, 1, 2, 3]
    assert records[1].offset == len(encode_record(b""))
    assert path.stat().st_size == sum(len(encode_record(p)) for p in payloads)
    assert not list(tmp_path.glob("*.incomplete"))


def test_proto_encode_is_byte_identical(waymo_payload: bytes) -> None:
    """Decoding then encoding the real record gives the same bytes (unknown fields kept)."""
    assert waymo_proto.encode_scenario(_proto(waymo_payload)) == waymo_payload


def _assert_same(a: Any, b: Any) -> None:
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    else:
        assert a == b


def test_proto_round_trip_preserves_arrays(waymo_payload: bytes, real_scenario: Scenario) -> None:
    """Scenario arrays from decode(encode(decode(real))) equal those read from the real record."""
    again = scenario_from_proto(
        _proto(waymo_proto.encode_scenario(_proto(waymo_payload))),
        source_path=real_scenario.source_path,
    )
    _assert_scenarios_equal(real_scenario, again)


def _assert_scenarios_equal(a: Scenario, b: Scenario) -> None:
    for part in ("tracks", "map_polylines"):
        for name, value in vars(getattr(a, part)).items():
            _assert_same(value, getattr(getattr(b, part), name))
    _assert_same(a.target_indices, b.target_indices)
    assert (a.scenario_id, a.num_observed_steps) == (b.scenario_id, b.num_observed_steps)
    assert a.extra.keys() == b.extra.keys()
    for key, value in a.extra.items():
        _assert_same(value, b.extra[key])


# --------------------------------------------------------------------------------------------- wire walk


def _assert_columns_equal(payload: bytes) -> None:
    walked = columns_from_wire(payload)
    assert walked is not None
    proto = _proto(payload)
    for fast, slow in zip(walked, (tracks_from_proto(proto), map_from_proto(proto)), strict=True):
        for name, value in vars(slow).items():
            if isinstance(value, dict):
                assert value.keys() == getattr(fast, name).keys()
                for key in value:
                    _assert_same(value[key], getattr(fast, name)[key])
            else:
                _assert_same(value, getattr(fast, name))


def test_wire_columns_match_message_api(waymo_payload: bytes) -> None:
    """The numba wire walk gives exactly the arrays the protobuf message API gives, on the real record."""
    _assert_columns_equal(waymo_payload)


def test_fast_and_fallback_scenarios_agree(waymo_payload: bytes, real_scenario: Scenario) -> None:
    """read_waymo (wire walk) and scenario_from_proto without payload (message API) agree."""
    slow = scenario_from_proto(_proto(waymo_payload), source_path=real_scenario.source_path)
    _assert_scenarios_equal(real_scenario, slow)


def _field(number: int, wire_type: int, body: bytes) -> bytes:
    key = bytes([number << 3 | wire_type])
    return key + (bytes([len(body)]) + body if wire_type == 2 else body)


def _edge_case_payload() -> bytes:
    """Negative / unknown codes, empty states, unknown fields, features without points or oneof."""
    empty_state = b""
    odd_state = waymo_proto.ObjectState(center_y=-2.5, heading=1.25, valid=True).SerializeToString()
    odd_state += _field(15, 0, b"\x05") + _field(1, 5, b"\x00\x00\x80\x3f")  # unknown fields
    track = waymo_proto.Track(id=-7, object_type=9).SerializeToString()
    track += _field(3, 2, empty_state) + _field(3, 2, odd_state) + _field(14, 2, b"xy")
    scenario = waymo_proto.Scenario(scenario_id="edge", timestamps_seconds=[0.0, 0.1])
    scenario.map_features.add(id=-3).lane.type = 2
    scenario.map_features.add(id=2**40).crosswalk.polygon.add(x=1.0, y=2.0, z=3.0)
    scenario.map_features.add(id=5).stop_sign.lane.extend([-3, 4])
    scenario.map_features.add(id=6)
    road_line = scenario.map_features.add(id=7).road_line
    road_line.polyline.add(x=-1.5)
    road_line.polyline.add(y=4.0)
    return scenario.SerializeToString() + _field(2, 2, track) + _field(13, 2, b"lidar")


def test_wire_walk_edge_cases() -> None:
    """Edge cases decode the same through the wire walk and through the message API."""
    payload = _edge_case_payload()
    _assert_columns_equal(payload)
    walked = columns_from_wire(payload)
    assert walked is not None
    tracks, map_columns = walked
    assert tracks.ids.tolist() == [-7] and tracks.lengths.tolist() == [2]
    assert map_columns.ids.tolist() == [-3, 2**40, 5, 6, 7]
    assert map_columns.which.tolist() == [3, 8, 7, 0, 4]


def test_wire_walk_gives_up_and_falls_back(waymo_payload: bytes, real_scenario: Scenario) -> None:
    """Unexpected wire layouts make the walk give up; the message API then reads the record."""
    wrong_wire_type = waymo_payload + b"\x10\x01"  # tracks (2) as a varint: protobuf keeps it unknown
    two_oneofs = _field(8, 2, _field(1, 0, b"\x09") + _field(3, 2, b"") + _field(4, 2, b""))
    assert columns_from_wire(wrong_wire_type) is None
    assert columns_from_wire(waymo_payload + two_oneofs) is None
    again = scenario_from_bytes(wrong_wire_type)
    _assert_scenarios_equal(real_scenario, again)


def test_descriptor_field_numbers() -> None:
    """Field numbers, types and packing follow the public scenario.proto / map.proto."""
    scenario = waymo_proto.Scenario.DESCRIPTOR.fields_by_name
    numbers = {name: field.number for name, field in scenario.items()}
    assert numbers == {
        "scenario_id": 5,
        "timestamps_seconds": 1,
        "current_time_index": 10,
        "tracks": 2,
        "dynamic_map_states": 7,
        "map_features": 8,
        "sdc_track_index": 6,
        "objects_of_interest": 4,
        "tracks_to_predict": 11,
    }
    state = waymo_proto.ObjectState.DESCRIPTOR.fields_by_name
    assert state["center_x"].number == 2 and state["center_x"].cpp_type == state["center_x"].CPPTYPE_DOUBLE
    assert state["heading"].number == 8 and state["heading"].cpp_type == state["heading"].CPPTYPE_FLOAT
    lane = waymo_proto.LaneCenter.DESCRIPTOR.fields_by_name
    assert lane["entry_lanes"].number == 9 and lane["polyline"].number == 8


def test_packed_and_unpacked_repeated_scalars() -> None:
    """timestamps are written unpacked, lane links packed (as in the real files); both decode either way."""
    message = waymo_proto.Scenario(timestamps_seconds=[0.0, 0.1])
    encoded = waymo_proto.encode_scenario(message)
    assert encoded == b"\x09" + struct.pack("<d", 0.0) + b"\x09" + struct.pack("<d", 0.1)
    packed = b"\x0a\x10" + struct.pack("<dd", 0.0, 0.1)
    assert list(waymo_proto.decode_scenario(packed).timestamps_seconds) == [0.0, 0.1]
    lane = waymo_proto.LaneCenter(entry_lanes=[3, 300])
    assert lane.SerializeToString() == b"\x4a\x03\x03\xac\x02"
    unpacked = b"\x48\x03\x48\xac\x02"
    assert list(waymo_proto.LaneCenter.FromString(unpacked).entry_lanes) == [3, 300]


# --------------------------------------------------------------------------------------------- inputs


def test_find_inputs(tmp_path: Path) -> None:
    """Recursive, filtered on ".tfrecord" in the name, sorted, de-duplicated, missing path -> StageError."""
    (tmp_path / "a" / "b").mkdir(parents=True)
    names = ["a/x.tfrecord-00000-of-00002", "a/b/y.tfrecord", "a/readme.txt", "a/z.tfrecord.incomplete"]
    for name in names:
        (tmp_path / name).write_bytes(b"")
    found = find_inputs([tmp_path, tmp_path / "a" / "b" / "y.tfrecord", tmp_path / "a"])
    assert found == sorted(str((tmp_path / n).resolve()) for n in names[:2])
    with pytest.raises(StageError):
        find_inputs([tmp_path / "missing"])


def test_two_tracks_with_one_id_skip_the_record_naming_the_id(waymo_payload: bytes, tmp_path: Path) -> None:
    scenario = waymo_proto.decode_scenario(waymo_payload)
    twin = scenario.tracks.add()
    twin.CopyFrom(scenario.tracks[3])
    path = tmp_path / "dup.tfrecord"
    write_tfrecord(path, [waymo_proto.encode_scenario(scenario), waymo_payload])
    first, second = list(read_waymo(str(path)))
    assert isinstance(first, InputError) and first.kind == "duplicate"
    assert f"{path}: record 0 at byte offset 0" in first.message
    assert f"has 2 tracks with id {scenario.tracks[3].id} (1 repeated track id(s) in all)" in first.message
    assert isinstance(second, Scenario)  # the next record of the file is read as before
