"""Two-phase simulation of one scenario: the observed past once, then N future draws of the target.

Phase 1 (`observe`) runs every agent on its sampled route for the history, with each agent's own pre-drawn
noise (so the target's past does not depend on which other agents exist). At "now" (`draw_futures`) the
target and its leader are replicated N times: each copy keeps the latent state (position, speed, mode,
noise, committed decisions: lanes entered or within D_COMMIT_M of their branch point, stop decisions already
shaping motion) and redraws every uncommitted decision from the stated probabilities; phase 2 runs all rows
together. Draw k is the recorded future, so the written scenario is one sample of the model and the N draws
are samples of the future given the same past.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtnt_pipeline.synth.agents import DWELL_S, Agent, link
from dtnt_pipeline.synth.lanegraph import LaneGraph
from dtnt_pipeline.synth.motion import Paths, Plan, State, lateral_endpoint, lateral_offsets, simulate
from dtnt_pipeline.synth.naming import TimeBase
from dtnt_pipeline.synth.paths import RoutePath
from dtnt_pipeline.synth.routes import D_COMMIT_M

LATERAL_SIGMA_M = 0.15
# log-normal spread of the desired speed, redrawn per future draw of the target and its leader (driver intent
# the past does not reveal: real futures spread along the road as well as across routes)
FUTURE_SPEED_SIGMA = 0.15
# gain on the acceleration-noise innovations of those draws (the speed process of motion.py tracks its target
# within ~2 s, so this widens short horizons most; spread grows about as sqrt(horizon))
FUTURE_NOISE_GAIN = 3.0
# a share of those draws makes a rare, strong change of intent the past does not reveal: RARE_BRAKE of them
# brakes hard (the desired speed drops to a uniform 0-50% of its value: a stop for a yellow light, a pedestrian),
# the rest speed up (130-180%, a gap opening ahead). Real futures have this tail; six goals cannot cover it all.
RARE_INTENT_SHARE = 0.2
RARE_BRAKE = 0.6
Link = tuple[int, float, float]  # (leader row, offset m, shared until m); row -1: none


class PathTable:
    """Route paths of one scenario, each stored once, keyed by (agent, route)."""

    def __init__(self) -> None:
        self.paths: list[RoutePath] = []
        self.keys: dict[tuple[int, int], int] = {}

    def add(self, agent: int, route: int, graph: LaneGraph, agents: list[Agent]) -> int:
        """Index of the path of `route` of `agent` (built on first use)."""
        key = (agent, route)
        if key not in self.keys:
            self.keys[key] = len(self.paths)
            self.paths.append(agents[agent].path(graph, route))
        return self.keys[key]

    def table(self) -> Paths:
        """All paths concatenated."""
        lengths = [len(p.xy_m) for p in self.paths]
        offsets = np.zeros(len(lengths) + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        return Paths(
            np.concatenate([p.xy_m for p in self.paths]),
            np.concatenate([p.heading_rad for p in self.paths]),
            np.concatenate([p.vcap_mps for p in self.paths]),
            offsets,
        )


@dataclass(frozen=True)
class Observed:
    """Phase 1: plan and leader links per agent, the state at "now", stations (A, T_obs) from t = 0."""

    table: PathTable
    plan: Plan
    links: list[Link]
    now: State
    past_s_m: np.ndarray


@dataclass(frozen=True)
class SimResult:
    """Both phases. past_*: (A, T_obs) per agent, on path past_path (A,); future_s_m: (R, T_fut) per row, row r
    is agent row_agent[r] on route row_route[r] (path row_path[r]); future_d_m: (A, T_fut) lateral offsets of
    each agent's recorded future; draw_end_d_m: (N,) the target draws' final lateral offsets; recorded_row:
    (A,) row of each agent's recorded future; target_rows: (N,) rows of the target draws; recorded_draw: k;
    candidates: (C,) target routes compatible with its past, candidate_probs: (C,) their conditional
    probabilities; committed: number of committed route elements of the target at "now"."""

    paths: Paths
    past_s_m: np.ndarray
    past_d_m: np.ndarray
    past_path: np.ndarray
    row_agent: np.ndarray
    row_route: np.ndarray
    row_path: np.ndarray
    future_s_m: np.ndarray
    future_d_m: np.ndarray
    draw_end_d_m: np.ndarray
    recorded_row: np.ndarray
    target_rows: np.ndarray
    recorded_draw: int
    candidates: np.ndarray
    candidate_probs: np.ndarray
    committed: int


def _stops(paths: list[RoutePath], s_m: np.ndarray, stop_u: np.ndarray, p_stop: float) -> tuple[np.ndarray, ...]:
    """(will_stop, stop_m, stop_active_m) per row: stop where a stop line lies ahead, not yet shaping motion."""
    stop_m = np.array([p.stop_m for p in paths])
    active = np.array([p.stop_active_m for p in paths])
    return (stop_u < p_stop) & np.isfinite(stop_m) & (s_m < active), stop_m, active


def _links(agents: list[Agent], routes: list[int], paths: list[RoutePath], s0: np.ndarray) -> list[Link]:
    """Per agent the nearest agent starting ahead of it on a shared stretch of its route (the leader: none)."""
    out: list[Link] = []
    for f, agent in enumerate(agents):
        best: Link = (-1, 0.0, 0.0)
        best_at = np.inf
        for j, other in enumerate(agents):
            if j == f or agent.role == "leader":
                continue
            got = link(agent.routes[routes[f]], paths[f], other.routes[routes[j]])
            if got is not None and s0[f] + 0.5 < got[0] + s0[j] < best_at:
                best_at, best = got[0] + s0[j], (j, got[0], got[1])
        out.append(best)
    return out


def _plan(pid, v_des, will, dwell, stop_m, active, links: list[Link], lengths) -> Plan:
    lead = np.array([x[0] for x in links], dtype=np.int64)
    return Plan(
        path=np.asarray(pid, dtype=np.int64),
        v_des_mps=np.asarray(v_des, float),
        will_stop=np.asarray(will, bool),
        dwell_s=np.asarray(dwell, float),
        stop_m=np.asarray(stop_m, float),
        stop_active_m=np.asarray(active, float),
        leader=lead,
        leader_offset_m=np.array([x[1] for x in links], float),
        shared_until_m=np.array([x[2] for x in links], float),
        leader_length_m=np.where(lead >= 0, np.asarray(lengths, float)[np.maximum(lead, 0)], 0.0),
    )


def observe(graph: LaneGraph, agents: list[Agent], p_stop: float) -> Observed:
    """Phase 1: every agent on its sampled route, with its own pre-drawn noise."""
    table = PathTable()
    pid = [table.add(i, a.star, graph, agents) for i, a in enumerate(agents)]
    paths = [table.paths[p] for p in pid]
    s0 = np.array([a.s0_m for a in agents])
    stop_u = np.array([a.history.stop_u for a in agents])
    will, stop_m, active = _stops(paths, s0, stop_u, p_stop)
    dwell = [a.history.dwell_s for a in agents]
    links = _links(agents, [a.star for a in agents], paths, s0)
    plan = _plan(pid, [a.v_des_mps for a in agents], will, dwell, stop_m, active, links, [a.length_m for a in agents])
    n = len(agents)
    start = State(
        s_m=s0,
        v_mps=np.array([a.v0_mps for a in agents]),
        noise_mps2=np.array([a.history.noise0_mps2 for a in agents]),
        mode=np.array([a.history.mode0 for a in agents], dtype=np.int64),
        stopped_s=np.zeros(n),
        released=np.zeros(n, dtype=bool),
    )
    eps = np.stack([a.history.eps for a in agents], axis=1)
    u = np.stack([a.history.u for a in agents], axis=1)
    now, s_hist = simulate(table.table(), plan, start, eps, u)
    return Observed(table, plan, links, now, np.concatenate([s0[:, None], s_hist], axis=1))


def conditional_routes(graph: LaneGraph, agent: Agent, s_now_m: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Routes of `agent` that agree with its sampled route on every element committed at station `s_now_m`
    (elements starting at most D_COMMIT_M ahead): (C,) route indices, (C,) conditional probabilities, and the
    number of committed elements."""
    star = agent.routes[agent.star]
    starts = agent.path(graph, agent.star).starts_m
    m = int(np.searchsorted(starts[:-1], s_now_m + D_COMMIT_M, side="right"))
    prefix = star.elements[:m]
    cand = np.array([i for i, r in enumerate(agent.routes) if r.elements[:m] == prefix], dtype=np.int64)
    probs = np.array([agent.routes[i].prob for i in cand])
    return cand, probs / probs.sum(), m


