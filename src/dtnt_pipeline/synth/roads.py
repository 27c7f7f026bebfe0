"""Building blocks for layouts: two-way roads cut into lane segments, and junction connectors."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from dtnt_pipeline.raw.scenario import TurnDirection
from dtnt_pipeline.synth import geometry
from dtnt_pipeline.synth.lanegraph import LANE_WIDTH_M, GraphBuilder

SEGMENT_M = 30.0  # longest lane segment on a road


@dataclass(frozen=True)
class Road:
    """Lanes of a two-way road. fwd[j] / bwd[j]: lane indices of lane j (0 = next to the axis) in driving order."""

    fwd: tuple[tuple[int, ...], ...]
    bwd: tuple[tuple[int, ...], ...]


def _cut_indices(ref: np.ndarray, cuts_m: list[float]) -> list[int]:
    s = geometry.arc_length(ref)
    idx = sorted({0, len(ref) - 1, *(int(np.argmin(np.abs(s - c))) for c in cuts_m)})
    return idx


def even_cuts(length_m: float, seg_m: float = SEGMENT_M) -> list[float]:
    """Stations cutting a road of `length_m` into equal pieces no longer than `seg_m`."""
    pieces = max(1, int(np.ceil(length_m / seg_m - 1e-9)))
    return [length_m * k / pieces for k in range(1, pieces)]


def _direction(
    b: GraphBuilder, ref: np.ndarray, n: int, median_m: float, idx: list[int], speed: float, reverse: bool
) -> tuple[tuple[int, ...], ...]:
    lanes = []
    side = 1.0 if reverse else -1.0
    for j in range(n):
        line = geometry.offset(ref, side * (0.5 * median_m + (j + 0.5) * LANE_WIDTH_M))
        pieces = [line[a : c + 1] for a, c in itertools.pairwise(idx)]
        if reverse:
            pieces = [p[::-1] for p in pieces[::-1]]
        lanes.append(tuple(b.chain(pieces, speed)))
    for j in range(n - 1):
        for left, right in zip(lanes[j], lanes[j + 1], strict=True):
            b.neighbours(left, right)
    return tuple(lanes)


def two_way(
    b: GraphBuilder,
    ref: np.ndarray,
    n_fwd: int,
    n_bwd: int,
    speed_mps: float,
    cuts_m: list[float] | None = None,
    median_m: float = 0.0,
) -> Road:
    """Add a road along the (n, 2) reference polyline `ref` (about 1 m spacing): n_fwd lanes driving along it
    (to its right), n_bwd against it (to its left), all cut at the same stations `cuts_m` (default: even cuts)."""
    length = float(geometry.arc_length(ref)[-1])
    idx = _cut_indices(ref, even_cuts(length) if cuts_m is None else cuts_m)
    fwd = _direction(b, ref, n_fwd, median_m, idx, speed_mps, reverse=False)
    bwd = _direction(b, ref, n_bwd, median_m, idx, speed_mps, reverse=True)
    return Road(fwd, bwd)


def connector(
    b: GraphBuilder, a: int, c: int, speed_mps: float, turn: int = TurnDirection.NONE, intersection: bool = True
) -> int:
    """Add a Hermite lane from the end of lane `a` to the start of lane `c`, linked a -> new -> c."""
    pa, pc = b.lanes[a].points, b.lanes[c].points
    pts = geometry.hermite(pa[-1], geometry.heading(pa, at_end=True), pc[0], geometry.heading(pc))
    lane = b.add(pts, speed_mps, turn=turn, intersection=intersection)
    b.connect(lane, c)
    return lane


def crosswalk(center: np.ndarray, heading_rad: float, length_m: float, width_m: float = 3.0) -> np.ndarray:
    """(4, 2) rectangle centred on `center`, `length_m` long across the road whose direction is `heading_rad`."""
    along = np.array([np.cos(heading_rad), np.sin(heading_rad)]) * 0.5 * width_m
    across = np.array([-np.sin(heading_rad), np.cos(heading_rad)]) * 0.5 * length_m
    return np.stack(
        [center - along - across, center + along - across, center + along + across, center - along + across]
    )


def radial(angle_rad: float, start_m: float, length_m: float) -> np.ndarray:
    """(n, 2) reference line pointing outwards along `angle_rad`, from `start_m` to `start_m + length_m`."""
    u = np.array([np.cos(angle_rad), np.sin(angle_rad)])
    return geometry.straight(start_m * u, angle_rad, length_m)
