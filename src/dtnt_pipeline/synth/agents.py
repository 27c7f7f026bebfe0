"""Placing agents on a lane graph: the target, an optional leader ahead of it, the ego vehicle and others.

Every agent gets its start (lane, station), speeds, the routes from its start lane (with probabilities) and
one sampled route `star` (the route of its observed past; uncommitted decisions are redrawn per future draw).
Other agents never start on a lane ahead of the target in its route tree (only the leader does), so the
target interacts with its leader alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from dtnt_pipeline.synth.lanegraph import LaneGraph
from dtnt_pipeline.synth.motion import MODE_STATIONARY, NOISE_SIGMA_MPS2
from dtnt_pipeline.synth.naming import TimeBase
from dtnt_pipeline.synth.paths import RoutePath, build_path
from dtnt_pipeline.synth.routes import D_COMMIT_M, Route, routes_from

VEHICLE_LENGTH_M = (4.2, 5.2)
VEHICLE_WIDTH_M = (1.8, 2.1)
MIN_SPACING_M = 12.0
DWELL_S = (1.0, 4.0)  # wait at a stop line
BRANCH_FOCUS = 0.85  # share of targets placed just before a branch point
JUNCTION_FOCUS = 0.8  # of those, share placed before a junction branch (not a lane change) where there is one


@dataclass(frozen=True)
class HistoryNoise:
    """An agent's own random draws for the observed phase, drawn when it is spawned (so its past does not
    depend on which other agents exist): initial mode and acceleration noise, the stop-line draw (stop_u <
    p_stop means it will stop), dwell_s, and per-step innovations eps, u (T_obs - 1,)."""

    mode0: int
    noise0_mps2: float
    stop_u: float
    dwell_s: float
    eps: np.ndarray
    u: np.ndarray


@dataclass
class Agent:
    """One vehicle. role: target | leader | ego | other; s0_m: station (m) in start_lane at t = 0; v0_mps,
    v_des_mps: initial and desired speed; routes: every route from start_lane long enough for the scenario,
    star: the index of the sampled one; length_m, width_m: its size; valid steps are [valid_from, valid_to)."""

    role: str
    start_lane: int
    s0_m: float
    v0_mps: float
    v_des_mps: float
    routes: tuple[Route, ...]
    star: int
    length_m: float
    width_m: float
    history: HistoryNoise
    valid_from: int = 0
    valid_to: int = 0

    def path(self, graph: LaneGraph, route: int) -> RoutePath:
        """The path of route `route` (cached by build_path)."""
        return build_path(graph, self.routes[route])


@lru_cache(maxsize=256)
def _predecessors(graph: LaneGraph) -> tuple[tuple[int, ...], ...]:
    return graph.predecessors()


def walk_back(graph: LaneGraph, lane: int, s_m: float, dist_m: float, rng: np.random.Generator) -> tuple[int, float]:
    """The (lane, station) `dist_m` upstream of (lane, s_m), choosing randomly among predecessors."""
    preds = _predecessors(graph)
    while dist_m > s_m:
        dist_m -= s_m
        if not preds[lane]:
            return lane, 0.0
        lane = preds[lane][int(rng.integers(len(preds[lane])))]
        s_m = graph.lane_length_m(lane)
    return lane, s_m - dist_m


def _pick(weights: np.ndarray, rng: np.random.Generator) -> int:
    """Index drawn with probabilities proportional to `weights` (one uniform draw)."""
    cdf = np.cumsum(weights)
    return min(int(np.searchsorted(cdf, rng.random() * cdf[-1], side="right")), len(cdf) - 1)


def _make(
    graph: LaneGraph, role: str, lane: int, s0: float, v_des: float, v0: float, tb: TimeBase, rng: np.random.Generator
) -> Agent:
    budget = s0 + (1.35 * v_des + 3.0) * tb.num_steps * tb.dt_s + 30.0
    routes = routes_from(graph, lane, budget)
    star = _pick(np.array([r.prob for r in routes]), rng)
    length, width = rng.uniform(*VEHICLE_LENGTH_M), rng.uniform(*VEHICLE_WIDTH_M)
    steps = tb.num_observed - 1
    history = HistoryNoise(
        mode0=_pick(MODE_STATIONARY, rng),
        noise0_mps2=float(rng.standard_normal() * NOISE_SIGMA_MPS2),
        stop_u=float(rng.random()),
        dwell_s=float(rng.uniform(*DWELL_S)),
        eps=rng.standard_normal(steps),
        u=rng.random(steps),
    )
    return Agent(role, lane, s0, v0, v_des, routes, star, float(length), float(width), history, 0, tb.num_steps)


def _now_position(graph: LaneGraph, tb: TimeBase, rng: np.random.Generator) -> tuple[int, float]:
    """Where the target is at "now": mostly a little before a branch point (within the reach of its future,
    at least D_COMMIT_M before it, so the decision is still open), else anywhere on an entry lane."""
    branches = [lane for lane in range(graph.num_lanes) if len(graph.moves[lane]) > 1]
    junction = [b for b in branches if not graph.branch[b].startswith("lane_change")]
    if junction and rng.random() < JUNCTION_FOCUS:
        branches = junction
    if branches and rng.random() < BRANCH_FOCUS:
        lane = branches[int(rng.integers(len(branches)))]
        reach = graph.speed_limit_mps[lane] * tb.num_future * tb.dt_s
        ahead = D_COMMIT_M + 1.0 + float(rng.uniform(0.0, 0.45)) * reach
        return walk_back(graph, lane, graph.lane_length_m(lane), ahead, rng)
    lane = graph.entry_lanes[int(rng.integers(len(graph.entry_lanes)))]
    return lane, float(rng.uniform(0.1, 0.9)) * graph.lane_length_m(lane)


def spawn_target(graph: LaneGraph, tb: TimeBase, rng: np.random.Generator) -> Agent:
    """The target, started one history length upstream of its "now" position (see _now_position)."""
    lane, s_now = _now_position(graph, tb, rng)
    v_des = float(graph.speed_limit_mps[lane] * rng.uniform(0.8, 1.1))
    v0 = v_des * float(rng.uniform(0.55, 1.0))
    start, s0 = walk_back(graph, lane, s_now, v0 * tb.dt_s * (tb.num_observed - 1), rng)
    return _make(graph, "target", start, s0, v_des, v0, tb, rng)


def spawn_leader(graph: LaneGraph, target: Agent, tb: TimeBase, rng: np.random.Generator) -> Agent | None:
    """A vehicle ahead of the target on the target's sampled route, or None where that route has no room."""
    path = target.path(graph, target.star)
    ahead = target.s0_m + target.length_m + 6.0 + target.v0_mps * float(rng.uniform(0.8, 2.2))
    k = int(np.searchsorted(path.starts_m, ahead, side="right")) - 1
    elements = target.routes[target.star].elements
    if k >= len(elements) or elements[k][0] != elements[k][1]:
        return None
    lane = elements[k][0]
    v_des = float(graph.speed_limit_mps[lane] * rng.uniform(0.7, 1.0))
    v0 = min(target.v0_mps, v_des) * float(rng.uniform(0.8, 1.0))
    return _make(graph, "leader", lane, ahead - float(path.starts_m[k]), v_des, v0, tb, rng)


