"""Argoverse 2 map archive (`log_map_archive_*.json`) -> MapPolylines, lane graph and warnings.

Layout of the JSON (av2-api): `lane_segments` {id: {id, is_intersection, lane_type, left_lane_boundary,
right_lane_boundary, [centerline], successors, predecessors, left_neighbor_id, right_neighbor_id,
left_lane_mark_type, right_lane_mark_type}}, `pedestrian_crossings` {id: {id, edge1, edge2}} and
`drivable_areas` {id: {id, area_boundary}}; every point is {"x", "y", "z"} in metres, city frame.

Each lane segment becomes three polylines, in this order: its LANE_CENTERLINE, then its
LANE_BOUNDARY_LEFT and LANE_BOUNDARY_RIGHT, whose `parent` is the centerline's index. Boundaries copy
the lane's `is_intersection` and `lane_type`. Pedestrian crossings follow as closed CROSSWALK polygons.
Argoverse 2 has no turn direction or traffic-control flag: those are NONE / False everywhere.
Drivable areas have no PolylineKind; they are kept in `extra["drivable_areas"]` (CSR dict).

Centerlines: the archive's explicit `centerline` is used when it has two or more points (the sample
archives carry one; it equals the boundary midpoint line to within a centimetre). Otherwise the
centerline is computed as av2-api's `ArgoverseStaticMap.get_lane_segment_centerline` does: both
boundaries are resampled by arc length to `CENTERLINE_POINTS` (10, av2-api's
NUM_CENTERLINE_INTERP_PTS) evenly spaced points and averaged pairwise.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.raw.scenario import MapPolylines, PolylineKind, TurnDirection

CENTERLINE_POINTS = 10
LANE_TYPE_CODES = {"VEHICLE": 1, "BIKE": 2, "BUS": 3}  # anything else: 0 (unknown)

Warning_ = tuple[str, str]


@dataclass
class Av2Map:
    """What one map archive yields.

    polylines: the map (see module docstring for the order); lane_graph: per kept lane, lists keyed
    `lane_ids`, `centerline_index` (int), `successors` / `predecessors` (lists of lane id str),
    `left_neighbor` / `right_neighbor` (lane id str or None), `left_mark_type` / `right_mark_type`;
    drivable_areas: {"ids": (D,) str, "offsets": (D + 1,) int64, "points_m": (N, 2) float64};
    warnings: (kind, sentence) tuples for dropped features.
    """

    polylines: MapPolylines
    lane_graph: dict[str, list[Any]]
    drivable_areas: dict[str, np.ndarray]
    warnings: list[Warning_] = field(default_factory=list)


@dataclass
class _Builder:
    """Accumulates polylines before one concatenation."""

    ids: list[str] = field(default_factory=list)
    kinds: list[int] = field(default_factory=list)
    points: list[np.ndarray] = field(default_factory=list)
    is_intersection: list[bool] = field(default_factory=list)
    lane_type: list[int] = field(default_factory=list)
    parent: list[int] = field(default_factory=list)

    def add(self, fid: str, kind: PolylineKind, pts: np.ndarray, inter: bool, ltype: int, parent: int) -> int:
        """Append one polyline ((n, 2) float64 metres); returns its index."""
        self.ids.append(fid)
        self.kinds.append(int(kind))
        self.points.append(pts)
        self.is_intersection.append(inter)
        self.lane_type.append(ltype)
        self.parent.append(parent)
        return len(self.ids) - 1

    def build(self) -> MapPolylines:
        """The accumulated polylines as one CSR MapPolylines."""
        count = len(self.ids)
        offsets = np.zeros(count + 1, dtype=np.int64)
        np.cumsum([len(p) for p in self.points], out=offsets[1:])
        points = np.concatenate(self.points) if self.points else np.zeros((0, 2), dtype=np.float64)
        return MapPolylines(
            ids=np.array(self.ids, dtype=object),
            kinds=np.array(self.kinds, dtype=np.int8),
            offsets=offsets,
            points_m=points.astype(np.float64, copy=False),
            turn_direction=np.full(count, int(TurnDirection.NONE), dtype=np.int8),
            is_intersection=np.array(self.is_intersection, dtype=bool),
            has_traffic_control=np.zeros(count, dtype=bool),
            lane_type=np.array(self.lane_type, dtype=np.int8),
            parent=np.array(self.parent, dtype=np.int32),
        )


def find_map_file(scenario_path: Path, scenario_id: str | None = None) -> Path:
    """The single `log_map_archive_*.json` beside `scenario_path`; InputError("missing_map") otherwise."""
    found = sorted(scenario_path.parent.glob("log_map_archive_*.json"))
    if not found:
        raise InputError(
            "missing_map",
            f"No map archive (log_map_archive_*.json) was found beside {scenario_path.name} in {scenario_path.parent}.",
            scenario_id=scenario_id,
        )
    if len(found) > 1:
        names = ", ".join(p.name for p in found)
        raise InputError(
            "missing_map",
            f"Expected exactly one map archive beside {scenario_path.name}, found {len(found)}: {names}.",
            scenario_id=scenario_id,
        )
    return found[0]


def read_av2_map(path: Path, scenario_id: str | None = None) -> Av2Map:
    """Parse one map archive into polylines ((n, 2) float64 metres, city frame) and the lane graph."""
    data = _load_json(path, scenario_id)
    builder = _Builder()
    graph: dict[str, list[Any]] = {key: [] for key in _GRAPH_KEYS}
    warnings: list[Warning_] = []
    for key, segment in _section(data, "lane_segments", path, scenario_id).items():
        problem = _add_lane(builder, graph, str(key), segment)
        if problem is not None:
            warnings.append(("bad_lane", f"Lane segment {key} in {path.name} was dropped: {problem}."))
    for key, crossing in _section(data, "pedestrian_crossings", path, scenario_id).items():
        problem = _add_crosswalk(builder, str(key), crossing)
        if problem is not None:
            warnings.append(("bad_crosswalk", f"Crossing {key} in {path.name} was dropped: {problem}."))
    areas = _drivable_areas(_section(data, "drivable_areas", path, scenario_id), path, warnings)
    return Av2Map(builder.build(), graph, areas, warnings)


_GRAPH_KEYS = (
    "lane_ids",
    "centerline_index",
    "successors",
    "predecessors",
    "left_neighbor",
    "right_neighbor",
    "left_mark_type",
    "right_mark_type",
)


def _load_json(path: Path, scenario_id: str | None) -> dict[str, Any]:
    """The decoded archive (a JSON object); InputError("undecodable") when it does not parse."""
    try:
        with open(path, "rb") as handle:
            data = json.load(handle)
    except (json.JSONDecodeError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        reason = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)
        raise InputError(
            "undecodable", f"The map archive {path.name} is not valid JSON: {reason}.", scenario_id=scenario_id
        ) from exc
    except IsADirectoryError as exc:
        raise InputError(
            "missing_map", f"The map archive {path} is a directory, not a JSON file.", scenario_id=scenario_id
        ) from exc
    if not isinstance(data, dict):
        raise InputError(
            "undecodable",
            f"The map archive {path.name} holds a JSON {type(data).__name__}, not an object.",
            scenario_id=scenario_id,
        )
    return data


def _section(data: dict[str, Any], name: str, path: Path, scenario_id: str | None) -> dict[str, Any]:
    """`data[name]` as a dict ({} when absent); `lane_segments` must be present."""
    section = data.get(name)
    if section is None and name != "lane_segments":
        return {}
    if not isinstance(section, dict):
        raise InputError(
            "undecodable",
            f"The map archive {path.name} has no '{name}' object (found {type(section).__name__}).",
            scenario_id=scenario_id,
        )
    return section


def points_xy(points: Any) -> np.ndarray:
    """[{"x", "y", ...}, ...] -> (n, 2) float64 metres; ValueError when a point is malformed or not finite."""
    try:
        xy = np.array([(p["x"], p["y"]) for p in points], dtype=np.float64).reshape(-1, 2)
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"malformed point ({exc})") from exc
    if not np.isfinite(xy).all():
        raise ValueError("non-finite coordinate")
    return xy


def _boundary(segment: dict[str, Any], key: str) -> np.ndarray:
    """One lane boundary, (n, 2) float64 metres with n >= 2; ValueError otherwise."""
    if not isinstance(segment, dict) or key not in segment:
        raise ValueError(f"it has no {key}")
    xy = points_xy(segment[key])
    if len(xy) < 2:
        raise ValueError(f"its {key} has {len(xy)} point(s), at least 2 are needed")
    return xy


def _add_lane(builder: _Builder, graph: dict[str, list[Any]], key: str, segment: Any) -> str | None:
    """Add one lane's centerline and boundaries; returns why it was dropped, or None."""
    try:
        left = _boundary(segment, "left_lane_boundary")
        right = _boundary(segment, "right_lane_boundary")
        center = _centerline(segment, left, right)
        links = (_ids(segment.get("successors"), "successors"), _ids(segment.get("predecessors"), "predecessors"))
    except ValueError as exc:
        return str(exc)
    lane_id = str(segment.get("id", key))
    inter = bool(segment.get("is_intersection", False))
    ltype = LANE_TYPE_CODES.get(str(segment.get("lane_type", "")).upper(), 0)
    index = builder.add(lane_id, PolylineKind.LANE_CENTERLINE, center, inter, ltype, -1)
    builder.add(lane_id, PolylineKind.LANE_BOUNDARY_LEFT, left, inter, ltype, index)
    builder.add(lane_id, PolylineKind.LANE_BOUNDARY_RIGHT, right, inter, ltype, index)
    _add_graph(graph, segment, lane_id, index, links)
    return None


