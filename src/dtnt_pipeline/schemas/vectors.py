"""Schema of `WORK_DIR/vectors/`: one row per prediction sample, polylines as flat vector lists.

Frame: every coordinate below is in the sample's normalised frame unless its name says `world`:
``normalised = R(theta_rad) @ (world - origin)`` with ``R(t) = [[cos t, -sin t], [sin t, cos t]]``; the origin
is the target's last observed position and the target's heading points along +y.

Polylines are stored VectorNet style. For a sample with A agent polylines, V_a agent vectors,
M map polylines and V_m map vectors:

- ``agent_vectors``: (V_a, 6) float32, components AGENT_VECTOR_FIELDS; ``agent_vector_polyline``: (V_a,) int32
  index of the agent polyline each vector belongs to (sorted, contiguous). Polyline 0 is always the target.
- per agent polyline (A,): ``agent_track_id``, ``agent_type`` (AgentType), ``agent_is_target``.
- ``map_vectors``: (V_m, 5) float32, components MAP_VECTOR_FIELDS; ``map_vector_polyline``: (V_m,) int32.
- per map polyline (M,): ``map_polyline_id``, ``map_polyline_kind`` (PolylineKind), ``map_turn_direction``,
  ``map_is_intersection``, ``map_has_traffic_control``, ``map_lane_type``, ``map_parent_polyline``
  (boundary -> index of its centerline polyline, else -1).

Enum columns hold int8 codes; their names are in the shards' schema metadata `dtnt.enums` (vectors/enums.py,
added by vectors/run.py: this leaf module imports nothing of the project).

A lane centerline's points are the ``(x0, y0)`` of its vectors followed by the ``(x1, y1)`` of its last vector.
"""

from __future__ import annotations

import pyarrow as pa

from dtnt_pipeline.schemas.columns import column, described_schema

SCHEMA_VERSION = 1
STAGE = "vectors"

# Identity and frame
SAMPLE_ID = "sample_id"  # "<dataset>/<scenario_id>/<target_track_id>", unique
SCENARIO_ID = "scenario_id"
DATASET = "dataset"  # "argoverse1" | "argoverse2" | "waymo" (synthetic data uses the format's name)
CITY = "city"
TARGET_TRACK_ID = "target_track_id"
SOURCE_PATH = "source_path"
ORIGIN_X_M = "origin_x_m"  # world
ORIGIN_Y_M = "origin_y_m"  # world
THETA_RAD = "theta_rad"
DT_S = "dt_s"  # nominal step between timestamps
NUM_OBSERVED_STEPS = "num_observed_steps"
TARGET_TYPE = "target_type"  # AgentType
TARGET_SPEED_MPS = "target_speed_mps"  # at the last observed step
# Target trajectory, normalised frame; NaN where the step is invalid.
TARGET_HISTORY = "target_history"  # (num_observed_steps, 2) float64
TARGET_FUTURE = "target_future"  # (T_future, 2) float64; empty when the input has no future
TARGET_FUTURE_VALID = "target_future_valid"  # (T_future,) bool
TARGET_FUTURE_HEADING_RAD = "target_future_heading_rad"  # (T_future,) float64 normalised yaw from +x, NaN unknown
TIMESTAMPS_S = "timestamps_s"  # (num_observed_steps + T_future,) relative to the last observed step
TARGET_FUTURE_SPEED_MPS = "target_future_speed_mps"  # (T_future,) float64 |velocity|, NaN unknown (Waymo mAP)

# Agents
AGENT_VECTORS = "agent_vectors"
AGENT_VECTOR_FIELDS = ("x0_m", "y0_m", "x1_m", "y1_m", "t0_s", "t1_s")  # t relative to the last observed step
AGENT_VECTOR_POLYLINE = "agent_vector_polyline"
AGENT_TRACK_ID = "agent_track_id"
AGENT_TYPE = "agent_type"
AGENT_IS_TARGET = "agent_is_target"

# Map
MAP_VECTORS = "map_vectors"
MAP_VECTOR_FIELDS = ("x0_m", "y0_m", "x1_m", "y1_m", "index_in_polyline")
MAP_VECTOR_POLYLINE = "map_vector_polyline"
MAP_POLYLINE_ID = "map_polyline_id"
MAP_POLYLINE_KIND = "map_polyline_kind"
MAP_TURN_DIRECTION = "map_turn_direction"
MAP_IS_INTERSECTION = "map_is_intersection"
MAP_HAS_TRAFFIC_CONTROL = "map_has_traffic_control"
MAP_LANE_TYPE = "map_lane_type"
MAP_PARENT_POLYLINE = "map_parent_polyline"

_POINT = pa.list_(pa.float64(), 2)

