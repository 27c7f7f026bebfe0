"""Waymo Open Motion `Scenario` protobuf classes, built at runtime without protoc or TensorFlow.

The descriptor mirrors the public `waymo_open_dataset/protos/scenario.proto` and `map.proto`
(proto2, package `waymo.open_dataset`) with the same field numbers, types and packing:
`timestamps_seconds` and `objects_of_interest` are unpacked (proto2 default, as in the real files),
`LaneCenter.entry_lanes` / `exit_lanes` are packed. Any protobuf parser accepts either packing.

Differences from the real protos, all wire compatible:
- enum fields are declared `int32`, so an enum value this module does not know is kept, not dropped;
- lidar (`compressed_frame_laser_data` = 12) and camera tokens (`frame_camera_tokens` = 13) are not
  declared: they are kept as unknown fields on decode and written back unchanged on encode.

`ScenarioHeader` (and its `MapFeatureHeader`) are views of the same bytes without the bulk (tracks,
map geometry): the reader parses metadata with it and takes the bulk arrays from `raw.waymo_columns`.

The classes live in a private descriptor pool, so importing the official `waymo_open_dataset`
package in the same process does not clash.
"""

from __future__ import annotations

from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError, Message

PACKAGE = "waymo.open_dataset"
FILE_NAME = "dtnt_pipeline/waymo_scenario_subset.proto"

_F = descriptor_pb2.FieldDescriptorProto
_OPTIONAL = _F.LABEL_OPTIONAL
_REPEATED = _F.LABEL_REPEATED
_SCALAR_TYPES = {
    "double": _F.TYPE_DOUBLE,
    "float": _F.TYPE_FLOAT,
    "int32": _F.TYPE_INT32,
    "int64": _F.TYPE_INT64,
    "bool": _F.TYPE_BOOL,
    "string": _F.TYPE_STRING,
}

# message name -> [(field name, number, type or message name, repeated, packed, oneof index)]
_FieldSpec = tuple[str, int, str, bool, bool, int | None]
_ONEOF_FEATURE_DATA = 0

_MESSAGES: dict[str, list[_FieldSpec]] = {
    "MapPoint": [
        ("x", 1, "double", False, False, None),
        ("y", 2, "double", False, False, None),
        ("z", 3, "double", False, False, None),
    ],
    "BoundarySegment": [
        ("lane_start_index", 1, "int32", False, False, None),
        ("lane_end_index", 2, "int32", False, False, None),
        ("boundary_feature_id", 3, "int64", False, False, None),
        ("boundary_type", 4, "int32", False, False, None),
    ],
    "LaneNeighbor": [
        ("feature_id", 1, "int64", False, False, None),
        ("self_start_index", 2, "int32", False, False, None),
        ("self_end_index", 3, "int32", False, False, None),
        ("neighbor_start_index", 4, "int32", False, False, None),
        ("neighbor_end_index", 5, "int32", False, False, None),
        ("boundaries", 6, "BoundarySegment", True, False, None),
    ],
    "LaneCenter": [
        ("speed_limit_mph", 1, "double", False, False, None),
        ("type", 2, "int32", False, False, None),
        ("interpolating", 3, "bool", False, False, None),
        ("polyline", 8, "MapPoint", True, False, None),
        ("entry_lanes", 9, "int64", True, True, None),
        ("exit_lanes", 10, "int64", True, True, None),
        ("left_neighbors", 11, "LaneNeighbor", True, False, None),
        ("right_neighbors", 12, "LaneNeighbor", True, False, None),
        ("left_boundaries", 13, "BoundarySegment", True, False, None),
        ("right_boundaries", 14, "BoundarySegment", True, False, None),
    ],
    "RoadLine": [("type", 1, "int32", False, False, None), ("polyline", 2, "MapPoint", True, False, None)],
    "RoadEdge": [("type", 1, "int32", False, False, None), ("polyline", 2, "MapPoint", True, False, None)],
    "StopSign": [("lane", 1, "int64", True, False, None), ("position", 2, "MapPoint", False, False, None)],
    "Crosswalk": [("polygon", 1, "MapPoint", True, False, None)],
    "SpeedBump": [("polygon", 1, "MapPoint", True, False, None)],
    "Driveway": [("polygon", 1, "MapPoint", True, False, None)],
    "MapFeature": [
        ("id", 1, "int64", False, False, None),
        ("lane", 3, "LaneCenter", False, False, _ONEOF_FEATURE_DATA),
        ("road_line", 4, "RoadLine", False, False, _ONEOF_FEATURE_DATA),
        ("road_edge", 5, "RoadEdge", False, False, _ONEOF_FEATURE_DATA),
        ("stop_sign", 7, "StopSign", False, False, _ONEOF_FEATURE_DATA),
        ("crosswalk", 8, "Crosswalk", False, False, _ONEOF_FEATURE_DATA),
        ("speed_bump", 9, "SpeedBump", False, False, _ONEOF_FEATURE_DATA),
        ("driveway", 10, "Driveway", False, False, _ONEOF_FEATURE_DATA),
    ],
    "TrafficSignalLaneState": [
        ("lane", 1, "int64", False, False, None),
        ("state", 2, "int32", False, False, None),
        ("stop_point", 3, "MapPoint", False, False, None),
    ],
    "DynamicMapState": [("lane_states", 1, "TrafficSignalLaneState", True, False, None)],
    "ObjectState": [
        ("center_x", 2, "double", False, False, None),
        ("center_y", 3, "double", False, False, None),
        ("center_z", 4, "double", False, False, None),
        ("length", 5, "float", False, False, None),
        ("width", 6, "float", False, False, None),
        ("height", 7, "float", False, False, None),
        ("heading", 8, "float", False, False, None),
        ("velocity_x", 9, "float", False, False, None),
        ("velocity_y", 10, "float", False, False, None),
        ("valid", 11, "bool", False, False, None),
    ],
    "Track": [
        ("id", 1, "int32", False, False, None),
        ("object_type", 2, "int32", False, False, None),
        ("states", 3, "ObjectState", True, False, None),
    ],
    "RequiredPrediction": [
        ("track_index", 1, "int32", False, False, None),
        ("difficulty", 2, "int32", False, False, None),
    ],
    "Scenario": [
        ("scenario_id", 5, "string", False, False, None),
        ("timestamps_seconds", 1, "double", True, False, None),
        ("current_time_index", 10, "int32", False, False, None),
        ("tracks", 2, "Track", True, False, None),
        ("dynamic_map_states", 7, "DynamicMapState", True, False, None),
        ("map_features", 8, "MapFeature", True, False, None),
        ("sdc_track_index", 6, "int32", False, False, None),
        ("objects_of_interest", 4, "int32", True, False, None),
        ("tracks_to_predict", 11, "RequiredPrediction", True, False, None),
    ],
}
# Header views: a Scenario without the bulk (tracks, map geometry), for a parse about ten times faster.
# The fields they leave out are kept as unknown bytes, unparsed.
_MESSAGES["MapFeatureHeader"] = [
    ("id", 1, "int64", False, False, None),
    ("stop_sign", 7, "StopSign", False, False, None),
]
_MESSAGES["ScenarioHeader"] = [
    (name, number, "MapFeatureHeader" if name == "map_features" else kind, repeated, packed, oneof)
    for name, number, kind, repeated, packed, oneof in _MESSAGES["Scenario"]
    if name != "tracks"
]
_ONEOFS = {"MapFeature": ["feature_data"]}


