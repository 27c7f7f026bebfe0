"""Waymo traffic-control flags read the signal states of the observed steps only (issue 13, item 3)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dtnt_pipeline.raw import waymo_proto
from dtnt_pipeline.raw.scenario import PolylineKind, Scenario
from dtnt_pipeline.raw.tfrecord import iter_tfrecord, write_tfrecord
from dtnt_pipeline.raw.waymo import read_waymo


def _payload(waymo_file: Path) -> bytes:
    (record,) = list(iter_tfrecord(waymo_file))
    return record.data


def _uncontrolled_lanes(proto: Any) -> list[int]:
    """Lane feature ids named by no stop sign and no signal state of any step (brute force on the proto)."""
    named = {state.lane for dynamic in proto.dynamic_map_states for state in dynamic.lane_states}
    for feature in proto.map_features:
        if feature.HasField("stop_sign"):
            named.update(feature.stop_sign.lane)
    return [int(f.id) for f in proto.map_features if f.HasField("lane") and int(f.id) not in named]


def _flag(scenario: Scenario, lane_id: int) -> bool:
    (row,) = np.flatnonzero(scenario.map_polylines.ids == str(lane_id))
    assert scenario.map_polylines.kinds[row] == PolylineKind.LANE_CENTERLINE
    return bool(scenario.map_polylines.has_traffic_control[row])


def _read(tmp_path: Path, payload: bytes) -> Scenario:
    path = tmp_path / "signals.tfrecord"
    write_tfrecord(path, [payload])
    (item,) = list(read_waymo(str(path)))
    assert isinstance(item, Scenario), item
    return item


def test_signal_after_current_step_is_not_read(tmp_path: Path, waymo_file: Path) -> None:
    """A lane whose signal appears only after current_time_index is not flagged; one at that step is."""
    proto = waymo_proto.decode_scenario(_payload(waymo_file))
    current = int(proto.current_time_index)
    assert 0 < current < len(proto.dynamic_map_states) - 1
    future_lane, now_lane, past_lane = _uncontrolled_lanes(proto)[:3]
    for step in range(current + 1, len(proto.dynamic_map_states)):
        state = proto.dynamic_map_states[step].lane_states.add()
        state.lane, state.state = future_lane, 4
    state = proto.dynamic_map_states[current].lane_states.add()
    state.lane, state.state = now_lane, 4
    state = proto.dynamic_map_states[0].lane_states.add()
    state.lane, state.state = past_lane, 1
    scenario = _read(tmp_path, waymo_proto.encode_scenario(proto))
    assert not _flag(scenario, future_lane)
    assert _flag(scenario, now_lane)
    assert _flag(scenario, past_lane)


def test_real_record_flags_match_observed_states(waymo_file: Path) -> None:
    """On the real record the flagged lanes are exactly those named by a stop sign or a state of steps 0..10."""
    proto = waymo_proto.decode_scenario(_payload(waymo_file))
    current = int(proto.current_time_index)
    named = {s.lane for d in list(proto.dynamic_map_states)[: current + 1] for s in d.lane_states}
    for feature in proto.map_features:
        if feature.HasField("stop_sign"):
            named.update(feature.stop_sign.lane)
    (scenario,) = list(read_waymo(str(waymo_file)))
    assert isinstance(scenario, Scenario)
    lanes = scenario.map_polylines.kinds == PolylineKind.LANE_CENTERLINE
    flagged = {int(i) for i in scenario.map_polylines.ids[lanes & scenario.map_polylines.has_traffic_control]}
    kept = {int(i) for i in scenario.map_polylines.ids[lanes]}
    assert flagged == named & kept
    assert flagged
