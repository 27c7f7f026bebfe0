"""Pedestrians: walkers crossing at crosswalks or walking along a sidewalk near the target.

They are background only: they start after the vehicles are simulated (from the scenario generator's
stream), nobody reacts to them, and they never change the target's future distribution.
"""

from __future__ import annotations

import numpy as np

from dtnt_pipeline.synth import geometry
from dtnt_pipeline.synth.lanegraph import LaneGraph
from dtnt_pipeline.synth.naming import TimeBase

PEDESTRIAN_PROB = 0.4  # share of scenarios with pedestrians
MAX_PEDESTRIANS = 3
WALK_MPS = (0.8, 1.6)
SIDEWALK_OFFSET_M = 3.0  # beyond the lane edge
NEAR_M = 60.0
SIZE_M = (0.6, 0.6)


def _crossing(graph: LaneGraph, near: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
    quads = [q for q in graph.crosswalks if np.hypot(*(q.mean(axis=0) - near)) < NEAR_M]
    if not quads:
        return None
    quad = quads[int(rng.integers(len(quads)))]
    a, b = 0.5 * (quad[0] + quad[1]), 0.5 * (quad[3] + quad[2])
    if rng.random() < 0.5:
        a, b = b, a
    return a, float(np.arctan2(*(b - a)[::-1]))


def _sidewalk(graph: LaneGraph, near: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    d = np.hypot(*(graph.points_m - near).T)
    candidates = np.flatnonzero(d < NEAR_M)
    point = int(candidates[int(rng.integers(len(candidates)))]) if len(candidates) else int(np.argmin(d))
    lane = int(np.searchsorted(graph.offsets, point, side="right")) - 1
    line = graph.centerline(lane)
    k = min(point - int(graph.offsets[lane]), len(line) - 2)
    h = geometry.heading(line[k : k + 2])
    side = -(0.5 * graph.width_m[lane] + SIDEWALK_OFFSET_M)
    start = line[k] + side * np.array([-np.sin(h), np.cos(h)])
    return start, h + (np.pi if rng.random() < 0.5 else 0.0)


def walkers(graph: LaneGraph, tb: TimeBase, near_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(P, T, 2) positions (m, noise-free) of 0..MAX_PEDESTRIANS pedestrians near `near_m` (2,): crossing at a
    crosswalk (where one is near, 60% of them) or walking along a sidewalk, at a steady pace with a slowly
    drifting heading."""
    if rng.random() >= PEDESTRIAN_PROB:
        return np.zeros((0, tb.num_steps, 2))
    out = []
    for _ in range(int(rng.integers(1, MAX_PEDESTRIANS + 1))):
        crossing = _crossing(graph, near_m, rng) if rng.random() < 0.6 else None
        start, heading = crossing if crossing is not None else _sidewalk(graph, near_m, rng)
        speed = float(rng.uniform(*WALK_MPS))
        drift = heading + np.cumsum(rng.standard_normal(tb.num_steps - 1)) * 0.01
        steps = speed * tb.dt_s * np.stack([np.cos(drift), np.sin(drift)], axis=1)
        out.append(start + np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)]))
    return np.stack(out)
