"""Argoverse 1 driveable-area rasters, for the leaderboard's drivable area compliance (DAC).

The full Argoverse 1 map files hold, per city, ``<CITY>_<id>_driveable_area_mat_2019_05_28.npy`` (an (H, W)
image, 1 on the driveable area, one cell per metre) and ``<CITY>_<id>_npyimage_to_city_se2_2019_05_28.npy``
(a 3 x 3 SE(2) matrix), the names argoverse-api's ``ArgoverseMap`` loads. The matrix may also be a text file
``..._npyimage_to_city_se2_2019_05_28.txt`` (read with ``numpy.loadtxt``). The public forecasting sample ships
only the vector maps, so DAC is not available there. How a point is looked up: `metrics.argoverse1`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dtnt_pipeline.errors import StageError

RASTER_SUFFIX = "_driveable_area_mat_2019_05_28.npy"
SE2_SUFFIXES = ("_npyimage_to_city_se2_2019_05_28.npy", "_npyimage_to_city_se2_2019_05_28.txt")
RASTER_PATTERN = re.compile(r"^(?P<city>.+)_(?P<number>\d+)" + re.escape(RASTER_SUFFIX) + "$")


@dataclass(frozen=True)
class DriveableRaster:
    """One city's raster (memory-mapped) and its 3 x 3 city-to-image matrix as stored."""

    city: str
    raster: np.ndarray  # (H, W), 1 where driveable
    city_to_image: np.ndarray  # (3, 3) float64
    path: Path


def raster_paths(map_dir: Path) -> dict[str, tuple[Path, Path | None]]:
    """City -> (raster file, its SE(2) file or None) for every driveable-area raster in ``map_dir``."""
    found: dict[str, tuple[Path, Path | None]] = {}
    for path in sorted(Path(map_dir).glob("*" + RASTER_SUFFIX)):
        match = RASTER_PATTERN.match(path.name)
        if match is None:
            continue
        stem = f"{match.group('city')}_{match.group('number')}"
        se2 = next((path.with_name(stem + s) for s in SE2_SUFFIXES if path.with_name(stem + s).is_file()), None)
        found.setdefault(match.group("city"), (path, se2))
    return found


def _load_se2(path: Path) -> np.ndarray:
    try:
        matrix = np.loadtxt(path) if path.suffix == ".txt" else np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        message = f"{path}: cannot read the SE(2) matrix ({exc}); restore it from the Argoverse 1 map files"
        raise StageError(message) from exc
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.shape != (3, 3) or not np.isfinite(matrix).all():
        raise StageError(f"{path}: expected a finite 3 x 3 SE(2) matrix, got shape {matrix.shape}")
    return matrix


def load_raster(city: str, raster_path: Path, se2_path: Path | None) -> DriveableRaster:
    """One city's raster; StageError naming the file when it is unreadable, not 2-D, or lacks its matrix."""
    if se2_path is None:
        raise StageError(
            f"{raster_path} has no {city}_<id>{SE2_SUFFIXES[0]} beside it; copy both files of the Argoverse 1 "
            "map files, or remove the raster to evaluate without DAC"
        )
    try:
        raster = np.load(raster_path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise StageError(f"{raster_path}: cannot read the driveable-area raster ({exc})") from exc
    if raster.ndim != 2:
        raise StageError(f"{raster_path}: expected a 2-D driveable-area raster, got shape {raster.shape}")
    return DriveableRaster(city=city, raster=raster, city_to_image=_load_se2(se2_path), path=raster_path)


def load_rasters(map_dir: Path, cities: set[str]) -> tuple[dict[str, DriveableRaster], list[str]]:
    """The rasters of ``cities`` found in ``map_dir`` and the cities without one (sorted)."""
    paths = raster_paths(map_dir)
    loaded = {city: load_raster(city, *paths[city]) for city in sorted(cities) if city in paths}
    return loaded, sorted(cities - set(loaded))