def next_open_decision_m(graph: LaneGraph, agent: Agent, s_now_m: float) -> float:
    """Distance (m) from `s_now_m` to the first decision not yet committed on the agent's route (inf: none).
    A function of the past alone: every compatible route shares the lanes up to that decision."""
    starts = agent.path(graph, agent.star).starts_m
    open_at = [starts[k] for k, _, _, _ in agent.routes[agent.star].decisions if starts[k] > s_now_m + D_COMMIT_M]
    return float(open_at[0] - s_now_m) if open_at else np.inf


def _draw_rows(graph: LaneGraph, agents: list[Agent], s_now: np.ndarray, n: int, rng: np.random.Generator):
    agent_rows: list[int] = []
    route_rows: list[int] = []
    first: dict[int, int] = {}
    target = (np.zeros(0, dtype=np.int64), np.zeros(0), 0)
    for i, a in enumerate(agents):
        first[i] = len(agent_rows)
        if a.role in ("target", "leader"):
            cand, probs, m = conditional_routes(graph, a, float(s_now[i]))
            route_rows.extend(int(r) for r in cand[rng.choice(len(cand), size=n, p=probs)])
            agent_rows.extend([i] * n)
            if a.role == "target":
                target = (cand, probs, m)
        else:
            agent_rows.append(i)
            route_rows.append(a.star)
    return np.array(agent_rows), np.array(route_rows, dtype=np.int64), first, target


