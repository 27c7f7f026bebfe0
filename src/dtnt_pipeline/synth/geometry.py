"""Planar polyline helpers for the road-network generators (all arrays float64 metres, angles radians)."""

from __future__ import annotations

import itertools

import numpy as np


def arc_length(points: np.ndarray) -> np.ndarray:
    """(n,) cumulative arc length of an (n, 2) polyline, starting at 0."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample(points: np.ndarray, spacing_m: float | None = None, count: int | None = None) -> np.ndarray:
    """An (n, 2) polyline resampled at equal arc-length steps: `count` points, or about `spacing_m` apart."""
    s = arc_length(points)
    if count is None:
        count = max(2, int(np.ceil(s[-1] / float(spacing_m or 1.0))) + 1)
    t = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1)


def tangents(points: np.ndarray) -> np.ndarray:
    """(n, 2) unit tangents of an (n, 2) polyline (central differences, one-sided at the ends)."""
    d = np.gradient(points, axis=0)
    return d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]


def normals(points: np.ndarray) -> np.ndarray:
    """(n, 2) unit left normals (tangent rotated +90 degrees)."""
    t = tangents(points)
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def offset(points: np.ndarray, lateral_m: float) -> np.ndarray:
    """The (n, 2) polyline shifted `lateral_m` to its left (negative: to its right)."""
    return points + lateral_m * normals(points)


def heading(points: np.ndarray, at_end: bool = False) -> float:
    """Heading (rad from +x) at the start (or end) of an (n, 2) polyline."""
    d = points[-1] - points[-2] if at_end else points[1] - points[0]
    return float(np.arctan2(d[1], d[0]))


def straight(start: np.ndarray, heading_rad: float, length_m: float, spacing_m: float = 1.0) -> np.ndarray:
    """(n, 2) straight segment from `start` along `heading_rad`."""
    n = max(2, int(np.ceil(length_m / spacing_m)) + 1)
    t = np.linspace(0.0, length_m, n)
    return np.asarray(start, float) + t[:, None] * np.array([np.cos(heading_rad), np.sin(heading_rad)])


def arc(center: np.ndarray, radius_m: float, start_rad: float, sweep_rad: float, spacing_m: float = 1.0) -> np.ndarray:
    """(n, 2) circular arc around `center` from polar angle `start_rad` sweeping `sweep_rad` (+: counter-clockwise)."""
    n = max(3, int(np.ceil(abs(sweep_rad) * radius_m / spacing_m)) + 1)
    a = start_rad + np.linspace(0.0, sweep_rad, n)
    return np.asarray(center, float) + radius_m * np.stack([np.cos(a), np.sin(a)], axis=1)


def hermite(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, spacing_m: float = 1.0) -> np.ndarray:
    """(n, 2) cubic Hermite curve from `p0` heading `h0` to `p1` heading `h1` (tangent length = chord)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    chord = float(np.hypot(*(p1 - p0)))
    m0 = chord * np.array([np.cos(h0), np.sin(h0)])
    m1 = chord * np.array([np.cos(h1), np.sin(h1)])
    t = np.linspace(0.0, 1.0, 64)[:, None]
    h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
    h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
    dense = h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1
    return resample(dense, spacing_m)


def curvature(points: np.ndarray) -> np.ndarray:
    """(n,) unsigned curvature (1/m) of an (n, 2) polyline with roughly even spacing."""
    d1 = np.gradient(points, axis=0)
    d2 = np.gradient(d1, axis=0)
    num = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    return num / np.maximum(np.hypot(d1[:, 0], d1[:, 1]) ** 3, 1e-12)


def rotate(points: np.ndarray, angle_rad: float) -> np.ndarray:
    """(..., 2) points rotated by `angle_rad` about the origin."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return points @ np.array([[c, s], [-s, c]])


def split(points: np.ndarray, max_len_m: float) -> list[np.ndarray]:
    """An (n, 2) polyline cut into consecutive pieces of equal length at most `max_len_m` (shared end points)."""
    s = arc_length(points)
    pieces = max(1, int(np.ceil(s[-1] / max_len_m - 1e-9)))
    cuts = np.linspace(0.0, s[-1], pieces + 1)
    out = []
    for a, b in itertools.pairwise(cuts):
        inner = (s > a + 1e-6) & (s < b - 1e-6)
        t = np.concatenate([[a], s[inner], [b]])
        out.append(np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1))
    return out
