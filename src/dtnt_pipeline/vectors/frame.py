"""The normalised frame: origin at the target's last observed position, target heading along +y.

``normalised = R(theta_rad) @ (world - origin)`` with ``R(t) = [[cos t, -sin t], [sin t, cos t]]`` and
``theta_rad = pi / 2 - heading_rad`` (heading measured from the world +x axis).
"""

from __future__ import annotations

import numpy as np

MIN_HEADING_DISPLACEMENT_M = 0.2
HEADING_WINDOW_STEPS = 5


def rotation(theta_rad: float) -> np.ndarray:
    """(2, 2) rotation matrix R(theta)."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s], [s, c]], dtype=np.float64)


def to_normalised(points: np.ndarray, origin_x_m: float, origin_y_m: float, theta_rad: float) -> np.ndarray:
    """World (..., 2) points -> normalised (..., 2) points (float64)."""
    pts = np.asarray(points, dtype=np.float64)
    shifted = pts - np.array([origin_x_m, origin_y_m])
    return shifted @ rotation(theta_rad).T


def to_world(points: np.ndarray, origin_x_m: float, origin_y_m: float, theta_rad: float) -> np.ndarray:
    """Normalised (..., 2) points -> world (..., 2) points; the inverse of `to_normalised`."""
    pts = np.asarray(points, dtype=np.float64)
    return pts @ rotation(theta_rad) + np.array([origin_x_m, origin_y_m])


def theta_for_heading(heading_rad: float) -> float:
    """The rotation that maps a world heading onto +y."""
    return float(np.pi / 2 - heading_rad)


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


def estimate_heading(history_m: np.ndarray, valid: np.ndarray) -> float:
    """Heading (rad from +x) from the last observed displacements of a (T, 2) track.

    Uses the mean displacement over the last HEADING_WINDOW_STEPS valid steps; when the target moved less than
    MIN_HEADING_DISPLACEMENT_M there, the whole valid history; a stationary target gets pi / 2 (theta = 0).
    """
    points = np.asarray(history_m, dtype=np.float64)[np.asarray(valid, dtype=bool)]
    if len(points) < 2:
        return float(np.pi / 2)
    for start in (max(0, len(points) - 1 - HEADING_WINDOW_STEPS), 0):
        delta = points[-1] - points[start]
        if np.hypot(delta[0], delta[1]) >= MIN_HEADING_DISPLACEMENT_M:
            return float(np.arctan2(delta[1], delta[0]))
    return float(np.pi / 2)