def _future_links(agents, row_agent, row_route, paths, recorded, links1: list[Link], first) -> list[Link]:
    """Leader links of the phase-2 rows: target draw n follows leader draw n; others follow the recorded row
    of their phase-1 leader. Links are computed once per distinct (route, leader route) pair."""
    out: list[Link] = [(-1, 0.0, 0.0)] * len(row_agent)
    cache: dict[tuple[int, int, int, int], tuple[float, float] | None] = {}
    for a, agent in enumerate(agents):
        j = links1[a][0]
        if j < 0:
            continue
        rows = np.flatnonzero(row_agent == a)
        both_drawn = agent.role == "target" and agents[j].role == "leader"
        lead_rows = first[j] + (rows - first[a]) if both_drawn else np.full(len(rows), int(recorded[j]))
        for r, lead_row in zip(rows.tolist(), lead_rows.tolist(), strict=True):
            key = (a, int(row_route[r]), j, int(row_route[lead_row]))
            if key not in cache:
                cache[key] = link(agent.routes[key[1]], paths[r], agents[j].routes[key[3]])
            got = cache[key]
            if got is not None:
                out[r] = (lead_row, got[0], got[1])
    return out


def _future_plan(agents, obs: Observed, row_agent, row_route, pid, recorded, first, p_stop, rng) -> Plan:
    paths = [obs.table.paths[p] for p in pid]
    p1 = obs.plan
    will, dwell = p1.will_stop[row_agent], p1.dwell_s[row_agent]
    stop_m, active = p1.stop_m[row_agent], p1.stop_active_m[row_agent]
    s_rows = obs.now.s_m[row_agent]
    fresh = np.array([agents[a].role in ("target", "leader") for a in row_agent]) & (s_rows < active)
    w2, sm2, ac2 = _stops(paths, s_rows, rng.random(len(pid)), p_stop)
    d2 = rng.uniform(*DWELL_S, len(pid))
    will, dwell = np.where(fresh, w2, will), np.where(fresh, d2, dwell)
    stop_m, active = np.where(fresh, sm2, stop_m), np.where(fresh, ac2, active)
    links = _future_links(agents, row_agent, row_route, paths, recorded, obs.links, first)
    lengths = [agents[a].length_m for a in row_agent]
    v_des = np.array([agents[a].v_des_mps for a in row_agent])
    drawn = np.array([agents[a].role in ("target", "leader") for a in row_agent])
    v_des = np.where(drawn, v_des * _intent_factors(len(pid), rng), v_des)
    return _plan(pid, v_des, will, dwell, stop_m, active, links, lengths)


