"""Argoverse 2 writer: `DIR/<scenario_id>/scenario_<id>.parquet` + `log_map_archive_<id>.json`.

The parquet has the columns and Arrow types of the real files (one row per track and valid timestep, tracks
in track-id order, timesteps ascending). object_category: 3 the focal track (the target), 1 the AV, 2 other
vehicles valid at every step, 1 those valid at least half the steps, 0 the shorter fragments.

The map archive has the av2-api keys: `lane_segments` (centerline and left/right boundaries as {x, y, z}
lists, mark types, neighbours, predecessors, successors), `pedestrian_crossings` (edge1, edge2) and
`drivable_areas` (area_boundary: the outline of the union of the lane polygons), coordinates rounded to cm.
"""

from __future__ import annotations

import io
import json
import uuid
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import shapely

from dtnt_pipeline.raw.scenario import AgentType
from dtnt_pipeline.synth import geometry
from dtnt_pipeline.synth.naming import AV2_EPOCH_NS
from dtnt_pipeline.synth.scenario import SynthScenario
from dtnt_pipeline.synth.sites import Site
from dtnt_pipeline.synth.writers import MAP_CROP_RADIUS_M, crop_center, lanes_near, write_file

SCHEMA = pa.schema(
    [
        ("observed", pa.bool_()),
        ("track_id", pa.string()),
        ("object_type", pa.string()),
        ("object_category", pa.int64()),
        ("timestep", pa.int64()),
        ("position_x", pa.float64()),
        ("position_y", pa.float64()),
        ("heading", pa.float64()),
        ("velocity_x", pa.float64()),
        ("velocity_y", pa.float64()),
        ("scenario_id", pa.string()),
        ("start_timestamp", pa.float64()),
        ("end_timestamp", pa.float64()),
        ("num_timestamps", pa.int64()),
        ("focal_track_id", pa.string()),
        ("city", pa.string()),
        ("map_id", pa.uint64()),
        ("slice_id", pa.string()),
    ]
)
_TYPE_NAMES: dict[int, str] = {
    AgentType.VEHICLE: "vehicle",
    AgentType.AV: "vehicle",
    AgentType.PEDESTRIAN: "pedestrian",
    AgentType.CYCLIST: "cyclist",
}
MAP_ID_BASE = 70_000
AREA_ID_BASE, CROSSING_ID_BASE = 900_000_000, 910_000_000
CENTERLINE_SPACING_M = 2.0  # about the spacing of the real archives
BOUNDARY_TOLERANCE_M = 0.05
SCENARIO_SPACING_NS = 20_000_000_000


def _categories(synth: SynthScenario) -> np.ndarray:
    valid = synth.scenario.tracks.valid
    share = valid.mean(axis=1)
    cat = np.where(share >= 1.0, 2, np.where(share >= 0.5, 1, 0))
    cat[int(synth.scenario.extra["ego_index"])] = 1  # type: ignore[call-overload]
    cat[0] = 3
    return cat


def scenario_table(synth: SynthScenario, index: int) -> pa.Table:
    """The scenario parquet's table."""
    sc, tr = synth.scenario, synth.scenario.tracks
    order = sorted(range(tr.num_tracks), key=lambda a: str(tr.track_ids[a]))
    rows_a, rows_t = np.nonzero(tr.valid[order])
    agent = np.array(order)[rows_a]
    n, steps = len(agent), tr.num_steps
    cat = _categories(synth)
    start = float(AV2_EPOCH_NS + index * SCENARIO_SPACING_NS)

    def const(value: Any, typ: pa.DataType) -> pa.Array:
        return pa.array([value] * n, type=typ)

    columns = [
        pa.array(rows_t < sc.num_observed_steps),
        pa.array(tr.track_ids[agent].astype(str).tolist(), type=pa.string()),
        pa.array([_TYPE_NAMES.get(int(t), "unknown") for t in tr.object_types[agent]], type=pa.string()),
        pa.array(cat[agent], type=pa.int64()),
        pa.array(rows_t, type=pa.int64()),
        pa.array(tr.positions_m[agent, rows_t, 0]),
        pa.array(tr.positions_m[agent, rows_t, 1]),
        pa.array(tr.headings_rad[agent, rows_t]),
        pa.array(tr.velocities_mps[agent, rows_t, 0]),
        pa.array(tr.velocities_mps[agent, rows_t, 1]),
        const(sc.scenario_id, pa.string()),
        const(start, pa.float64()),
        const(start + (steps - 1) * 1e8, pa.float64()),
        const(steps, pa.int64()),
        const(str(tr.track_ids[0]), pa.string()),
        const(sc.city, pa.string()),
        const(MAP_ID_BASE + synth.site.index, pa.uint64()),
        const(_slice_id(sc.scenario_id), pa.string()),
    ]
    return pa.Table.from_arrays(columns, schema=SCHEMA)