def _forbidden(target: Agent) -> set[int]:
    return {lane for r in target.routes for el in r.elements[1:] for lane in el}


def spawn_others(
    graph: LaneGraph, placed: list[Agent], count: int, tb: TimeBase, rng: np.random.Generator
) -> list[Agent]:
    """Up to `count` more vehicles (the first is the ego), off the target's route tree ahead of it."""
    target = placed[0]
    forbidden = _forbidden(target)
    lanes = [lane for lane in range(graph.num_lanes) if lane not in forbidden]
    out: list[Agent] = []
    for _ in range(6 * count):
        if len(out) == count or not lanes:
            break
        lane = lanes[int(rng.integers(len(lanes)))]
        s0 = float(rng.uniform(0.0, graph.lane_length_m(lane)))
        taken = [a.s0_m for a in (*placed, *out) if a.start_lane == lane]
        ahead_of_target = lane == target.start_lane and s0 > target.s0_m
        if ahead_of_target or any(abs(s0 - t) < MIN_SPACING_M for t in taken):
            continue
        v_des = float(graph.speed_limit_mps[lane] * rng.uniform(0.75, 1.05))
        role = "ego" if not out and not any(a.role == "ego" for a in placed) else "other"
        out.append(_make(graph, role, lane, s0, v_des, v_des * float(rng.uniform(0.5, 1.0)), tb, rng))
    return out