_XY = ("x", "y")
_NONE = {"unit": "none", "frame": "none"}
_COUNT = {"unit": "1", "frame": "none"}
ARROW_SCHEMA = described_schema(
    [
        column(SAMPLE_ID, pa.string(), **_NONE, description="<dataset>/<scenario_id>/<target_track_id>, unique"),
        column(SCENARIO_ID, pa.string(), **_NONE, description="the dataset's scenario id"),
        column(DATASET, pa.string(), **_NONE, description="argoverse1, argoverse2 or waymo"),
        column(CITY, pa.string(), **_NONE, description="the map's city name (Argoverse), else empty"),
        column(TARGET_TRACK_ID, pa.string(), **_NONE, description="the prediction target's track id"),
        column(SOURCE_PATH, pa.string(), **_NONE, description="the raw file the sample came from"),
        column(ORIGIN_X_M, pa.float64(), unit="m", frame="world",
               description="x of the normalised frame's origin: the target's last observed position"),
        column(ORIGIN_Y_M, pa.float64(), unit="m", frame="world", description="y of that origin"),
        column(THETA_RAD, pa.float64(), unit="rad", frame="world",
               description="rotation of the normalised frame: normalised = R(theta_rad) @ (world - origin)"),
        column(DT_S, pa.float64(), unit="s", frame="none", description="nominal step between timestamps"),
        column(NUM_OBSERVED_STEPS, pa.int32(), **_COUNT, description="observed steps, the last one being now"),
        column(TARGET_TYPE, pa.int8(), **_NONE, description="the target's AgentType code (names: dtnt.enums)"),
        column(TARGET_SPEED_MPS, pa.float64(), unit="m/s", frame="none",
               description="the target's speed at the last observed step"),
        column(TARGET_HISTORY, pa.list_(_POINT), unit="m", frame="normalised", components=_XY,
               description="(num_observed_steps, 2) the target's past; NaN where a step is invalid"),
        column(TARGET_FUTURE, pa.list_(_POINT), unit="m", frame="normalised", components=_XY,
               description="(T_future, 2) the target's future; empty when the input has none"),
        column(TARGET_FUTURE_VALID, pa.list_(pa.bool_()), **_NONE, description="(T_future,) valid future steps"),
        column(TARGET_FUTURE_HEADING_RAD, pa.list_(pa.float64()), unit="rad", frame="normalised",
               description="(T_future,) the target's yaw from +x; NaN unknown"),
        column(TIMESTAMPS_S, pa.list_(pa.float64()), unit="s", frame="none",
               description="(num_observed_steps + T_future,) times relative to the last observed step"),
        column(AGENT_VECTORS, pa.list_(pa.list_(pa.float32(), len(AGENT_VECTOR_FIELDS))), unit="m,m,m,m,s,s",
               frame="normalised", components=AGENT_VECTOR_FIELDS,
               description="(V_a, 6) agent vectors: start and end point, their times relative to now"),
        column(AGENT_VECTOR_POLYLINE, pa.list_(pa.int32()), **_COUNT,
               description="(V_a,) agent polyline of each vector (sorted; polyline 0 is the target)"),
        column(AGENT_TRACK_ID, pa.list_(pa.string()), **_NONE, description="(A,) track id per agent polyline"),
        column(AGENT_TYPE, pa.list_(pa.int8()), **_NONE, description="(A,) AgentType code (names: dtnt.enums)"),
        column(AGENT_IS_TARGET, pa.list_(pa.bool_()), **_NONE, description="(A,) whether the polyline is the target"),
        column(MAP_VECTORS, pa.list_(pa.list_(pa.float32(), len(MAP_VECTOR_FIELDS))), unit="m,m,m,m,1",
               frame="normalised", components=MAP_VECTOR_FIELDS,
               description="(V_m, 5) map vectors: start and end point, index of the vector in its polyline"),
        column(MAP_VECTOR_POLYLINE, pa.list_(pa.int32()), **_COUNT, description="(V_m,) map polyline of each vector"),
        column(MAP_POLYLINE_ID, pa.list_(pa.string()), **_NONE, description="(M,) the map's id per polyline"),
        column(MAP_POLYLINE_KIND, pa.list_(pa.int8()), **_NONE, description="(M,) PolylineKind code (dtnt.enums)"),
        column(MAP_TURN_DIRECTION, pa.list_(pa.int8()), **_NONE, description="(M,) TurnDirection code (dtnt.enums)"),
        column(MAP_IS_INTERSECTION, pa.list_(pa.bool_()), **_NONE, description="(M,) lane inside an intersection"),
        column(MAP_HAS_TRAFFIC_CONTROL, pa.list_(pa.bool_()), **_NONE, description="(M,) lane under traffic control"),
        column(MAP_LANE_TYPE, pa.list_(pa.int8()), **_NONE, description="(M,) the dataset's lane type (dtnt.enums)"),
        column(MAP_PARENT_POLYLINE, pa.list_(pa.int32()), **_COUNT,
               description="(M,) a boundary's centerline polyline index, else -1"),
        column(TARGET_FUTURE_SPEED_MPS, pa.list_(pa.float64()), unit="m/s", frame="none",
               description="(T_future,) the target's |velocity|; NaN unknown"),
    ]
)  # fmt: skip