def _field_proto(spec: _FieldSpec) -> descriptor_pb2.FieldDescriptorProto:
    name, number, type_name, repeated, packed, oneof = spec
    field = _F(name=name, number=number, label=_REPEATED if repeated else _OPTIONAL)
    if type_name in _SCALAR_TYPES:
        field.type = _SCALAR_TYPES[type_name]
    else:
        field.type = _F.TYPE_MESSAGE
        field.type_name = f".{PACKAGE}.{type_name}"
    if packed:
        field.options.packed = True
    if oneof is not None:
        field.oneof_index = oneof
    return field


def build_file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    """The FileDescriptorProto (proto2) holding every message this module declares."""
    file_proto = descriptor_pb2.FileDescriptorProto(name=FILE_NAME, package=PACKAGE, syntax="proto2")
    for message_name, fields in _MESSAGES.items():
        message = file_proto.message_type.add(name=message_name)
        message.field.extend(_field_proto(spec) for spec in fields)
        for oneof_name in _ONEOFS.get(message_name, []):
            message.oneof_decl.add(name=oneof_name)
    return file_proto


def _build_classes() -> dict[str, type[Message]]:
    pool = descriptor_pool.DescriptorPool()
    pool.Add(build_file_descriptor())
    return {
        name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{PACKAGE}.{name}")) for name in _MESSAGES
    }


CLASSES: dict[str, type[Message]] = _build_classes()
Scenario: Any = CLASSES["Scenario"]
Track: Any = CLASSES["Track"]
ObjectState: Any = CLASSES["ObjectState"]
RequiredPrediction: Any = CLASSES["RequiredPrediction"]
MapFeature: Any = CLASSES["MapFeature"]
MapPoint: Any = CLASSES["MapPoint"]
LaneCenter: Any = CLASSES["LaneCenter"]
RoadLine: Any = CLASSES["RoadLine"]
RoadEdge: Any = CLASSES["RoadEdge"]
Crosswalk: Any = CLASSES["Crosswalk"]
StopSign: Any = CLASSES["StopSign"]
SpeedBump: Any = CLASSES["SpeedBump"]
Driveway: Any = CLASSES["Driveway"]
DynamicMapState: Any = CLASSES["DynamicMapState"]
TrafficSignalLaneState: Any = CLASSES["TrafficSignalLaneState"]
ScenarioHeader: Any = CLASSES["ScenarioHeader"]

__all__ = [
    "CLASSES",
    "Crosswalk",
    "DecodeError",
    "Driveway",
    "DynamicMapState",
    "LaneCenter",
    "MapFeature",
    "MapPoint",
    "ObjectState",
    "RequiredPrediction",
    "RoadEdge",
    "RoadLine",
    "Scenario",
    "ScenarioHeader",
    "SpeedBump",
    "StopSign",
    "Track",
    "TrafficSignalLaneState",
    "build_file_descriptor",
    "decode_scenario",
    "decode_scenario_header",
    "encode_scenario",
]


def decode_scenario(data: bytes) -> Any:
    """Parse one serialised `Scenario` (a TFRecord payload); raises DecodeError when it is not one.

    Fields this module does not declare are kept as unknown fields (and written back by
    `encode_scenario`).
    """
    scenario = Scenario()
    scenario.ParseFromString(data)
    return scenario


def encode_scenario(scenario: Any) -> bytes:
    """Serialise a `Scenario` message (deterministic field order) to the bytes of one TFRecord payload."""
    return bytes(scenario.SerializeToString(deterministic=True))


def decode_scenario_header(data: bytes) -> Any:
    """Parse a serialised `Scenario` as a `ScenarioHeader`: every field except `tracks`, and of each map
    feature only `id` and `stop_sign`. The rest is kept as unknown bytes (not checked); raises DecodeError.
    """
    header = ScenarioHeader()
    header.ParseFromString(data)
    return header
