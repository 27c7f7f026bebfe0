"""Argoverse 1 city vector maps (`pruned_argoverse_<CITY>_<number>_vector_map.xml`).

The XML holds `<node id x y>` points and `<way lane_id>` lanes with tags (has_traffic_control,
turn_direction, is_intersection, l_neighbor_id, r_neighbor_id, predecessor, successor) and `<nd ref>` lists.
A parsed city is cached per process (one parse per worker, never per scenario).
"""

from __future__ import annotations

import functools
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat

import numpy as np

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.raw.map_index import MapIndex
from dtnt_pipeline.raw.scenario import MapPolylines, PolylineKind, TurnDirection
from dtnt_pipeline.raw.validate import clean_map_bounds

MAP_FILE_PATTERN = re.compile(r"^pruned_argoverse_(?P<city>.+)_(?P<number>\d+)_vector_map\.xml$")
_TURN = {"NONE": TurnDirection.NONE, "LEFT": TurnDirection.LEFT, "RIGHT": TurnDirection.RIGHT}


@dataclass(frozen=True)
class CityMap:
    """One parsed city: its lanes, their spatial index, the lane graph and the warnings met while parsing."""

    city: str
    path: str
    polylines: MapPolylines
    index: MapIndex
    successors: dict[str, tuple[str, ...]] = field(default_factory=dict)
    predecessors: dict[str, tuple[str, ...]] = field(default_factory=dict)
    warnings: tuple[tuple[str, str], ...] = ()
    clean_bounds: tuple[np.ndarray, np.ndarray] | None = None  # raw.validate.clean_map_bounds of the polylines


def find_city_maps(map_dir: Path) -> dict[str, str]:
    """City name -> map file path for every `pruned_argoverse_<CITY>_<n>_vector_map.xml` in `map_dir`."""
    maps: dict[str, str] = {}
    for path in sorted(Path(map_dir).glob("pruned_argoverse_*_vector_map.xml")):
        match = MAP_FILE_PATTERN.match(path.name)
        if match:
            maps.setdefault(match.group("city"), str(path))
    return maps


def load_city_map(path: str) -> CityMap:
    """The parsed city map at `path`, cached per process by (path, size, mtime)."""
    stat = os.stat(path)
    return _load_city_map_cached(path, stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=4)
def _load_city_map_cached(path: str, size: int, mtime_ns: int) -> CityMap:
    del size, mtime_ns  # part of the cache key only
    return parse_city_map(path)


def _bool_tag(value: str | None) -> bool:
    return value is not None and value.strip().lower() == "true"


def parse_city_map(path: str) -> CityMap:
    """Parse an Argoverse 1 vector-map XML into lane-centerline polylines with an index.

    The XML is streamed through expat into flat lists (no element tree), then converted with numpy.
    """
    match = MAP_FILE_PATTERN.match(Path(path).name)
    city = match.group("city") if match else Path(path).stem
    raw = _read_xml(path)
    lanes, warnings = _lanes(raw, path)
    polylines = _to_polylines(lanes)
    return CityMap(
        city=city,
        path=path,
        polylines=polylines,
        index=MapIndex(polylines),
        successors={lane.lane_id: lane.successors for lane in lanes},
        predecessors={lane.lane_id: lane.predecessors for lane in lanes},
        warnings=tuple(warnings),
        clean_bounds=clean_map_bounds(polylines),
    )


@dataclass
class _RawMap:
    """What the XML holds, as parsed: node ids and coordinate strings, and per way its id, tags and refs."""

    node_ids: list[str] = field(default_factory=list)
    node_x: list[str] = field(default_factory=list)
    node_y: list[str] = field(default_factory=list)
    ways: list[tuple[str, dict[str, list[str]], list[str]]] = field(default_factory=list)


