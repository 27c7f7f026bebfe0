"""Multimodality of a target's future distribution, measured on its truth draws alone.

A *likely endpoint* is a point p (one of the draws' endpoints) more than MIN_DIST_M from the target's
position at "now" with at least MIN_SHARE of the draws within RADIUS_M of it. A target is *multimodal* when
two likely endpoints have bearings (seen from the target at "now") that differ by more than MIN_BEARING_DEG:
a turn against going straight, not two speeds along the same road.
"""

from __future__ import annotations

import numpy as np

MIN_SHARE = 0.1
RADIUS_M = 2.0
MIN_DIST_M = 5.0
MIN_BEARING_DEG = 25.0


def likely_endpoints(
    draws_m: np.ndarray,
    origin_m: np.ndarray,
    min_share: float = MIN_SHARE,
    radius_m: float = RADIUS_M,
    min_dist_m: float = MIN_DIST_M,
) -> np.ndarray:
    """Boolean (N,) mask of the draws (N, 2) that are likely endpoints seen from `origin_m` (2,)."""
    d = np.asarray(draws_m, float)
    if len(d) == 0:
        return np.zeros(0, dtype=bool)
    near = np.linalg.norm(d[:, None] - d[None], axis=2) <= radius_m
    far = np.linalg.norm(d - np.asarray(origin_m, float), axis=1) > min_dist_m
    return far & (near.sum(axis=1) >= min_share * len(d))


def bearing_spread_deg(draws_m: np.ndarray, origin_m: np.ndarray, **kwargs: float) -> float:
    """Largest bearing difference (degrees, 0-180) between two likely endpoints; 0 with fewer than two."""
    mask = likely_endpoints(draws_m, origin_m, **kwargs)
    if mask.sum() < 2:
        return 0.0
    v = np.asarray(draws_m, float)[mask] - np.asarray(origin_m, float)
    bearing = np.arctan2(v[:, 1], v[:, 0])
    diff = np.abs((bearing[:, None] - bearing[None] + np.pi) % (2 * np.pi) - np.pi)
    return float(np.degrees(diff.max()))


def is_multimodal(draws_m: np.ndarray, origin_m: np.ndarray, min_bearing_deg: float = MIN_BEARING_DEG) -> bool:
    """Whether two likely endpoints of `draws_m` (N, 2) differ in bearing from `origin_m` by > min_bearing_deg."""
    return bearing_spread_deg(draws_m, origin_m) > min_bearing_deg


def along_track_spread_m(draws_m: np.ndarray, draw_route: np.ndarray) -> float:
    """Standard deviation (m) of the endpoints of the draws on the most frequent route, measured along the
    principal axis of those endpoints (the speed spread at the horizon)."""
    routes, counts = np.unique(draw_route, return_counts=True)
    pts = np.asarray(draws_m, float)[draw_route == routes[int(np.argmax(counts))]]
    if len(pts) < 2:
        return 0.0
    centred = pts - pts.mean(axis=0)
    return float(np.sqrt(np.linalg.eigvalsh(centred.T @ centred / len(pts))[-1]))
