"""Writers of the three raw formats (Argoverse 1, Argoverse 2, Waymo) for synthetic scenarios."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dtnt_pipeline.io.atomic import INCOMPLETE_SUFFIX, naming_file

if TYPE_CHECKING:
    from dtnt_pipeline.synth.lanegraph import LaneGraph
    from dtnt_pipeline.synth.scenario import SynthScenario

MAP_CROP_RADIUS_M = 100.0


def write_file(path: Path, data: bytes) -> None:
    """Write `data` to `path` through `<name>.incomplete` and a rename (readers never see half a file;
    no fsync: generated data can be made again), creating parent directories."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + INCOMPLETE_SUFFIX)
    try:
        with naming_file(path):  # a failed write names the file (a full disk, a file size limit)
            tmp.write_bytes(data)
            os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def lanes_near(graph: LaneGraph, center_m: np.ndarray, radius_m: float) -> np.ndarray:
    """(K,) sorted indices of the lanes with a centerline point within `radius_m` of `center_m` (2,): the map
    crop written with each Argoverse 2 / Waymo scenario (their real files also hold the area around it)."""
    d = np.hypot(*(graph.points_m - np.asarray(center_m, float)).T)
    near = np.maximum.reduceat((d <= radius_m).astype(np.int8), graph.offsets[:-1]) > 0
    return np.flatnonzero(near)


def crop_center(synth: SynthScenario) -> np.ndarray:
    """(2,) the target's position at the last observed step: the centre of the written map crop."""
    sc = synth.scenario
    return np.asarray(sc.tracks.positions_m[0, sc.num_observed_steps - 1], float)
