"""Routes through a lane graph: enumeration with probabilities, and the path geometry agents follow.

A route is a sequence of elements (lane, via): via == lane when the driver follows the lane, via != lane
for a lane change blended from `via` (the successor) into `lane` (its neighbour). Route probabilities are
products of the stated move probabilities; the routes from one start lane form a tree, so they sum to 1.
At most one lane change per route (after it, the remaining lane-change options are not offered).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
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


@dataclass(frozen=True)
class RoutePath:
    """A route's geometry on a DS_M grid of G points.

    xy_m: (G, 2) world points; heading_rad: (G,); vcap_mps: (G,) the speed cap at each station (curves, speed
    limits, with look-ahead limited to committed decisions, see `speed_cap`); starts_m: (E + 1,) station of each
    element start and of the route end; stop_m: station of the first stop line (inf: none);
    stop_active_m: station from which that stop line shapes motion.
    """

    xy_m: np.ndarray
    heading_rad: np.ndarray
    vcap_mps: np.ndarray
    starts_m: np.ndarray
    stop_m: float
    stop_active_m: float

    @property
    def length_m(self) -> float:
        """Grid length (m)."""
        return DS_M * (len(self.xy_m) - 1)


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


@lru_cache(maxsize=16384)
def _element(graph: LaneGraph, lane: int, via: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (n, 2), speed limits (n,), arc length (n,) from 0) of one route element; a lane change blends
    the successor `via` into its neighbour `lane` with a smoothstep over the successor's length."""
    if lane == via:
        pts = graph.centerline(lane)
        return pts, lane_limits(graph)[lane], geometry.arc_length(pts)
    a = graph.centerline(via)
    b = geometry.resample(graph.centerline(lane), count=len(a))
    u = np.linspace(0.0, 1.0, len(a))[:, None]
    w = u * u * (3.0 - 2.0 * u)
    pts = (1.0 - w) * a + w * b
    return pts, _vlim(pts, float(graph.speed_limit_mps[lane])), geometry.arc_length(pts)


def _vlim(points: np.ndarray, speed_mps: float) -> np.ndarray:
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
    return tuple(_vlim(graph.centerline(lane), float(graph.speed_limit_mps[lane])) for lane in range(graph.num_lanes))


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


def speed_cap(vlim: np.ndarray, branches: list[tuple[float, float]]) -> np.ndarray:
    """(G,) cap on the DS_M grid: before each branch's commit point (branch - D_COMMIT_M) the driver looks ahead
    only to that branch, where the cap is the slowest option's entry speed; `branches`: sorted (station, speed)."""
    branch_m = np.array([b[0] for b in branches], dtype=np.float64)
    branch_v = np.array([b[1] for b in branches], dtype=np.float64)
    return _speed_cap(np.ascontiguousarray(vlim, dtype=np.float64), branch_m, branch_v)


@numba.njit(cache=True)
def _speed_cap(vlim, branch_m, branch_v):  # pragma: no cover - compiled
    """Kernel of `speed_cap`: per look-ahead window, a backward pass of min(vlim^2 + 2 b s) with the terminal."""
    g, nb = len(vlim), len(branch_m)
    cap = np.empty(g)
    lo = 0
    for j in range(nb + 1):
        h = branch_m[j] if j < nb else (g - 1) * DS_M + D_COMMIT_M
        v_end = branch_v[j] if j < nb else 1e3
        commit = min(g, max(lo, int(np.ceil((h - D_COMMIT_M) / DS_M))))
        if commit <= lo:
            continue
        hi = min(g, int(h / DS_M) + 1)
        best = v_end * v_end + 2.0 * B_PLAN_MPS2 * h
        for i in range(hi - 1, lo - 1, -1):
            s = i * DS_M
            q = vlim[i] * vlim[i] + 2.0 * B_PLAN_MPS2 * s
            best = min(best, q)
            if i < commit:
                cap[i] = np.sqrt(max(best - 2.0 * B_PLAN_MPS2 * s, 0.0))
        lo = commit
    return cap


@lru_cache(maxsize=4096)
def build_path(graph: LaneGraph, route: Route) -> RoutePath:
    """The route's geometry and speed caps on a DS_M grid (cached per process), extended straight beyond its
    end by END_EXTENSION_M, or DEAD_END_EXTENSION_M where its last lane leads nowhere."""
    elements = [_element(graph, lane, via) for lane, via in route.elements]
    starts = np.concatenate([[0.0], np.cumsum([e[2][-1] for e in elements])])
    pts = np.concatenate([elements[0][0], *(e[0][1:] for e in elements[1:])])
    vl = np.concatenate([elements[0][1], *(e[1][1:] for e in elements[1:])])
    s = np.concatenate(
        [elements[0][2], *(e[2][1:] + start for e, start in zip(elements[1:], starts[1:], strict=False))]
    )
    dead_end = not graph.moves[route.elements[-1][0]]
    total = float(s[-1]) + (DEAD_END_EXTENSION_M if dead_end else END_EXTENSION_M)
    grid = np.arange(0.0, total + DS_M, DS_M)
    xy = np.stack([np.interp(grid, s, pts[:, 0]), np.interp(grid, s, pts[:, 1])], axis=1)
    end_heading = geometry.heading(pts, at_end=True)
    beyond = grid > s[-1]
    xy[beyond] = pts[-1] + (grid[beyond] - s[-1])[:, None] * np.array([np.cos(end_heading), np.sin(end_heading)])
    vlim = np.interp(grid, s, vl)
    entry = entry_speeds(graph)
    branches = [
        (float(starts[k]), min(float(entry[m.via_lane]) for m in graph.moves[route.elements[k - 1][0]]))
        for k, _, _, _ in route.decisions
    ]
    stop_m, active_m = np.inf, np.inf
    for k, (lane, _) in enumerate(route.elements):
        if graph.stop_at_end[lane] and k + 1 < len(starts):
            stop_m = float(starts[k + 1])
            active_m = max(stop_m - D_STOP_M, float(starts[k]) - D_COMMIT_M)
            break
    d = np.diff(xy, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    return RoutePath(xy, np.append(heading, heading[-1]), speed_cap(vlim, branches), starts, stop_m, active_m)
