"""Where targets are placed: near decisions whose options part ways in direction (turns), as in real traffic.

`turn_spread_deg` looks at the past alone (the routes still compatible with the committed elements and their
stated probabilities), so re-placing a target until it holds leaves the futures given the past unaffected: it
only shapes which pasts are recorded, as the selection of interesting scenes does in real data sets.
"""

from __future__ import annotations

import numpy as np

from dtnt_pipeline.synth.agents import Agent
from dtnt_pipeline.synth.lanegraph import LaneGraph
from dtnt_pipeline.synth.modes import MIN_SHARE
from dtnt_pipeline.synth.paths import RoutePath
from dtnt_pipeline.synth.routes import DS_M
from dtnt_pipeline.synth.simulate import conditional_routes

TURN_SEEK_SHARE = 0.8  # share of scenarios that re-place their target until a turn lies ahead
TURN_SEEK_TRIES = 16
TURN_MIN_DEG = 35.0
REACH_SHARES = (0.6, 0.9)  # the stations (share of the horizon's reach at the current speed) looked at


def has_turns(graph: LaneGraph) -> bool:
    """Whether `graph` has a decision other than a lane change (where turn seeking can succeed)."""
    return any(len(m) > 1 and not b.startswith("lane_change") for m, b in zip(graph.moves, graph.branch, strict=True))


def turn_spread_deg(graph: LaneGraph, agent: Agent, s_now_m: float, reach_m: float) -> float:
    """Largest bearing difference (degrees) from the agent's position at `s_now_m` to the points `reach_m`
    further along its compatible routes of probability >= MIN_SHARE (routes grouped by their position there)."""
    cand, probs, _ = conditional_routes(graph, agent, s_now_m)
    origin = _at(agent.path(graph, agent.star), s_now_m)
    best = 0.0
    for share in REACH_SHARES:
        pts, weights = [], []
        for route, p in zip(cand.tolist(), probs.tolist(), strict=True):
            pts.append(_at(agent.path(graph, route), s_now_m + share * reach_m))
            weights.append(p)
        best = max(best, _spread(np.array(pts), np.array(weights), origin))
    return best


def _at(path: RoutePath, s_m: float) -> np.ndarray:
    """(2,) the grid point of `path` nearest station `s_m` (clipped to the path)."""
    return np.asarray(path.xy_m[int(np.clip(round(s_m / DS_M), 0, len(path.xy_m) - 1))], float)


def _spread(points: np.ndarray, weights: np.ndarray, origin: np.ndarray) -> float:
    """Largest bearing difference between point groups (points within 2 m pooled) of weight >= MIN_SHARE."""
    near = np.linalg.norm(points[:, None] - points[None], axis=2) <= 2.0
    mass = near.astype(float) @ weights
    keep = points[mass >= MIN_SHARE]
    if len(keep) < 2:
        return 0.0
    v = keep - origin
    b = np.arctan2(v[:, 1], v[:, 0])
    return float(np.degrees(np.abs((b[:, None] - b[None] + np.pi) % (2 * np.pi) - np.pi).max()))