def _slice_id(scenario_id: str) -> str:
    """A log slice id derived from the scenario id (its bytes reversed), deterministic."""
    return str(uuid.UUID(bytes=uuid.UUID(scenario_id).bytes[::-1], version=4))


def _points(xy: np.ndarray) -> list[dict[str, float]]:
    return [{"x": round(float(x), 2), "y": round(float(y), 2), "z": 0.0} for x, y in xy]


def _simplify(line: np.ndarray) -> np.ndarray:
    """Douglas-Peucker simplification (BOUNDARY_TOLERANCE_M) of an (n, 2) polyline, end points kept."""
    return np.asarray(shapely.LineString(line).simplify(BOUNDARY_TOLERANCE_M).coords)


def _lane_segment(site: Site, lane: int, preds: tuple[int, ...]) -> dict[str, Any]:
    g = site.graph
    left, right = (_simplify(b) for b in g.boundaries(lane))
    center = geometry.resample(g.centerline(lane), CENTERLINE_SPACING_M)
    left_n, right_n = int(g.left_neighbor[lane]), int(g.right_neighbor[lane])
    junction = bool(g.is_intersection[lane])
    left_mark = "NONE" if junction else ("DASHED_WHITE" if left_n >= 0 else "DOUBLE_SOLID_YELLOW")
    right_mark = "NONE" if junction else ("DASHED_WHITE" if right_n >= 0 else "SOLID_WHITE")
    return {
        "centerline": _points(center),
        "id": int(site.lane_id(lane)),
        "is_intersection": junction,
        "lane_type": "VEHICLE",
        "left_lane_boundary": _points(left),
        "left_lane_mark_type": left_mark,
        "left_neighbor_id": int(site.lane_id(left_n)) if left_n >= 0 else None,
        "predecessors": [int(site.lane_id(p)) for p in preds],
        "right_lane_boundary": _points(right),
        "right_lane_mark_type": right_mark,
        "right_neighbor_id": int(site.lane_id(right_n)) if right_n >= 0 else None,
        "successors": [int(site.lane_id(s)) for s in g.successors[lane]],
    }


@lru_cache(maxsize=256)
def _site_lanes(site: Site) -> tuple[dict[str, Any], ...]:
    """Every lane segment record of a site (cached: scenarios at one site share them)."""
    preds = site.graph.predecessors()
    return tuple(_lane_segment(site, lane, preds[lane]) for lane in range(site.graph.num_lanes))


@lru_cache(maxsize=256)
def _site_drivable(site: Site) -> shapely.Geometry:
    """Union of the site's lane polygons, simplified."""
    g = site.graph
    polys = []
    for lane in range(g.num_lanes):
        left, right = g.boundaries(lane)
        polys.append(shapely.Polygon(np.concatenate([left, right[::-1]])).buffer(0.05))
    return shapely.unary_union(polys).simplify(0.1)


def _drivable_areas(site: Site, center: np.ndarray, radius_m: float) -> dict[str, Any]:
    crop = shapely.intersection(_site_drivable(site), shapely.box(*(center - radius_m), *(center + radius_m)))
    parts = [p for p in getattr(crop, "geoms", [crop]) if isinstance(p, shapely.Polygon) and not p.is_empty]
    out = {}
    for k, part in enumerate(parts):
        area_id = AREA_ID_BASE + 100 * site.index + k
        out[str(area_id)] = {"area_boundary": _points(np.asarray(part.exterior.coords)[:-1]), "id": area_id}
    return out


def map_json(site: Site, center: np.ndarray, radius_m: float = MAP_CROP_RADIUS_M) -> str:
    """The map archive text: the site's lanes, crossings and drivable area within `radius_m` of `center` (2,)."""
    g = site.graph
    records = _site_lanes(site)
    lanes = {str(records[lane]["id"]): records[lane] for lane in lanes_near(g, center, radius_m)}
    crossings = {}
    for c, quad in enumerate(g.crosswalks):
        if np.hypot(*(quad.mean(axis=0) - center)) <= radius_m:
            cid = CROSSING_ID_BASE + 100 * site.index + c
            crossings[str(cid)] = {"edge1": _points(quad[[0, 3]]), "edge2": _points(quad[[1, 2]]), "id": cid}
    drivable = _drivable_areas(site, center, radius_m)
    return json.dumps(
        {"drivable_areas": drivable, "lane_segments": lanes, "pedestrian_crossings": crossings}, sort_keys=True
    )


def write_scenario(synth: SynthScenario, out_dir: Path, index: int) -> Path:
    """Write the scenario directory; returns the parquet path."""
    sid = synth.scenario.scenario_id
    folder = out_dir / sid
    buffer = io.BytesIO()
    pq.write_table(scenario_table(synth, index), buffer, compression="snappy")
    path = folder / f"scenario_{sid}.parquet"
    write_file(path, buffer.getvalue())
    write_file(folder / f"log_map_archive_{sid}.json", map_json(synth.site, crop_center(synth)).encode())
    return path
