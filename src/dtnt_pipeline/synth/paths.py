"""Route geometry on a station grid: positions, headings and speed caps an agent driving the route uses.

Every route element (a lane, or a lane change blended from a successor into its neighbour) is stored once
per graph in an `ElementTable`; a route's path is assembled from it by a numba kernel. Speed caps look
ahead only as far as the next decision not yet committed (see `speed_cap`), so an agent's motion never
reveals a choice before it is taken.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np

from dtnt_pipeline.synth import geometry
from dtnt_pipeline.synth.lanegraph import LaneGraph
from dtnt_pipeline.synth.routes import (
    B_PLAN_MPS2,
    D_COMMIT_M,
    D_STOP_M,
    DEAD_END_EXTENSION_M,
    DS_M,
    END_EXTENSION_M,
    Route,
    entry_speeds,
    lane_limits,
    vlim_of,
)


@dataclass(frozen=True)
class RoutePath:
    """A route's geometry on a DS_M grid of G points.

    xy_m: (G, 2) world points; heading_rad: (G,) direction from each point to the next; vcap_mps: (G,) the
    speed cap at each station (curves, speed limits, look-ahead limited to committed decisions); starts_m:
    (E + 1,) station of each element start and of the route end; stop_m: station of the first stop line
    (inf: none); stop_active_m: station from which that stop line shapes motion.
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


@dataclass(frozen=True)
class ElementTable:
    """Every route element of a graph in CSR layout: element i is rows offsets[i]:offsets[i+1] of points_m
    (n, 2), vlim_mps (n,) and s_m (n,) (arc length from the element start); lengths_m (E,); index maps
    (lane, via) to i."""

    index: dict[tuple[int, int], int]
    offsets: np.ndarray
    points_m: np.ndarray
    vlim_mps: np.ndarray
    s_m: np.ndarray
    lengths_m: np.ndarray


def _blend(graph: LaneGraph, lane: int, via: int) -> np.ndarray:
    """(n, 2) lane change from successor `via` into its neighbour `lane`: smoothstep over via's length."""
    a = graph.centerline(via)
    b = geometry.resample(graph.centerline(lane), count=len(a))
    u = np.linspace(0.0, 1.0, len(a))[:, None]
    w = u * u * (3.0 - 2.0 * u)
    return (1.0 - w) * a + w * b


@lru_cache(maxsize=256)
def element_table(graph: LaneGraph) -> ElementTable:
    """The element table of `graph` (cached per process): its lanes, then every lane-change blend."""
    keys = [(lane, lane) for lane in range(graph.num_lanes)]
    keys += sorted({(m.to_lane, m.via_lane) for moves in graph.moves for m in moves if m.to_lane != m.via_lane})
    limits = lane_limits(graph)
    points, vlims = [], []
    for lane, via in keys:
        pts = graph.centerline(lane) if lane == via else _blend(graph, lane, via)
        points.append(pts)
        vlims.append(limits[lane] if lane == via else vlim_of(pts, float(graph.speed_limit_mps[lane])))
    arcs = [geometry.arc_length(p) for p in points]
    offsets = np.zeros(len(keys) + 1, dtype=np.int64)
    np.cumsum([len(p) for p in points], out=offsets[1:])
    return ElementTable(
        index={key: i for i, key in enumerate(keys)},
        offsets=offsets,
        points_m=np.concatenate(points),
        vlim_mps=np.concatenate(vlims),
        s_m=np.concatenate(arcs),
        lengths_m=np.array([a[-1] for a in arcs]),
    )