def _intent_factors(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,) desired-speed factors of n future draws: log-normal (FUTURE_SPEED_SIGMA), or a rare strong change
    (RARE_INTENT_SHARE: braking to 0-50% or speeding up to 130-180%)."""
    usual = np.exp(FUTURE_SPEED_SIGMA * rng.standard_normal(n))
    brake, speed_up = rng.uniform(0.0, 0.5, n), rng.uniform(1.3, 1.8, n)
    rare = np.where(rng.random(n) < RARE_BRAKE, brake, speed_up)
    return np.where(rng.random(n) < RARE_INTENT_SHARE, rare, usual)


def draw_futures(
    graph: LaneGraph,
    agents: list[Agent],
    obs: Observed,
    tb: TimeBase,
    num_futures: int,
    p_stop: float,
    rng: np.random.Generator,
) -> SimResult:
    """Phase 2: N draws of the target (and its leader) from the state at "now"; one row for each other agent."""
    row_agent, row_route, first, (cand, probs, m) = _draw_rows(graph, agents, obs.now.s_m, num_futures, rng)
    k = int(rng.integers(num_futures))
    replicated = [a.role in ("target", "leader") for a in agents]
    recorded = np.array([first[i] + (k if rep else 0) for i, rep in enumerate(replicated)])
    pairs, inverse = np.unique(np.stack([row_agent, row_route], axis=1), axis=0, return_inverse=True)
    pid = np.array([obs.table.add(int(a), int(r), graph, agents) for a, r in pairs])[inverse.ravel()]
    plan = _future_plan(agents, obs, row_agent, row_route, pid, recorded, first, p_stop, rng)
    paths = obs.table.table()
    steps, rows = tb.num_future, len(pid)
    eps = rng.standard_normal((steps, rows))
    eps[:, np.isin(row_agent, [i for i, rep in enumerate(replicated) if rep])] *= FUTURE_NOISE_GAIN
    _, future_s = simulate(paths, plan, obs.now.take(row_agent), eps, rng.random((steps, rows)))
    d0 = rng.standard_normal(len(agents)) * LATERAL_SIGMA_M
    past_d = np.concatenate([d0[:, None], lateral_offsets(d0, tb.num_observed - 1, rng, LATERAL_SIGMA_M)], axis=1)
    future_d = lateral_offsets(past_d[:, -1], steps, rng, LATERAL_SIGMA_M)
    draw_end_d = lateral_endpoint(np.full(num_futures, past_d[0, -1]), steps, rng, LATERAL_SIGMA_M)
    draw_end_d[k] = future_d[0, -1]
    return SimResult(
        paths=paths,
        past_s_m=obs.past_s_m,
        past_d_m=past_d,
        past_path=np.array([obs.table.keys[(i, a.star)] for i, a in enumerate(agents)]),
        row_agent=row_agent,
        row_route=row_route,
        row_path=pid,
        future_s_m=future_s,
        future_d_m=future_d,
        draw_end_d_m=draw_end_d,
        recorded_row=recorded,
        target_rows=np.arange(first[0], first[0] + num_futures),
        recorded_draw=k,
        candidates=cand,
        candidate_probs=probs,
        committed=m,
    )