def _read_xml(path: str) -> _RawMap:
    raw = _RawMap()
    tags: dict[str, list[str]] = {}
    refs: list[str] = []

    def start(name: str, attrs: dict[str, str]) -> None:
        nonlocal tags, refs
        if name == "node":
            raw.node_ids.append(attrs.get("id", ""))
            raw.node_x.append(attrs.get("x", "nan"))
            raw.node_y.append(attrs.get("y", "nan"))
        elif name == "nd":
            refs.append(attrs.get("ref", ""))
        elif name == "tag":
            tags.setdefault(attrs.get("k", ""), []).append(attrs.get("v", ""))
        elif name == "way":
            tags, refs = {}, []
            raw.ways.append((attrs.get("lane_id", ""), tags, refs))

    parser = expat.ParserCreate()
    parser.StartElementHandler = start
    try:
        with open(path, "rb") as handle:
            parser.ParseFile(handle)
    except expat.ExpatError as exc:
        raise InputError("undecodable", f"map file {path} is not valid XML: {exc}") from exc
    return raw


def _floats(values: list[str]) -> np.ndarray:
    try:
        return np.array(values, dtype=np.float64)
    except ValueError:
        return np.array([_float_or_nan(v) for v in values], dtype=np.float64)


def _float_or_nan(value: str) -> float:
    try:
        return float(value)
    except ValueError:
        return float("nan")


@dataclass(frozen=True)
class _Lane:
    lane_id: str
    points: np.ndarray
    turn: int
    is_intersection: bool
    has_traffic_control: bool
    successors: tuple[str, ...]
    predecessors: tuple[str, ...]


def _lanes(raw: _RawMap, path: str) -> tuple[list[_Lane], list[tuple[str, str]]]:
    xy = np.column_stack([_floats(raw.node_x), _floats(raw.node_y)])
    node_index = {node_id: i for i, node_id in enumerate(raw.node_ids)}
    lanes: list[_Lane] = []
    warnings: list[tuple[str, str]] = []
    for lane_id, tags, refs in raw.ways:
        index = np.array([node_index.get(r, -1) for r in refs], dtype=np.int64)
        if (index < 0).any():
            warnings.append(("bad_lane", f"lane {lane_id} in {path} refers to a node that the map does not define; "
                             "the lane was dropped"))  # fmt: skip
            continue
        points = xy[index]
        if len(points) < 2 or not np.isfinite(points).all():
            warnings.append(("bad_lane", f"lane {lane_id} in {path} has {len(points)} point(s) with valid "
                             "coordinates, fewer than the two a centerline needs; the lane was dropped"))  # fmt: skip
            continue
        lanes.append(
            _Lane(
                lane_id=lane_id,
                points=points,
                turn=int(_TURN.get(tags.get("turn_direction", ["NONE"])[0].upper(), TurnDirection.NONE)),
                is_intersection=_bool_tag(tags.get("is_intersection", [None])[0]),
                has_traffic_control=_bool_tag(tags.get("has_traffic_control", [None])[0]),
                successors=tuple(tags.get("successor", [])),
                predecessors=tuple(tags.get("predecessor", [])),
            )
        )
    return lanes, warnings


def _to_polylines(lanes: list[_Lane]) -> MapPolylines:
    count = len(lanes)
    lengths = np.array([len(lane.points) for lane in lanes], dtype=np.int64)
    offsets = np.zeros(count + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    points = np.concatenate([lane.points for lane in lanes]) if lanes else np.zeros((0, 2))
    return MapPolylines(
        ids=np.array([lane.lane_id for lane in lanes], dtype=object),
        kinds=np.full(count, PolylineKind.LANE_CENTERLINE, dtype=np.int8),
        offsets=offsets,
        points_m=points,
        turn_direction=np.array([lane.turn for lane in lanes], dtype=np.int8),
        is_intersection=np.array([lane.is_intersection for lane in lanes], dtype=bool),
        has_traffic_control=np.array([lane.has_traffic_control for lane in lanes], dtype=bool),
        lane_type=np.zeros(count, dtype=np.int8),
        parent=np.full(count, -1, dtype=np.int32),
    )