@numba.njit(cache=True)
def _assemble(ids, offsets, points, vlim, s_el, lengths, extension):  # pragma: no cover - compiled
    """Kernel of `build_path`: (xy (G, 2), heading (G,), vlim (G,)) of the elements `ids` on the DS_M grid,
    extended straight for `extension` metres past the route end."""
    route_len = 0.0
    for e in ids:
        route_len += lengths[e]
    g = int(np.floor((route_len + extension) / DS_M)) + 1
    xy, vl = np.empty((g, 2)), np.empty(g)
    k, j, base = 0, offsets[ids[0]], 0.0  # element index, point row, station of the element start
    last = offsets[ids[-1] + 1] - 1
    ex, ey = points[last, 0] - points[last - 1, 0], points[last, 1] - points[last - 1, 1]
    norm = np.hypot(ex, ey)
    ex, ey = ex / norm, ey / norm
    for i in range(g):
        st = i * DS_M
        if st >= route_len:
            xy[i, 0] = points[last, 0] + (st - route_len) * ex
            xy[i, 1] = points[last, 1] + (st - route_len) * ey
            vl[i] = vlim[last]
            continue
        while True:  # advance to the segment [j, j + 1] of element k holding station st
            e = ids[k]
            if j + 1 < offsets[e + 1] and base + s_el[j + 1] < st:
                j += 1
            elif j + 1 >= offsets[e + 1] and k + 1 < len(ids):
                base += lengths[e]
                k += 1
                j = offsets[ids[k]]
            else:
                break
        j1 = min(j + 1, offsets[ids[k] + 1] - 1)
        span = s_el[j1] - s_el[j]
        f = (st - base - s_el[j]) / span if span > 0 else 0.0
        f = min(max(f, 0.0), 1.0)
        xy[i, 0] = points[j, 0] + f * (points[j1, 0] - points[j, 0])
        xy[i, 1] = points[j, 1] + f * (points[j1, 1] - points[j, 1])
        vl[i] = vlim[j] + f * (vlim[j1] - vlim[j])
    heading = np.empty(g)
    for i in range(g - 1):
        heading[i] = np.arctan2(xy[i + 1, 1] - xy[i, 1], xy[i + 1, 0] - xy[i, 0])
    heading[g - 1] = heading[g - 2] if g > 1 else np.arctan2(ey, ex)
    return xy, heading, vl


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
            best = min(best, vlim[i] * vlim[i] + 2.0 * B_PLAN_MPS2 * s)
            if i < commit:
                cap[i] = np.sqrt(max(best - 2.0 * B_PLAN_MPS2 * s, 0.0))
        lo = commit
    return cap


def _stop_line(graph: LaneGraph, route: Route, starts: np.ndarray) -> tuple[float, float]:
    """(station of the route's first stop line, station from which it shapes motion); inf where none."""
    for k, (lane, _) in enumerate(route.elements):
        if graph.stop_at_end[lane]:
            stop = float(starts[k + 1])
            return stop, max(stop - D_STOP_M, float(starts[k]) - D_COMMIT_M)
    return np.inf, np.inf


@lru_cache(maxsize=4096)
def build_path(graph: LaneGraph, route: Route) -> RoutePath:
    """The route's geometry and speed caps on a DS_M grid (cached per process), extended straight beyond its
    end by END_EXTENSION_M, or DEAD_END_EXTENSION_M where its last lane leads nowhere."""
    table = element_table(graph)
    ids = np.array([table.index[el] for el in route.elements], dtype=np.int64)
    dead_end = not graph.moves[route.elements[-1][0]]
    extension = DEAD_END_EXTENSION_M if dead_end else END_EXTENSION_M
    xy, heading, vlim = _assemble(ids, table.offsets, table.points_m, table.vlim_mps, table.s_m, table.lengths_m,
                                  extension)  # fmt: skip
    starts = np.concatenate([[0.0], np.cumsum(table.lengths_m[ids])])
    entry = entry_speeds(graph)
    branches = [
        (float(starts[k]), min(float(entry[m.via_lane]) for m in graph.moves[route.elements[k - 1][0]]))
        for k, _, _, _ in route.decisions
    ]
    stop_m, active_m = _stop_line(graph, route, starts)
    return RoutePath(xy, heading, speed_cap(vlim, branches), starts, stop_m, active_m)
