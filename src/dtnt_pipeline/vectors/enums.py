"""The code -> name tables of the vectors table's enum columns, stored in the Parquet schema metadata.

A reader with no project code finds them under the key `dtnt.enums` of any vectors shard::

    json.loads(pyarrow.parquet.read_schema(path).metadata[b"dtnt.enums"])["agent_type"]["1"]  # "VEHICLE"

`map_lane_type` holds each dataset's own lane-type codes, so its table is keyed by dataset first.
"""

from __future__ import annotations

import json
from enum import IntEnum
from typing import Any

from dtnt_pipeline.raw.scenario import AgentType, PolylineKind, TurnDirection

ENUMS_KEY = b"dtnt.enums"

# Argoverse 2 `lane_type` (raw/argoverse2_map.py LANE_TYPE_CODES) and Waymo `LaneCenter.type` (map.proto).
LANE_TYPES = {
    "argoverse1": {"0": "UNKNOWN"},
    "argoverse2": {"0": "UNKNOWN", "1": "VEHICLE", "2": "BIKE", "3": "BUS"},
    "waymo": {"0": "TYPE_UNDEFINED", "1": "TYPE_FREEWAY", "2": "TYPE_SURFACE_STREET", "3": "TYPE_BIKE_LANE"},
}


def _table(enum: type[IntEnum]) -> dict[str, str]:
    return {str(int(member)): member.name for member in enum}


def enum_tables() -> dict[str, Any]:
    """Column name -> {code (as a string): name}; `map_lane_type` -> dataset -> {code: name}."""
    agent = _table(AgentType)
    return {
        "target_type": agent,
        "agent_type": agent,
        "map_polyline_kind": _table(PolylineKind),
        "map_turn_direction": _table(TurnDirection),
        "map_lane_type": dict(LANE_TYPES),
    }


def enum_metadata() -> dict[bytes, bytes]:
    """The schema metadata entry holding `enum_tables()` as JSON."""
    return {ENUMS_KEY: json.dumps(enum_tables(), sort_keys=True).encode()}
