"""`dtnt evaluate`'s Argoverse 1 columns: p-minADE, p-minFDE, p-MR, brier-minADE and DAC in each kK section.

The formulas are `metrics.argoverse1`'s (argoverse-api's); the rasters are read by `raw.argoverse1_raster` from
the map directory (``--map-dir`` of evaluate, else the ``map_dir`` the vectors manifest recorded).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dtnt_pipeline.metrics.argoverse1 import (
    PROBABILISTIC_KEYS,
    drivable_area_compliance,
    mean_over,
    probabilistic_metrics,
)
from dtnt_pipeline.raw.argoverse1_raster import RASTER_SUFFIX, load_rasters

NO_RASTER = "not available: no driveable-area raster in MAP_DIR"


@dataclass(frozen=True)
class DacInputs:
    """What DAC needs: world-frame trajectories (B, K, T, 2), present (B, K), cities (B,), the rasters."""

    trajectories_m: np.ndarray
    present: np.ndarray
    cities: np.ndarray
    rasters: dict[str, tuple[np.ndarray, np.ndarray]]


def dac_inputs(
    map_dir: Path | None, world: np.ndarray, probs: np.ndarray, cities: np.ndarray
) -> tuple[DacInputs | None, str]:
    """The DAC inputs, or None and the sentence saying why DAC is not available; the second item is the
    map directory the rasters came from when they are available."""
    if map_dir is None:
        return None, f"{NO_RASTER} (the vectors manifest records no map_dir; pass --map-dir)"
    wanted = {str(c) for c in cities}
    loaded, missing = load_rasters(Path(map_dir), wanted)
    if missing:
        names = ", ".join(f"{c}_<id>{RASTER_SUFFIX}" for c in missing)
        return None, f"{NO_RASTER} ({map_dir} lacks {names})"
    present = np.isfinite(probs) & np.isfinite(world).all(axis=(2, 3))
    rasters = {city: (r.raster, r.city_to_image) for city, r in loaded.items()}
    return DacInputs(world, present, np.asarray(cities, dtype=object), rasters), str(map_dir)


def argoverse1_columns(per_sample: dict[str, np.ndarray], dac: DacInputs | None, k: int) -> dict[str, Any]:
    """p-minADE, p-minFDE, p-MR, brier-minADE (means over the evaluated samples) and DAC (None without rasters)."""
    evaluated = np.asarray(per_sample["evaluated"], dtype=bool)
    weighted = probabilistic_metrics(per_sample)
    columns: dict[str, Any] = {key: mean_over(weighted[key], evaluated) for key in PROBABILISTIC_KEYS}
    if dac is None:
        columns["DAC"] = None
    else:
        per = drivable_area_compliance(dac.trajectories_m, dac.present, dac.cities, dac.rasters, k=k)
        columns["DAC"] = mean_over(per, evaluated)
    return columns
