"""Sites on a real map (an Argoverse 1 city map XML or an Argoverse 2 `log_map_archive_*.json`): a window of
the real lane graph around a real junction.

The window holds every lane with a point within WINDOW_M of a junction centre (a lane with two or more
successors that turn different ways). Centerlines are resampled to about 1 m; successors are the
map's (kept where both ends lie in the window); neighbours are the map's l/r_neighbor_id where the neighbour runs
the same way (Argoverse 1 also names opposite lanes there); the stated move probabilities weigh the successors
by turn direction (TURN_WEIGHTS), lane changes come on top (REAL_LANE_CHANGE_PROB per side). Lane ids are
the map's, so `dtnt preprocess --map-dir` with the real maps reads the written scenarios against this graph.
Argoverse 1 gives turn directions and traffic control, no widths (LANE_WIDTH_M) and, in the pruned maps, no
neighbours; Argoverse 2 gives widths (boundary distance), neighbours and intersections, and the turn
direction is taken from the lane's heading change (TURN_DEG).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.raw import argoverse1_map
from dtnt_pipeline.raw.scenario import TurnDirection
from dtnt_pipeline.synth import geometry
from dtnt_pipeline.synth.lanegraph import LANE_WIDTH_M, GraphBuilder, LaneGraph

WINDOW_M = 120.0
SPEED_MPS = 13.0  # Argoverse 1 maps carry no speed limits; curves cap speeds (paths.py)
TURN_WEIGHTS = {int(TurnDirection.NONE): 0.5, int(TurnDirection.LEFT): 0.25, int(TurnDirection.RIGHT): 0.25}
REAL_LANE_CHANGE_PROB = 0.1
MIN_LANE_M = 1.0
TURN_DEG = 30.0


@dataclass(frozen=True)
class RealMapLanes:
    """Every lane of one city map: ids (L,), centerlines (list of (n, 2)), turn (L,), is_intersection (L,),
    has_traffic_control (L,), successors / left / right ids per lane."""

    city: str
    ids: tuple[str, ...]
    lines: tuple[np.ndarray, ...]
    turn: np.ndarray
    is_intersection: np.ndarray
    traffic_control: np.ndarray
    successors: tuple[tuple[str, ...], ...]
    left: tuple[str, ...]
    right: tuple[str, ...]
    width_m: np.ndarray | None = None
    kind: str = "real_av1"


@lru_cache(maxsize=4)
def read_lanes(path: str) -> RealMapLanes:
    """All lanes of the map at `path` (cached per process): Argoverse 2 for .json, else Argoverse 1 XML."""
    return _read_av2(path) if path.endswith(".json") else _read_av1(path)


def _read_av2(path: str) -> RealMapLanes:
    from dtnt_pipeline.raw.argoverse2_map import read_av2_map

    m = read_av2_map(Path(path))
    g, poly = m.lane_graph, m.polylines
    idx = g["centerline_index"]
    lines = tuple(poly.polyline(i) for i in idx)
    width = np.array([_width(poly.polyline(i + 1), poly.polyline(i + 2)) for i in idx])
    turn = np.array([_turn_of(line) for line in lines], dtype=np.int8)
    return RealMapLanes(
        city=Path(path).stem.removeprefix("log_map_archive_"),
        ids=tuple(g["lane_ids"]),
        lines=lines,
        turn=turn,
        is_intersection=poly.is_intersection[idx].copy(),
        traffic_control=np.zeros(len(idx), dtype=bool),
        successors=tuple(tuple(s) for s in g["successors"]),
        left=tuple(str(x) for x in g["left_neighbor"]),
        right=tuple(str(x) for x in g["right_neighbor"]),
        width_m=np.clip(width, 2.5, 5.0),
        kind="real_av2",
    )


def _width(left: np.ndarray, right: np.ndarray) -> float:
    """Median distance (m) between a lane's left and right boundaries, both resampled to 10 points."""
    return float(np.median(np.hypot(*(_resampled(left, 10) - _resampled(right, 10)).T)))


def _resampled(line: np.ndarray, count: int) -> np.ndarray:
    return geometry.resample(line, count=count) if len(line) >= 2 else np.repeat(line[:1], count, axis=0)


def _turn_of(line: np.ndarray) -> int:
    """TurnDirection of a centerline from its heading change (> TURN_DEG left, < -TURN_DEG right)."""
    if len(line) < 2:
        return int(TurnDirection.NONE)
    d = (geometry.heading(line, at_end=True) - geometry.heading(line) + np.pi) % (2 * np.pi) - np.pi
    if np.degrees(d) > TURN_DEG:
        return int(TurnDirection.LEFT)
    return int(TurnDirection.RIGHT) if np.degrees(d) < -TURN_DEG else int(TurnDirection.NONE)


