"""Routes through a lane graph: enumeration with probabilities, speed limits along lanes (see paths.py
for the geometry agents follow).

A route is a sequence of elements (lane, via): via == lane when the driver follows the lane, via != lane
for a lane change blended from `via` (the successor) into `lane` (its neighbour). Route probabilities are
products of the stated move probabilities; the routes from one start lane form a tree, so they sum to 1.
At most one lane change per route (after it, the remaining lane-change options are not offered).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from dtnt_pipeline.synth import geometry
from dtnt_pipeline.synth.lanegraph import LaneGraph, Move

DS_M = 0.5  # path grid spacing
A_LAT_MPS2 = 2.0  # lateral acceleration drivers accept in curves
B_PLAN_MPS2 = 2.0  # deceleration drivers plan with when looking ahead
D_COMMIT_M = 6.0  # a decision is taken (and shapes motion) this far before its branch point
D_STOP_M = 45.0  # a stop decision shapes motion from this far before the stop line
MAX_ROUTES = 400
ROUTE_LENGTH_STEP_M = 50.0
END_EXTENSION_M = 20.0  # routes are enumerated beyond every agent's reach; this only absorbs rounding
DEAD_END_EXTENSION_M = 350.0  # drive on straight past the edge of the map


@dataclass(frozen=True)
class Route:
    """One route: elements (lane, via), probability, and its decisions (element index chosen, branch name,
    option label, stated probability of that option)."""

    elements: tuple[tuple[int, int], ...]
    prob: float
    decisions: tuple[tuple[int, str, str, float], ...]


def _options(graph: LaneGraph, lane: int, lc_used: bool) -> list[Move]:
    moves = list(graph.moves[lane])
    if lc_used and any(m.via_lane != m.to_lane for m in moves):
        moves = [Move(m.to_lane, m.via_lane, 1.0, m.label) for m in moves if m.via_lane == m.to_lane]
    return moves


def routes_from(graph: LaneGraph, start_lane: int, length_m: float) -> tuple[Route, ...]:
    """`enumerate_routes` with the length rounded up to a multiple of ROUTE_LENGTH_STEP_M, cached per process
    (agents starting on the same lane share route objects, and so cached paths)."""
    step = ROUTE_LENGTH_STEP_M
    return _routes_cached(graph, start_lane, step * float(np.ceil(length_m / step)))


@lru_cache(maxsize=8192)
def _routes_cached(graph: LaneGraph, start_lane: int, length_m: float) -> tuple[Route, ...]:
    return tuple(enumerate_routes(graph, start_lane, length_m))


def enumerate_routes(graph: LaneGraph, start_lane: int, length_m: float) -> list[Route]:
    """All routes from the start of `start_lane` at least `length_m` long (or ending at a dead end)."""
    routes: list[Route] = []
    Elements = tuple[tuple[int, int], ...]
    Decisions = tuple[tuple[int, str, str, float], ...]
    stack: list[tuple[Elements, float, Decisions, float, bool]] = [(((start_lane, start_lane),), 1.0, (), 0.0, False)]
    while stack:
        elements, prob, decisions, done_m, lc_used = stack.pop()
        lane = elements[-1][0]
        done_m += graph.lane_length_m(elements[-1][1])
        options = _options(graph, lane, lc_used)
        if done_m >= length_m or not options or len(routes) + len(stack) >= MAX_ROUTES:
            routes.append(Route(elements, prob, decisions))
            continue
        for move in reversed(options):
            step = (move.to_lane, move.via_lane)
            choice = (len(elements), graph.branch[lane], move.label, move.prob)
            dec = (*decisions, choice) if len(options) > 1 else decisions
            stack.append(((*elements, step), prob * move.prob, dec, done_m, lc_used or step[0] != step[1]))
    return routes


def vlim_of(points: np.ndarray, speed_mps: float) -> np.ndarray:
    kappa = geometry.curvature(points)
    return np.minimum(speed_mps, np.sqrt(A_LAT_MPS2 / np.maximum(kappa, 1e-6)))


def lookahead_cap(vlim: np.ndarray, stations: np.ndarray, terminal_m: float, terminal_mps: float) -> np.ndarray:
    """Speed (m/s) from which a driver braking at B_PLAN_MPS2 meets every limit `vlim` (n,) at `stations` (n,)
    ahead, and `terminal_mps` at `terminal_m`."""
    q = vlim**2 + 2 * B_PLAN_MPS2 * stations
    q = np.minimum.accumulate(q[::-1])[::-1]
    q = np.minimum(q, terminal_mps**2 + 2 * B_PLAN_MPS2 * terminal_m)
    return np.sqrt(np.maximum(q - 2 * B_PLAN_MPS2 * stations, 0.0))


@lru_cache(maxsize=256)
def lane_limits(graph: LaneGraph) -> tuple[np.ndarray, ...]:
    """Per lane the (n,) speed limit (m/s) at each centerline point: the lane's limit and its curves."""
    return tuple(vlim_of(graph.centerline(lane), float(graph.speed_limit_mps[lane])) for lane in range(graph.num_lanes))


@lru_cache(maxsize=256)
def entry_speeds(graph: LaneGraph) -> np.ndarray:
    """(L,) highest speed (m/s) at which each lane, and its single-successor continuation up to 3 lanes on,
    can be entered while braking at most B_PLAN_MPS2 for its curves and speed limits."""
    limits = lane_limits(graph)
    own = np.empty(graph.num_lanes)
    for lane in range(graph.num_lanes):
        s = geometry.arc_length(graph.centerline(lane))
        own[lane] = lookahead_cap(limits[lane], s, s[-1], 1e3)[0]
    speeds = own.copy()
    for _ in range(3):
        nxt = speeds.copy()
        for lane, moves in enumerate(graph.moves):
            if len(moves) == 1:
                reach = np.sqrt(speeds[moves[0].to_lane] ** 2 + 2 * B_PLAN_MPS2 * graph.lane_length_m(lane))
                nxt[lane] = min(own[lane], reach)
        speeds = nxt
    return speeds