def _ids(values: Any, key: str) -> list[str]:
    """A list of lane ids as str ([] for None); ValueError (the lane is dropped) for anything but a list."""
    if values is not None and not isinstance(values, list):
        raise ValueError(f"its {key} must be a list of lane ids, not {values!r}")
    return [str(v) for v in (values or [])]


def _optional_id(value: Any) -> str | None:
    """A lane id as str, or None."""
    return None if value is None else str(value)


def _add_graph(
    graph: dict[str, list[Any]], segment: dict[str, Any], lane_id: str, index: int, links: tuple[list[str], list[str]]
) -> None:
    """Record the lane's connectivity (links: successor and predecessor ids) and marking types."""
    graph["lane_ids"].append(lane_id)
    graph["centerline_index"].append(index)
    graph["successors"].append(links[0])
    graph["predecessors"].append(links[1])
    graph["left_neighbor"].append(_optional_id(segment.get("left_neighbor_id")))
    graph["right_neighbor"].append(_optional_id(segment.get("right_neighbor_id")))
    graph["left_mark_type"].append(segment.get("left_lane_mark_type"))
    graph["right_mark_type"].append(segment.get("right_lane_mark_type"))


def _centerline(segment: dict[str, Any], left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The explicit centerline when it has >= 2 points, else the boundary midpoint line; (n, 2) metres."""
    explicit = segment.get("centerline")
    if explicit:
        xy = points_xy(explicit)
        if len(xy) >= 2:
            return xy
    return midpoint_line(left, right, CENTERLINE_POINTS)


def resample_by_arc_length(points: np.ndarray, num_points: int) -> np.ndarray:
    """(n, 2) polyline -> (num_points, 2) points evenly spaced along its arc length (ends kept)."""
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    if arc[-1] <= 0.0:
        return np.repeat(points[:1], num_points, axis=0)
    targets = np.linspace(0.0, arc[-1], num_points)
    return np.stack([np.interp(targets, arc, points[:, 0]), np.interp(targets, arc, points[:, 1])], axis=1)


def midpoint_line(left: np.ndarray, right: np.ndarray, num_points: int = CENTERLINE_POINTS) -> np.ndarray:
    """av2-api's compute_midpoint_line: mean of both (n, 2) boundaries resampled to (num_points, 2)."""
    return 0.5 * (resample_by_arc_length(left, num_points) + resample_by_arc_length(right, num_points))


def _add_crosswalk(builder: _Builder, key: str, crossing: Any) -> str | None:
    """Add a crossing as the closed ring edge1 + reversed(edge2) + edge1[0]; returns why dropped, or None."""
    try:
        edge1 = _boundary(crossing, "edge1")
        edge2 = _boundary(crossing, "edge2")
    except ValueError as exc:
        return str(exc)
    ring = np.concatenate([edge1, edge2[::-1], edge1[:1]])
    builder.add(str(crossing.get("id", key)), PolylineKind.CROSSWALK, ring, False, 0, -1)
    return None


def _drivable_areas(section: dict[str, Any], path: Path, warnings: list[Warning_]) -> dict[str, np.ndarray]:
    """Drivable-area boundaries in CSR: ids (D,) str, offsets (D + 1,) int64, points_m (N, 2) float64."""
    ids: list[str] = []
    rings: list[np.ndarray] = []
    for key, area in section.items():
        try:
            ring = _boundary(area, "area_boundary")
        except ValueError as exc:
            warnings.append(("bad_area", f"Drivable area {key} in {path.name} was dropped: {exc}."))
            continue
        ids.append(str(key))
        rings.append(ring)
    offsets = np.zeros(len(rings) + 1, dtype=np.int64)
    np.cumsum([len(r) for r in rings], out=offsets[1:])
    points = np.concatenate(rings) if rings else np.zeros((0, 2), dtype=np.float64)
    return {"ids": np.array(ids, dtype=object), "offsets": offsets, "points_m": points}