def _read_av1(path: str) -> RealMapLanes:
    """All lanes of the Argoverse 1 map XML at `path`, with neighbour tags."""
    city_map = argoverse1_map.load_city_map(path)
    raw = argoverse1_map._read_xml(path)  # the neighbour tags, which CityMap does not keep
    tags = {lane_id: t for lane_id, t, _ in raw.ways}
    poly = city_map.polylines
    ids = tuple(str(i) for i in poly.ids)
    return RealMapLanes(
        city=city_map.city,
        ids=ids,
        lines=tuple(poly.polyline(i) for i in range(len(ids))),
        turn=poly.turn_direction.copy(),
        is_intersection=poly.is_intersection.copy(),
        traffic_control=poly.has_traffic_control.copy(),
        successors=tuple(city_map.successors.get(i, ()) for i in ids),
        left=tuple(tags.get(i, {}).get("l_neighbor_id", ["None"])[0] for i in ids),
        right=tuple(tags.get(i, {}).get("r_neighbor_id", ["None"])[0] for i in ids),
    )


@lru_cache(maxsize=4)
def junction_centres(path: str) -> np.ndarray:
    """(J, 2) centres of the map's turn choices (the end of a lane with >= 2 successors whose end headings
    differ by more than 30 degrees; the pruned maps carry no is_intersection flags), de-duplicated on a 40 m
    grid, in a stable order."""
    lanes = read_lanes(path)
    where = {lane_id: i for i, lane_id in enumerate(lanes.ids)}
    ends = []
    for i, succ in enumerate(lanes.successors):
        inside = [where[s] for s in succ if s in where]
        if len(inside) >= 2:
            h = np.array([geometry.heading(lanes.lines[j], at_end=True) for j in inside])
            d = np.abs((h[:, None] - h[None] + np.pi) % (2 * np.pi) - np.pi)
            if np.degrees(d.max()) > 30.0:
                ends.append(lanes.lines[i][-1])
    if not ends:
        raise StageError(f"{path}: no junction (a lane whose successors turn different ways) found")
    pts = np.array(ends)
    _, first = np.unique(np.floor(pts / 40.0).astype(np.int64), axis=0, return_index=True)
    return pts[np.sort(first)]


def _aligned(a: np.ndarray, b: np.ndarray) -> bool:
    da, db = a[-1] - a[0], b[-1] - b[0]
    return float(da @ db) > 0.7 * float(np.linalg.norm(da) * np.linalg.norm(db))


def window_graph(path: str, centre_m: np.ndarray, window_m: float = WINDOW_M) -> tuple[LaneGraph, tuple[str, ...]]:
    """The LaneGraph of the lanes within `window_m` of `centre_m` (2,), and their map ids (graph order)."""
    lanes = read_lanes(path)
    keep = [
        i
        for i, line in enumerate(lanes.lines)
        if np.min(np.hypot(*(line - centre_m).T)) < window_m and geometry.arc_length(line)[-1] >= MIN_LANE_M
    ]
    local = {lanes.ids[i]: k for k, i in enumerate(keep)}
    b = GraphBuilder(lanes.kind, REAL_LANE_CHANGE_PROB)
    for i in keep:
        stop = bool(lanes.traffic_control[i]) and not bool(lanes.is_intersection[i])
        width = float(lanes.width_m[i]) if lanes.width_m is not None else LANE_WIDTH_M
        b.add(geometry.resample(lanes.lines[i], 1.0), SPEED_MPS, turn=int(lanes.turn[i]),
              intersection=bool(lanes.is_intersection[i]), stop=stop, width=width)  # fmt: skip
    for k, i in enumerate(keep):
        for s in lanes.successors[i]:
            if s in local:
                j = keep[local[s]]
                b.connect(k, local[s], TURN_WEIGHTS.get(int(lanes.turn[j]), 0.5), _label(int(lanes.turn[j])))
        if len(b.lanes[k].succ) > 1:
            b.name_branch(k, "real_junction")
    for k, i in enumerate(keep):
        for other, side in ((lanes.left[i], "left"), (lanes.right[i], "right")):
            if other in local and _aligned(lanes.lines[i], lanes.lines[keep[local[other]]]):
                if side == "left":
                    b.neighbours(local[other], k)
                else:
                    b.neighbours(k, local[other])
    b.entries.extend(k for k in range(len(keep)) if b.lanes[k].succ and not b.lanes[k].intersection)
    graph = b.build()
    return graph, tuple(lanes.ids[i] for i in keep)


def _label(turn: int) -> str:
    return {int(TurnDirection.LEFT): "left", int(TurnDirection.RIGHT): "right"}.get(turn, "straight")


def find_av2_map(map_file: Path) -> list[str]:
    """[map_file] when it is an Argoverse 2 map archive (log_map_archive_*.json), else StageError."""
    path = Path(map_file)
    if not (path.is_file() and path.name.startswith("log_map_archive_") and path.suffix == ".json"):
        raise StageError(f"--map-file {path}: not an Argoverse 2 map archive log_map_archive_*.json")
    return [str(path.resolve())]


def find_map(map_dir: Path, city: str | None = None) -> list[str]:
    """The Argoverse 1 city map files in `map_dir` (sorted), optionally one city's only."""
    found = sorted(argoverse1_map.find_city_maps(Path(map_dir)).items())
    paths = [p for c, p in found if city is None or c == city]
    if not paths:
        raise StageError(f"no pruned_argoverse_*_vector_map.xml in {map_dir}")
    return paths