def partial_validity(agents: list[Agent], tb: TimeBase, rng: np.random.Generator, share: float = 0.3) -> None:
    """Give a share of the 'other' vehicles a shorter contiguous track (entering late or leaving early)."""
    for agent in agents:
        if agent.role == "other" and rng.random() < share:
            a = int(rng.integers(0, tb.num_steps // 2))
            b = int(rng.integers(a + tb.num_steps // 4, tb.num_steps + 1))
            agent.valid_from, agent.valid_to = a, min(b, tb.num_steps)


def link(follower: Route, f_path: RoutePath, leader: Route) -> tuple[float, float] | None:
    """(offset, shared_until) in the follower's stations when `leader` starts on a lane the follower follows,
    else None: leader station + offset = follower station; shared while below shared_until."""
    first = leader.elements[0]
    try:
        k = follower.elements.index(first)
    except ValueError:
        return None
    m = 0
    for a, b in zip(follower.elements[k:], leader.elements, strict=False):
        if a != b:
            break
        m += 1
    return float(f_path.starts_m[k]), float(f_path.starts_m[min(k + m, len(f_path.starts_m) - 1)])


def spawn_ego(graph: LaneGraph, target: Agent, tb: TimeBase, rng: np.random.Generator) -> Agent | None:
    """The recording vehicle, 15-35 m behind the target (None where the road behind it is too short)."""
    gap = float(rng.uniform(15.0, 35.0))
    lane, s0 = walk_back(graph, target.start_lane, target.s0_m, gap, rng)
    if lane == target.start_lane and target.s0_m - s0 < MIN_SPACING_M:
        return None
    v_des = float(graph.speed_limit_mps[lane] * rng.uniform(0.8, 1.05))
    return _make(graph, "ego", lane, s0, v_des, min(v_des, target.v0_mps) * float(rng.uniform(0.8, 1.0)), tb, rng)


def spawn_core(graph: LaneGraph, tb: TimeBase, rng: np.random.Generator, leader_prob: float = 0.5) -> list[Agent]:
    """The target and, with probability `leader_prob` (where there is room), its leader."""
    agents = [spawn_target(graph, tb, rng)]
    if rng.random() < leader_prob:
        leader = spawn_leader(graph, agents[0], tb, rng)
        if leader is not None:
            agents.append(leader)
    return agents


def spawn_rest(graph: LaneGraph, core: list[Agent], tb: TimeBase, rng: np.random.Generator) -> list[Agent]:
    """All vehicles of a scenario: core + [ego, others...] (the ego behind the target half the time)."""
    agents = list(core)
    ego = spawn_ego(graph, agents[0], tb, rng) if rng.random() < 0.5 else None
    if ego is not None:
        agents.append(ego)
    agents += spawn_others(graph, agents, int(rng.integers(2, 9)), tb, rng)
    if not any(a.role == "ego" for a in agents):
        others = [a for a in agents if a.role == "other"]
        if others:
            others[0].role = "ego"
        else:  # nowhere to drive: a parked ego behind the target
            s0 = max(agents[0].s0_m - MIN_SPACING_M, 0.0)
            agents.append(_make(graph, "ego", agents[0].start_lane, s0, 0.0, 0.0, tb, rng))
    partial_validity(agents, tb, rng)
    return agents
