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

ARROW_SCHEMA = pa.schema(
    [
        (SAMPLE_ID, pa.string()),
        (SCENARIO_ID, pa.string()),
        (DATASET, pa.string()),
        (CITY, pa.string()),
        (TARGET_TRACK_ID, pa.string()),
        (SOURCE_PATH, pa.string()),
        (ORIGIN_X_M, pa.float64()),
        (ORIGIN_Y_M, pa.float64()),
        (THETA_RAD, pa.float64()),
        (DT_S, pa.float64()),
        (NUM_OBSERVED_STEPS, pa.int32()),
        (TARGET_TYPE, pa.int8()),
        (TARGET_SPEED_MPS, pa.float64()),
        (TARGET_HISTORY, pa.list_(_POINT)),
        (TARGET_FUTURE, pa.list_(_POINT)),
        (TARGET_FUTURE_VALID, pa.list_(pa.bool_())),
        (TARGET_FUTURE_HEADING_RAD, pa.list_(pa.float64())),
        (TIMESTAMPS_S, pa.list_(pa.float64())),
        (AGENT_VECTORS, pa.list_(pa.list_(pa.float32(), len(AGENT_VECTOR_FIELDS)))),
        (AGENT_VECTOR_POLYLINE, pa.list_(pa.int32())),
        (AGENT_TRACK_ID, pa.list_(pa.string())),
        (AGENT_TYPE, pa.list_(pa.int8())),
        (AGENT_IS_TARGET, pa.list_(pa.bool_())),
        (MAP_VECTORS, pa.list_(pa.list_(pa.float32(), len(MAP_VECTOR_FIELDS)))),
        (MAP_VECTOR_POLYLINE, pa.list_(pa.int32())),
        (MAP_POLYLINE_ID, pa.list_(pa.string())),
        (MAP_POLYLINE_KIND, pa.list_(pa.int8())),
        (MAP_TURN_DIRECTION, pa.list_(pa.int8())),
        (MAP_IS_INTERSECTION, pa.list_(pa.bool_())),
        (MAP_HAS_TRAFFIC_CONTROL, pa.list_(pa.bool_())),
        (MAP_LANE_TYPE, pa.list_(pa.int8())),
        (MAP_PARENT_POLYLINE, pa.list_(pa.int32())),
        (TARGET_FUTURE_SPEED_MPS, pa.list_(pa.float64())),
    ]
)
