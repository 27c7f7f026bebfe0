"""The in-memory scenario every reader produces: arrays, not per-timestep objects.

All coordinates are in the dataset's world frame, metres. Ragged polylines use a CSR layout:
`points_m[offsets[i]:offsets[i + 1]]` is polyline `i`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np


class AgentType(IntEnum):
    """Agent categories shared across datasets."""

    UNKNOWN = 0
    VEHICLE = 1
    PEDESTRIAN = 2
    CYCLIST = 3
    OTHER = 4
    AV = 5  # the recording vehicle (ego), where the dataset marks it


class PolylineKind(IntEnum):
    """What a map polyline is."""

    LANE_CENTERLINE = 0
    LANE_BOUNDARY_LEFT = 1
    LANE_BOUNDARY_RIGHT = 2
    ROAD_LINE = 3
    ROAD_EDGE = 4
    CROSSWALK = 5


class TurnDirection(IntEnum):
    """Argoverse turn direction of a lane."""

    NONE = 0
    LEFT = 1
    RIGHT = 2


@dataclass(frozen=True)
class Tracks:
    """Agent tracks on a common time grid.

    track_ids: (A,) str; object_types: (A,) int8 AgentType; positions_m: (A, T, 2) float64 world;
    valid: (A, T) bool; headings_rad: (A, T) float64 world yaw from +x (NaN where the dataset has none);
    velocities_mps: (A, T, 2) float64 (NaN where unknown); timestamps_s: (T,) float64.
    """

    track_ids: np.ndarray
    object_types: np.ndarray
    positions_m: np.ndarray
    valid: np.ndarray
    headings_rad: np.ndarray
    velocities_mps: np.ndarray
    timestamps_s: np.ndarray

    @property
    def num_tracks(self) -> int:
        """Number of tracks A."""
        return int(self.positions_m.shape[0])

    @property
    def num_steps(self) -> int:
        """Number of time steps T."""
        return int(self.positions_m.shape[1])


@dataclass(frozen=True)
class MapPolylines:
    """Map polylines (lane centerlines, boundaries, road lines, ...) in CSR layout.

    ids: (P,) str, the dataset's feature id; kinds: (P,) int8 PolylineKind; offsets: (P + 1,) int64;
    points_m: (offsets[-1], 2) float64 world; turn_direction: (P,) int8 TurnDirection;
    is_intersection: (P,) bool; has_traffic_control: (P,) bool; lane_type: (P,) int8 (dataset code, 0 unknown);
    parent: (P,) int32, for a boundary the index of its lane centerline, else -1.
    """

    ids: np.ndarray
    kinds: np.ndarray
    offsets: np.ndarray
    points_m: np.ndarray
    turn_direction: np.ndarray
    is_intersection: np.ndarray
    has_traffic_control: np.ndarray
    lane_type: np.ndarray
    parent: np.ndarray

    @property
    def num_polylines(self) -> int:
        """Number of polylines P."""
        return int(self.ids.shape[0])

    def polyline(self, index: int) -> np.ndarray:
        """(n, 2) points of polyline `index`."""
        return self.points_m[self.offsets[index] : self.offsets[index + 1]]

    def subset(self, indices: np.ndarray) -> MapPolylines:
        """The polylines at `indices`, in that order (parents remapped, -1 where the parent is dropped)."""
        indices = np.asarray(indices, dtype=np.int64)
        lengths = np.diff(self.offsets)[indices]
        offsets = np.zeros(len(indices) + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        if len(indices):
            point_index = np.concatenate([np.arange(self.offsets[i], self.offsets[i + 1]) for i in indices])
        else:
            point_index = np.zeros(0, dtype=np.int64)
        remap = np.full(self.num_polylines, -1, dtype=np.int32)
        remap[indices] = np.arange(len(indices), dtype=np.int32)
        old_parent = self.parent[indices]
        parent = np.where(old_parent >= 0, remap[np.maximum(old_parent, 0)], -1).astype(np.int32)
        return MapPolylines(
            ids=self.ids[indices],
            kinds=self.kinds[indices],
            offsets=offsets,
            points_m=self.points_m[point_index],
            turn_direction=self.turn_direction[indices],
            is_intersection=self.is_intersection[indices],
            has_traffic_control=self.has_traffic_control[indices],
            lane_type=self.lane_type[indices],
            parent=parent,
        )


def empty_map() -> MapPolylines:
    """A map with no polylines."""
    return MapPolylines(
        ids=np.zeros(0, dtype=object),
        kinds=np.zeros(0, dtype=np.int8),
        offsets=np.zeros(1, dtype=np.int64),
        points_m=np.zeros((0, 2), dtype=np.float64),
        turn_direction=np.zeros(0, dtype=np.int8),
        is_intersection=np.zeros(0, dtype=bool),
        has_traffic_control=np.zeros(0, dtype=bool),
        lane_type=np.zeros(0, dtype=np.int8),
        parent=np.zeros(0, dtype=np.int32),
    )


@dataclass(frozen=True)
class Scenario:
    """One scenario as read from disk, before normalisation.

    target_indices: (S,) int64 rows of `tracks` to predict (one sample each);
    num_observed_steps: steps 0 .. num_observed_steps - 1 are the history (the last one is "now");
    map_polylines: the map of the scenario (a whole-city reader passes the shared city map and its cached
    `map_index`; vectorisation selects each sample's window); extra["warnings"]: list of (kind, sentence)
    for parts of the input that were dropped (a lane with one point, say) while the rest was kept.
    """

    scenario_id: str
    dataset: str
    city: str
    tracks: Tracks
    map_polylines: MapPolylines
    target_indices: np.ndarray
    num_observed_steps: int
    source_path: str
    extra: dict[str, object] = field(default_factory=dict)
    map_index: object | None = None  # a prebuilt raw.map_index.MapIndex over map_polylines (whole-city maps)
