"""Physical bounds on a read `Scenario`, checked before anything is written (every format).

A value outside the bounds is never cast into a float32 column: a row (one state of a track) outside them is
marked invalid, a track moving faster than MAX_SPEED_MPS is dropped, a map polyline with a point outside them
is dropped, each with a warning; a target outside them skips its sample with a reason (`target_errors`).

Bounds (generous: the real samples stay far inside them, see tests/e2e/test_bad_inputs.py):
- coordinates finite, |x|, |y| <= MAX_ABS_COORD_M, and within MAP_MARGIN_M of the map's bounding box;
- speed between consecutive valid states <= MAX_SPEED_MPS, a given velocity <= MAX_SPEED_MPS;
- a given heading finite (where the dataset has headings) and |heading| <= MAX_ABS_HEADING_RAD.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.raw.scenario import MapPolylines, Scenario, Tracks

MAX_ABS_COORD_M = 1.0e7  # float32 keeps 1 m resolution up to ~1.6e7
MAP_MARGIN_M = 200_000.0  # a whole scenario far off its map is "no_lanes", not out of bounds
MAX_SPEED_MPS = 200.0  # the real samples' fastest (tracking noise of an Argoverse 1 OTHERS track): 93 m/s
MAX_ABS_HEADING_RAD = 4 * np.pi
OUT_OF_BOUNDS = "out_of_bounds"
# Scenario.extra key: (MapPolylines, bounds) of a map shared by many scenarios (an Argoverse 1 city) that
# `clean_map_bounds` found clean once, when it was loaded; check_scenario then skips re-checking its points
CHECKED_MAP = "checked_map"


@dataclass(frozen=True)
class Checked:
    """A scenario with its out-of-bounds parts dropped, and the targets (track rows) that must be skipped."""

    scenario: Scenario
    target_errors: dict[int, InputError]


def _num(value: float) -> str:
    """A plain number for a message (no np.float64(...))."""
    return f"{float(value):.6g}"


def map_bounds(polylines: MapPolylines) -> tuple[np.ndarray, np.ndarray] | None:
    """(lo, hi) of the finite map points widened by MAP_MARGIN_M, or None for a map without points."""
    points = polylines.points_m
    ok = point_ok(points, None)
    if not ok.any():
        return None
    # per column, no row mask: an axis-0 reduction or a boolean row index of an (N, 2) array is ~100x slower
    x, y = points[:, 0], points[:, 1]
    lo = np.array([np.where(ok, x, np.inf).min(), np.where(ok, y, np.inf).min()])
    hi = np.array([np.where(ok, x, -np.inf).max(), np.where(ok, y, -np.inf).max()])
    return lo - MAP_MARGIN_M, hi + MAP_MARGIN_M


def clean_map_bounds(polylines: MapPolylines) -> tuple[np.ndarray, np.ndarray] | None:
    """`map_bounds` of a map whose every point is in bounds (finite, within MAX_ABS_COORD_M), else None (also
    for a map without polylines): what check_scenario finds for it, computed once for a map many scenarios
    share, whose ~10^5 points each scenario would otherwise check again."""
    if polylines.num_polylines == 0 or not point_ok(polylines.points_m, None).all():
        return None
    return map_bounds(polylines)


def point_ok(points: np.ndarray, bounds: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """(...,) bool for (..., 2) points: finite, within MAX_ABS_COORD_M and (with `bounds`) inside the box."""
    x, y = points[..., 0], points[..., 1]
    with np.errstate(invalid="ignore"):
        ok = (np.abs(x) <= MAX_ABS_COORD_M) & (np.abs(y) <= MAX_ABS_COORD_M)  # False for NaN, inf
        if bounds is not None:
            (x0, y0), (x1, y1) = bounds
            ok &= (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    return ok


def step_speeds(positions_m: np.ndarray, valid: np.ndarray, times_s: np.ndarray) -> np.ndarray:
    """(A,) the highest speed (m/s) between consecutive valid states of each track (0 with < 2 states).

    Two valid states at one timestamp count as infinitely fast.
    """
    num_tracks, num_steps = valid.shape
    last = np.maximum.accumulate(np.where(valid, np.arange(num_steps), -1), axis=1)
    before = np.concatenate([np.full((num_tracks, 1), -1), last[:, :-1]], axis=1)
    track, step = np.nonzero(valid & (before >= 0))
    prev = before[track, step]
    dist = np.hypot(*(positions_m[track, step] - positions_m[track, prev]).T)
    dt = times_s[step] - times_s[prev]
    with np.errstate(divide="ignore", invalid="ignore"):
        speeds = np.where(dt > 0, dist / np.where(dt > 0, dt, 1.0), np.inf)
    fastest = np.zeros(num_tracks)
    np.maximum.at(fastest, track, speeds)
    return fastest


def _target_problem(tracks: Tracks, row: int, bad_state: np.ndarray, fastest: float, has_headings: bool) -> str | None:
    track = tracks.track_ids[row]
    valid = tracks.valid[row]
    if bad_state[row].any():
        step = int(np.flatnonzero(bad_state[row])[0])
        x, y = tracks.positions_m[row, step]
        return (
            f"target {track} has a position outside the physical bounds at step {step} (x={_num(x)}, y={_num(y)} m; "
            f"|x|, |y| <= {MAX_ABS_COORD_M:.0e} m and within {MAP_MARGIN_M:.0f} m of the map)"
        )
    if fastest > MAX_SPEED_MPS:
        return f"target {track} moves at {_num(fastest)} m/s between two states (at most {MAX_SPEED_MPS:.0f} m/s)"
    heading = tracks.headings_rad[row][valid]
    if has_headings and not np.all(np.isfinite(heading)):
        return f"target {track} has a non-finite heading at a valid state"
    if np.any(np.abs(heading[np.isfinite(heading)]) > MAX_ABS_HEADING_RAD):
        return f"target {track} has a heading beyond {MAX_ABS_HEADING_RAD:.4g} rad"
    velocity = tracks.velocities_mps[row][valid]
    given = np.all(np.isfinite(velocity), axis=1)
    if np.any(np.hypot(*velocity[given].T) > MAX_SPEED_MPS) if given.any() else False:
        return f"target {track} has a velocity above {MAX_SPEED_MPS:.0f} m/s"
    return None


def _drop_states(tracks: Tracks, drop: np.ndarray) -> Tracks:
    """`tracks` with the states `drop` (A, T) marked invalid and set to NaN."""
    positions = np.where(drop[..., None], np.nan, tracks.positions_m)
    return dataclasses.replace(
        tracks,
        positions_m=positions,
        valid=tracks.valid & ~drop,
        headings_rad=np.where(drop, np.nan, tracks.headings_rad),
        velocities_mps=np.where(drop[..., None], np.nan, tracks.velocities_mps),
    )


def _check_map(scenario: Scenario, warnings: list[tuple[str, str]]) -> Scenario:
    polylines = scenario.map_polylines
    if polylines.num_polylines == 0:
        return scenario
    bad_point = ~point_ok(polylines.points_m, None)
    if not bad_point.any():
        return scenario
    lengths = np.diff(polylines.offsets)
    owner = np.repeat(np.arange(polylines.num_polylines), lengths)
    bad = np.zeros(polylines.num_polylines, dtype=bool)
    bad[owner[bad_point]] = True
    warnings.append(
        (
            OUT_OF_BOUNDS,
            f"{scenario.source_path}: {int(bad.sum())} map polyline(s) with a point that is not finite or beyond "
            f"{MAX_ABS_COORD_M:.0e} m were dropped (e.g. {polylines.ids[np.flatnonzero(bad)[0]]})",
        )
    )
    return dataclasses.replace(scenario, map_polylines=polylines.subset(np.flatnonzero(~bad)), map_index=None)


def check_scenario(scenario: Scenario) -> Checked:
    """Drop the out-of-bounds parts of `scenario` (warnings appended to extra["warnings"]); see the module doc."""
    warnings: list[tuple[str, str]] = list(scenario.extra.get("warnings", []))  # type: ignore[call-overload]
    checked = scenario.extra.get(CHECKED_MAP)
    if isinstance(checked, tuple) and checked[0] is scenario.map_polylines:
        bounds: tuple[np.ndarray, np.ndarray] | None = checked[1]  # the map was clean when loaded
    else:
        scenario = _check_map(scenario, warnings)
        bounds = map_bounds(scenario.map_polylines)
    tracks = scenario.tracks
    bad_state = tracks.valid & ~point_ok(tracks.positions_m, bounds)
    has_headings = bool(np.isfinite(tracks.headings_rad[tracks.valid]).any())
    fastest = step_speeds(
        np.where(bad_state[..., None], np.nan, tracks.positions_m), tracks.valid & ~bad_state, tracks.timestamps_s
    )
    targets = {int(t) for t in scenario.target_indices}
    errors: dict[int, InputError] = {}
    for row in sorted(targets):
        problem = _target_problem(tracks, row, bad_state, fastest[row], has_headings)
        if problem is not None:
            errors[row] = InputError(
                OUT_OF_BOUNDS, f"{scenario.source_path}: {problem}", scenario_id=scenario.scenario_id
            )
    others = np.ones(tracks.num_tracks, dtype=bool)
    others[list(targets)] = False
    drop = bad_state & others[:, None]
    if drop.any():
        warnings.append(
            (
                OUT_OF_BOUNDS,
                f"{scenario.source_path}: {int(drop.sum())} state(s) of other tracks outside "
                "the physical bounds (not finite, too far from the map) were dropped",
            )
        )
    fast = others & (fastest > MAX_SPEED_MPS)
    if fast.any():
        warnings.append(
            (
                OUT_OF_BOUNDS,
                f"{scenario.source_path}: {int(fast.sum())} other track(s) moving faster than "
                f"{MAX_SPEED_MPS:.0f} m/s were dropped (e.g. {tracks.track_ids[np.flatnonzero(fast)[0]]})",
            )
        )
        drop = drop | (fast[:, None] & tracks.valid)
    if drop.any():
        tracks = _drop_states(tracks, drop)
    extra = {**scenario.extra, "warnings": warnings}
    return Checked(dataclasses.replace(scenario, tracks=tracks, extra=extra), errors)
