"""The Argoverse 1 leaderboard's other columns: p-minADE, p-minFDE, p-MR, brier-minADE and DAC (numpy only).

Followed: argoverse/argoverse-api, ``argoverse/evaluation/eval_forecasting.py``
(``get_displacement_errors_and_miss_rate`` with ``forecasted_probabilities``, ``get_drivable_area_compliance``)
and ``argoverse/map_representation/map_api.py`` (``get_raster_layer_points_boolean``). Read, not copied.

Probability-weighted figures, per sample, from the candidate of minimum FDE among the top k by probability
(`metrics.displacement`: stable sort, top k renormalised to sum 1) with renormalised probability ``p``:

- ``p-minADE = minADE + min(-ln p, -ln 0.05)`` and ``p-minFDE = minFDE + min(-ln p, -ln 0.05)``: the penalty
  is capped at ``-ln 0.05`` (about 3.0), i.e. probabilities below LOW_PROB_THRESHOLD count as 0.05;
- ``p-MR = 1`` for a miss (minFDE > threshold), else ``1 - p``;
- ``brier-minADE = minADE + (1 - p)^2`` (brier-minFDE is in `metrics.displacement`).

Drivable area compliance (DAC): a trajectory complies when every one of its points lies on the city's
driveable-area raster; a sample's DAC is the share of its first ``min(k, number of candidates)``
trajectories that comply, in the order they are stored (argoverse-api does not sort by probability here); the
figure is the mean over samples. A point is looked up as argoverse-api does: the city coordinates rounded
to integers (numpy's half-to-even), mapped by the 3 x 3 matrix of ``*_npyimage_to_city_se2_*.npy`` (applied to
city points, as argoverse-api applies it), truncated to integers (x = column, y = row), and on the raster when
``0 < column < width`` and ``0 < row < height`` (strict: row 0 and column 0 count as off the raster) and the
cell holds exactly 1.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

LOW_PROB_THRESHOLD_FOR_METRICS = 0.05
PROBABILISTIC_KEYS = ("p-minADE", "p-minFDE", "p-MR", "brier-minADE")


def probabilistic_metrics(per_sample: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The probability-weighted per-sample figures from `displacement_metrics` output (NaN where unevaluated).

    Args:
        per_sample: `displacement_metrics`' dict: ``minADE``, ``minFDE``, ``miss`` and ``p_best`` (B,) arrays.

    Returns:
        (B,) float64 arrays under PROBABILISTIC_KEYS.
    """
    p = np.asarray(per_sample["p_best"], dtype=np.float64)
    with np.errstate(divide="ignore"):
        penalty = np.minimum(-np.log(p), -np.log(LOW_PROB_THRESHOLD_FOR_METRICS))
    miss = np.asarray(per_sample["miss"], dtype=np.float64)
    return {
        "p-minADE": np.asarray(per_sample["minADE"]) + penalty,
        "p-minFDE": np.asarray(per_sample["minFDE"]) + penalty,
        "p-MR": np.where(miss == 1.0, 1.0, 1.0 - p),  # NaN where unevaluated (p is NaN there)
        "brier-minADE": np.asarray(per_sample["minADE"]) + (1.0 - p) ** 2,
    }


def drivable_points(points_m: np.ndarray, raster: np.ndarray, city_to_image: np.ndarray) -> np.ndarray:
    """Whether each city-frame point lies on the driveable area (the lookup of the module docstring).

    Args:
        points_m: (N, 2) float city coordinates, metres.
        raster: (H, W) array, 1 where driveable.
        city_to_image: (3, 3) the ``npyimage_to_city_se2`` matrix as stored.

    Returns:
        (N,) bool.
    """
    city = np.round(np.asarray(points_m, dtype=np.float64)).astype(np.int64)
    image = (city @ city_to_image[:2, :2].T + city_to_image[:2, 2]).astype(np.int64)
    column, row = image[:, 0], image[:, 1]
    inside = (row > 0) & (row < raster.shape[0]) & (column > 0) & (column < raster.shape[1])
    values = np.zeros(len(city))
    values[inside] = raster[row[inside], column[inside]]
    return np.asarray(values == 1.0)


def drivable_area_compliance(
    trajectories_m: np.ndarray,
    present: np.ndarray,
    cities: np.ndarray,
    rasters: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    k: int,
) -> np.ndarray:
    """Per-sample DAC: the share of the first min(k, present) stored trajectories whose points are all driveable.

    Args:
        trajectories_m: (B, K, T, 2) float city (world) frame, metres; absent candidates NaN.
        present: (B, K) bool, the candidate exists (present ones come first in a row, as the file stores them).
        cities: (B,) city names, keys of ``rasters``.
        rasters: city -> (raster (H, W), city_to_image (3, 3)), as `drivable_points` takes them.
        k: the number of guesses (6 and 1 on the leaderboard).

    Returns:
        (B,) float64 in [0, 1]; NaN for a sample without a candidate.
    """
    b, num, t, _ = trajectories_m.shape
    guesses = np.minimum(k, present.sum(axis=1))
    counted = present & (np.cumsum(present, axis=1) <= k)
    on_area = np.zeros((b, num), dtype=bool)
    for city in np.unique(cities):
        rows = np.flatnonzero(cities == city)
        take = counted[rows]
        points = trajectories_m[rows][take].reshape(-1, 2)
        raster, city_to_image = rasters[str(city)]
        complies = drivable_points(points, raster, city_to_image).reshape(-1, t).all(axis=1)
        block = np.zeros(take.shape, dtype=bool)
        block[take] = complies
        on_area[rows] = block
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(guesses > 0, on_area.sum(axis=1) / guesses, np.nan)


def mean_over(values: np.ndarray, evaluated: np.ndarray) -> float:
    """Mean of ``values`` over the ``evaluated`` samples; NaN when there are none."""
    chosen = np.asarray(values, dtype=np.float64)[np.asarray(evaluated, dtype=bool)]
    return float(chosen.mean()) if len(chosen) else float("nan")
