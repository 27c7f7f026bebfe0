"""Argoverse 1 writer: one forecasting CSV per scenario and one vector-map XML per synthetic city.

Layout::

    DIR/data/<scenario_id>.csv                               TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME
    DIR/map_files/pruned_argoverse_SYN<c>_<90000+c>_vector_map.xml

CSV rows are grouped by timestamp (the AV first, then the other tracks); OBJECT_TYPE is AV, AGENT (the
target) or OTHERS. The XML has the official form: every `<node id x y>` first, then one `<way lane_id>` per
lane with tags has_traffic_control, turn_direction, is_intersection, l_neighbor_id, r_neighbor_id, ten
`<nd ref>` points and one predecessor / successor tag per linked lane.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dtnt_pipeline.raw.scenario import TurnDirection
from dtnt_pipeline.synth import geometry, naming
from dtnt_pipeline.synth.scenario import SynthScenario
from dtnt_pipeline.synth.sites import Site
from dtnt_pipeline.synth.writers import write_file

DATA_DIR, MAP_DIR = "data", "map_files"
HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"
NODES_PER_LANE = 10
CITY_NUMBER_BASE = 90000
_TURN_NAMES: dict[int, str] = {TurnDirection.NONE: "NONE", TurnDirection.LEFT: "LEFT", TurnDirection.RIGHT: "RIGHT"}


def csv_text(synth: SynthScenario) -> str:
    """The CSV of one scenario (positions with 4 decimals, exactly the values of the Scenario)."""
    sc = synth.scenario
    tr = sc.tracks
    ego = int(sc.extra["ego_index"])  # type: ignore[call-overload]
    order = np.array([ego, *(a for a in range(tr.num_tracks) if a != ego)])
    kinds = {int(a): "OTHERS" for a in order} | {ego: "AV", 0: "AGENT"}
    prefix = [f",{tr.track_ids[a]},{kinds[int(a)]}," for a in order]
    steps, ranks = np.nonzero(tr.valid[order].T)  # time-major: every row of a timestamp together, AV first
    rows = order[ranks]
    xs, ys = tr.positions_m[rows, steps, 0].tolist(), tr.positions_m[rows, steps, 1].tolist()
    stamps = [repr(t) for t in tr.timestamps_s.tolist()]
    city = f",{sc.city}"
    lines = [
        f"{stamps[t]}{prefix[r]}{x:.4f},{y:.4f}{city}"
        for t, r, x, y in zip(steps.tolist(), ranks.tolist(), xs, ys, strict=True)
    ]
    return "\n".join([HEADER, *lines]) + "\n"


def write_scenario(synth: SynthScenario, out_dir: Path) -> Path:
    """Write DIR/data/<scenario_id>.csv; returns its path."""
    path = out_dir / DATA_DIR / f"{synth.scenario.scenario_id}.csv"
    write_file(path, csv_text(synth).encode())
    return path


def map_file_name(city: int) -> str:
    """File name of synthetic city `city`'s vector map."""
    return f"pruned_argoverse_{naming.city_name('argoverse1', city)}_{CITY_NUMBER_BASE + city}_vector_map.xml"


def _way_lines(site: Site, lane: int, first_node: int, preds: tuple[int, ...]) -> list[str]:
    g = site.graph

    def ref(other: int) -> str:
        return "None" if other < 0 else str(naming.lane_id(site.index, other))

    lines = [
        f'  <way lane_id="{naming.lane_id(site.index, lane)}">',
        f'    <tag k="has_traffic_control" v="{bool(g.stop_at_end[lane])}" />',
        f'    <tag k="turn_direction" v="{_TURN_NAMES[int(g.turn_direction[lane])]}" />',
        f'    <tag k="is_intersection" v="{bool(g.is_intersection[lane])}" />',
        f'    <tag k="l_neighbor_id" v="{ref(int(g.left_neighbor[lane]))}" />',
        f'    <tag k="r_neighbor_id" v="{ref(int(g.right_neighbor[lane]))}" />',
    ]
    lines += [f'    <nd ref="{first_node + k}" />' for k in range(NODES_PER_LANE)]
    lines += [f'    <tag k="predecessor" v="{ref(p)}" />' for p in preds]
    lines += [f'    <tag k="successor" v="{ref(s)}" />' for s in g.successors[lane]]
    lines.append("  </way>")
    return lines


def city_xml(sites: list[Site]) -> str:
    """The vector-map XML of one city holding `sites` (in the given order)."""
    nodes: list[str] = []
    ways: list[str] = []
    for site in sites:
        g = site.graph
        preds = g.predecessors()
        for lane in range(g.num_lanes):
            pts = geometry.resample(g.centerline(lane), count=NODES_PER_LANE)
            first = len(nodes)
            nodes += [f'  <node id="{first + k}" x="{x:.6f}" y="{y:.6f}" />' for k, (x, y) in enumerate(pts)]
            ways += _way_lines(site, lane, first, preds[lane])
    body = "\n".join([*nodes, *ways])
    return f'<?xml version="1.0" encoding="UTF-8"?>\n<ArgoverseVectorMap>\n{body}\n</ArgoverseVectorMap>\n'


def write_city_maps(sites: list[Site], out_dir: Path, num_cities: int) -> list[Path]:
    """Write one XML per city (sites sorted by index); returns the paths."""
    paths = []
    for city in range(num_cities):
        members = sorted((s for s in sites if s.city == city), key=lambda s: s.index)
        if not members:
            continue
        path = out_dir / MAP_DIR / map_file_name(city)
        write_file(path, city_xml(members).encode())
        paths.append(path)
    return paths


def output_dirs(out_dir: Path) -> list[Path]:
    """Directories this writer fills."""
    return [out_dir / DATA_DIR, out_dir / MAP_DIR]
