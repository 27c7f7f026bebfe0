"""One synthetic scenario: spawn, simulate, add sensor noise, and assemble a raw.scenario.Scenario plus its truth.

Positions are rounded to POSITION_DECIMALS (0.1 mm) before anything is written, so the values a reader parses
back equal the ones here bit for bit, and the recorded future's endpoint is literally one of the truth draws.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np

from dtnt_pipeline.raw.scenario import AgentType, MapPolylines, PolylineKind, Scenario, Tracks
from dtnt_pipeline.synth import naming
from dtnt_pipeline.synth.agents import Agent, spawn_core, spawn_rest
from dtnt_pipeline.synth.lanegraph import LaneGraph
from dtnt_pipeline.synth.layouts import STOP_PROB
from dtnt_pipeline.synth.motion import place
from dtnt_pipeline.synth.naming import TIME_BASES, TimeBase
from dtnt_pipeline.synth.pedestrians import SIZE_M as PEDESTRIAN_SIZE_M
from dtnt_pipeline.synth.pedestrians import walkers
from dtnt_pipeline.synth.placement import TURN_MIN_DEG, TURN_SEEK_SHARE, TURN_SEEK_TRIES, has_turns, turn_spread_deg
from dtnt_pipeline.synth.simulate import SimResult, draw_futures, next_open_decision_m, observe
from dtnt_pipeline.synth.sites import Site, make_real_site, make_site, scenario_rng

POSITION_DECIMALS = 4
SENSOR_SIGMA_M = 0.04
HEADING_SIGMA_RAD = 0.01
VELOCITY_SIGMA_MPS = 0.05
PLAUSIBLE_SHARE = 0.1
TRAVERSED_MARGIN_M = 5.0
MAX_TRIES = 4  # target placements tried until a decision is still open within reach at "now"
REACH_SHARE = 0.8


@dataclass(frozen=True)
class Truth:
    """The known future distribution of the target.

    future_endpoints_m: (N, 2) world endpoints of N draws (as written: rounded, with sensor noise);
    recorded_draw: the draw written as the ground truth; draw_route: (N,) index into the route lists;
    route_probs: (C,) exact probabilities of the routes compatible with the past; route_lanes: (C,) lane ids
    (map ids, space separated); route_decisions: (C,) the decisions still open at "now" ("branch=option;...");
    num_plausible_routes: distinct lane sequences (the same road's next segment counts as another) reached by at
    least PLAUSIBLE_SHARE of the draws; position_now_m: the target's recorded position at "now" (world);
    decisions: (branch, option, stated probability) of the decisions on the recorded route still open at "now"
    (drawn from the stated probabilities given the past; the past ones are shaped by where targets are placed).
    """

    scenario_id: str
    dataset: str
    city: str
    layout: str
    site: int
    track_id: str
    recorded_draw: int
    future_endpoints_m: np.ndarray
    draw_route: np.ndarray
    route_probs: np.ndarray
    route_lanes: list[str]
    route_decisions: list[str]
    recorded_route: int
    num_plausible_routes: int
    speed_now_mps: float
    desired_speed_mps: float
    num_agents: int
    decisions: list[tuple[str, str, float]] = field(default_factory=list)
    position_now_m: tuple[float, float] = (float("nan"), float("nan"))


@dataclass(frozen=True)
class SynthScenario:
    """A generated scenario: the raw Scenario (world frame; tracks: the target first, then the other vehicles,
    then pedestrians), its site, its truth, and (A, 2) object length/width (m)."""

    scenario: Scenario
    site: Site
    truth: Truth
    object_size_m: np.ndarray


def _positions(sim: SimResult, tb: TimeBase) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noise-free recorded positions (A, T, 2), path headings (A, T) and the target draws' endpoints (N, 2)."""
    past_xy, past_h = place(
        sim.paths, np.repeat(sim.past_path[:, None], tb.num_observed, 1), sim.past_s_m, sim.past_d_m
    )
    rec = sim.recorded_row
    fut_xy, fut_h = place(
        sim.paths, np.repeat(sim.row_path[rec][:, None], tb.num_future, 1), sim.future_s_m[rec], sim.future_d_m
    )
    rows = sim.target_rows
    ends, _ = place(sim.paths, sim.row_path[rows], sim.future_s_m[rows, -1], sim.draw_end_d_m)
    return np.concatenate([past_xy, fut_xy], axis=1), np.concatenate([past_h, fut_h], axis=1), ends


def _kinematics(xy: np.ndarray, path_heading: np.ndarray, tb: TimeBase, rng: np.random.Generator):
    """(A, T) headings and (A, T, 2) velocities from noise-free positions, with sensor noise."""
    vel = np.gradient(xy, tb.dt_s, axis=1)
    moving = np.hypot(vel[..., 0], vel[..., 1]) > 0.5
    heading = np.where(moving, np.arctan2(vel[..., 1], vel[..., 0]), path_heading)
    heading = heading + rng.standard_normal(heading.shape) * HEADING_SIGMA_RAD
    heading = (heading + np.pi) % (2 * np.pi) - np.pi
    return heading, vel + rng.standard_normal(vel.shape) * VELOCITY_SIGMA_MPS


def _plausible(graph: LaneGraph, sim: SimResult, agent: Agent) -> int:
    """Distinct lane sequences the draws reach (TRAVERSED_MARGIN_M into their last lane) at least
    PLAUSIBLE_SHARE of the time."""
    routes = sim.row_route[sim.target_rows]
    ends = sim.future_s_m[sim.target_rows, -1]
    keys: Counter[tuple[tuple[int, int], ...]] = Counter()
    for route in np.unique(routes):
        starts = agent.path(graph, int(route)).starts_m[:-1]
        reached = np.searchsorted(starts, ends[routes == route] - TRAVERSED_MARGIN_M)
        elements = agent.routes[int(route)].elements
        for count, n in zip(*np.unique(reached, return_counts=True), strict=True):
            keys[elements[: int(count)]] += int(n)
    return sum(1 for c in keys.values() if c >= PLAUSIBLE_SHARE * len(ends))


def _truth(sid, fmt, site, agent, sim, endpoints, track_id, num_agents) -> Truth:
    cand = [int(c) for c in sim.candidates]
    where = {c: i for i, c in enumerate(cand)}
    draw_route = np.array([where[int(r)] for r in sim.row_route[sim.target_rows]], dtype=np.int32)
    lanes = [" ".join(site.lane_id(lane) for lane, _ in agent.routes[c].elements) for c in cand]
    m = sim.committed
    decisions = [";".join(f"{b}={o}" for k, b, o, _ in agent.routes[c].decisions if k >= m) for c in cand]
    rec_route = agent.routes[cand[int(draw_route[sim.recorded_draw])]]
    v_now = (sim.past_s_m[0, -1] - sim.past_s_m[0, -2]) / TIME_BASES[fmt].dt_s
    return Truth(
        scenario_id=sid,
        dataset=fmt,
        city=site.city_label(fmt),
        layout=site.kind,
        site=site.index,
        track_id=track_id,
        recorded_draw=sim.recorded_draw,
        future_endpoints_m=endpoints,
        draw_route=draw_route,
        route_probs=sim.candidate_probs,
        route_lanes=lanes,
        route_decisions=decisions,
        recorded_route=int(draw_route[sim.recorded_draw]),
        num_plausible_routes=_plausible(site.graph, sim, agent),
        speed_now_mps=float(v_now),
        desired_speed_mps=agent.v_des_mps,
        num_agents=num_agents,
        decisions=[(b, o, p) for k, b, o, p in rec_route.decisions if k >= m],
    )


@lru_cache(maxsize=256)
def map_polylines(site: Site) -> MapPolylines:
    """Centerlines, left/right boundaries and crosswalks of a site as MapPolylines (ids: map ids as written)."""
    g = site.graph
    lines: list[np.ndarray] = []
    kinds: list[int] = []
    ids: list[str] = []
    parent: list[int] = []
    lane_of: list[int] = []
    for lane in range(g.num_lanes):
        left, right = g.boundaries(lane)
        base = len(lines)
        for pts, kind, suffix in (
            (g.centerline(lane), PolylineKind.LANE_CENTERLINE, ""),
            (left, PolylineKind.LANE_BOUNDARY_LEFT, "_left"),
            (right, PolylineKind.LANE_BOUNDARY_RIGHT, "_right"),
        ):
            lines.append(pts)
            kinds.append(kind)
            ids.append(f"{site.lane_id(lane)}{suffix}")
            parent.append(-1 if not suffix else base)
            lane_of.append(lane)
    for c, quad in enumerate(g.crosswalks):
        lines.append(np.concatenate([quad, quad[:1]]))
        kinds.append(PolylineKind.CROSSWALK)
        ids.append(f"crosswalk_{site.index}_{c}")
        parent.append(-1)
        lane_of.append(-1)
    offsets = np.zeros(len(lines) + 1, dtype=np.int64)
    np.cumsum([len(x) for x in lines], out=offsets[1:])
    lane_idx = np.array(lane_of)
    is_lane = lane_idx >= 0
    pick = np.maximum(lane_idx, 0)
    return MapPolylines(
        ids=np.array(ids, dtype=object),
        kinds=np.array(kinds, dtype=np.int8),
        offsets=offsets,
        points_m=np.concatenate(lines),
        turn_direction=np.where(is_lane, g.turn_direction[pick], 0).astype(np.int8),
        is_intersection=is_lane & g.is_intersection[pick],
        has_traffic_control=is_lane & g.stop_at_end[pick],
        lane_type=np.where(is_lane, 1, 0).astype(np.int8),
        parent=np.array(parent, dtype=np.int32),
    )


def _place_core(site: Site, tb: TimeBase, p_stop: float, rng: np.random.Generator) -> list[Agent]:
    """Target (+ leader), re-placed until its observed past leaves a decision open within reach of its future
    (up to MAX_TRIES times) or, for TURN_SEEK_SHARE of the scenarios on maps with turns, until routes still
    open part ways in direction within reach (up to TURN_SEEK_TRIES times; see placement.py). Both tests look
    at the past only, so the futures given the past are unaffected."""
    seek = has_turns(site.graph) and rng.random() < TURN_SEEK_SHARE
    best: tuple[float, list[Agent]] | None = None
    for _ in range(TURN_SEEK_TRIES if seek else MAX_TRIES):
        core = spawn_core(site.graph, tb, rng)
        past = observe(site.graph, core, p_stop).past_s_m[0]
        v_now = (past[-1] - past[-2]) / tb.dt_s
        if seek:
            spread = turn_spread_deg(site.graph, core[0], float(past[-1]), v_now * tb.num_future * tb.dt_s)
            if best is None or spread > best[0]:
                best = (spread, core)
            if spread > TURN_MIN_DEG:
                break
            continue
        reach = REACH_SHARE * v_now * tb.num_future * tb.dt_s - TRAVERSED_MARGIN_M
        if next_open_decision_m(site.graph, core[0], float(past[-1])) <= reach:
            break
    return best[1] if best is not None else core


def generate(
    seed: int, index: int, fmt: str, n_sites: int, num_futures: int, map_paths: tuple[str, ...] = ()
) -> SynthScenario:
    """Scenario `index` of a run with `seed` in format `fmt`, with `num_futures` truth draws; on the real
    Argoverse 1 city maps `map_paths` where given (else on synthetic sites)."""
    rng = scenario_rng(seed, index)
    site = make_real_site(map_paths, seed, index % n_sites) if map_paths else make_site(seed, index % n_sites)
    tb = TIME_BASES[fmt]
    p_stop = STOP_PROB.get(site.kind, 0.0)
    agents = spawn_rest(site.graph, _place_core(site, tb, p_stop, rng), tb, rng)
    sim = draw_futures(site.graph, agents, observe(site.graph, agents, p_stop), tb, num_futures, p_stop, rng)
    xy, path_h, ends = _positions(sim, tb)
    people = walkers(site.graph, tb, xy[0, tb.num_observed - 1], rng)
    xy, path_h = np.concatenate([xy, people]), np.concatenate([path_h, _walk_headings(people)])
    heading, vel = _kinematics(xy, path_h, tb, rng)
    xy = np.round(xy + rng.standard_normal(xy.shape) * SENSOR_SIGMA_M, POSITION_DECIMALS)
    ends = np.round(ends + rng.standard_normal(ends.shape) * SENSOR_SIGMA_M, POSITION_DECIMALS)
    xy[0, -1] = ends[sim.recorded_draw]
    valid = np.ones(xy.shape[:2], dtype=bool)
    for a, agent in enumerate(agents):
        valid[a, : agent.valid_from] = valid[a, agent.valid_to :] = False
    ego = next(i for i, a in enumerate(agents) if a.role == "ego")
    types = np.array([AgentType.VEHICLE] * len(agents) + [AgentType.PEDESTRIAN] * len(people), dtype=np.int8)
    types[ego] = AgentType.AV
    sid = naming.scenario_id(fmt, seed, index)
    ids = naming.track_ids(fmt, index, len(types), ego)
    tracks = Tracks(
        track_ids=ids,
        object_types=types,
        positions_m=np.where(valid[..., None], xy, np.nan),
        valid=valid,
        headings_rad=np.where(valid, heading, np.nan),
        velocities_mps=np.where(valid[..., None], vel, np.nan),
        timestamps_s=naming.timestamps(fmt, index, tb, rng),
    )
    truth = _truth(sid, fmt, site, agents[0], sim, ends, str(ids[0]), len(agents))
    truth = replace(truth, position_now_m=(float(xy[0, tb.num_observed - 1, 0]), float(xy[0, tb.num_observed - 1, 1])))
    scenario = Scenario(
        scenario_id=sid,
        dataset=fmt,
        city=site.city_label(fmt),
        tracks=tracks,
        map_polylines=map_polylines(site),
        target_indices=np.array([0], dtype=np.int64),
        num_observed_steps=tb.num_observed,
        source_path="",
        extra={"layout": site.kind, "site": site.index, "ego_index": ego},
    )
    sizes = np.array([[a.length_m, a.width_m] for a in agents] + [list(PEDESTRIAN_SIZE_M)] * len(people))
    return SynthScenario(scenario, site, truth, sizes)


def _walk_headings(people: np.ndarray) -> np.ndarray:
    """(P, T) headings (rad) of walker tracks (P, T, 2) from their displacements."""
    d = np.diff(people, axis=1)
    h = np.arctan2(d[..., 1], d[..., 0])
    return np.concatenate([h, h[:, -1:]], axis=1) if people.shape[1] > 1 else np.zeros(people.shape[:2])
