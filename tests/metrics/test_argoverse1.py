"""Argoverse 1's p-minADE / p-minFDE / p-MR / brier-minADE and DAC: hand-worked cases and loop references.

The references below are written from argoverse-api's formulas (eval_forecasting.py, map_api.py) with plain
Python loops over dicts, the way argoverse-api's own functions walk the data; none of them calls the code
under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dtnt_pipeline.metrics import displacement_metrics
from dtnt_pipeline.metrics.argoverse1 import (
    drivable_area_compliance,
    drivable_points,
    mean_over,
    probabilistic_metrics,
)

# gt = (0, 1), (0, 2); A FDE 1.0 ADE 1.0; B FDE 0.5 ADE 1.75; C FDE 1.0 ADE 0.5 (as in test_metrics.py)
GT = np.array([[[0.0, 1.0], [0.0, 2.0]]])
A = [[1.0, 1.0], [1.0, 2.0]]
B = [[0.0, 4.0], [0.0, 2.5]]
C = [[0.0, 1.0], [0.0, 3.0]]


def _one(cands: list, probs: list, k: int, threshold: float = 2.0) -> dict[str, float]:
    per = displacement_metrics(np.array([cands]), np.array([probs]), GT, None, k=k, miss_threshold_m=threshold)
    return {key: float(v[0]) for key, v in probabilistic_metrics(per).items()}


def test_hand_worked_probability_weighted_figures() -> None:
    # k=3: best B (FDE 0.5, ADE 1.75), p = 0.3: penalty -ln 0.3 = 1.2039728
    m = _one([A, B, C], [0.5, 0.3, 0.2], k=3)
    assert m["p-minFDE"] == pytest.approx(0.5 + 1.2039728043259361)
    assert m["p-minADE"] == pytest.approx(1.75 + 1.2039728043259361)
    assert m["p-MR"] == pytest.approx(0.7)  # a hit: 1 - p
    assert m["brier-minADE"] == pytest.approx(1.75 + 0.49)
    # B at p = 0.01 of 1.0 total: penalty capped at -ln 0.05 = 2.9957323
    m = _one([A, B, C], [0.59, 0.01, 0.4], k=3)
    assert m["p-minFDE"] == pytest.approx(0.5 + 2.995732273553991)
    # k=2 drops B; best A (FDE 1.0, first of the tie with C), renormalised 0.5 / 0.9
    m = _one([A, B, C], [0.5, 0.1, 0.4], k=2)
    assert m["p-minFDE"] == pytest.approx(1.0 - math.log(0.5 / 0.9))
    # a miss at threshold 0.4 (minFDE 0.5 > 0.4): p-MR is 1 whatever p
    assert _one([A, B, C], [0.5, 0.3, 0.2], k=3, threshold=0.4)["p-MR"] == 1.0


def test_a_zero_probability_best_candidate_gets_the_capped_penalty() -> None:
    m = _one([A, B, C], [0.5, 0.0, 0.5], k=3)
    assert m["p-minFDE"] == pytest.approx(0.5 + 2.995732273553991)
    assert m["p-MR"] == pytest.approx(1.0)


def _reference_displacement(forecasts: dict, gts: dict, probs: dict, k: int, threshold: float) -> dict[str, float]:
    """argoverse-api's get_displacement_errors_and_miss_rate, re-written from its formula with loops."""
    sums = {"p-minADE": 0.0, "p-minFDE": 0.0, "p-MR": 0.0, "brier-minADE": 0.0, "brier-minFDE": 0.0}
    for key, gt in gts.items():
        order = sorted(range(len(probs[key])), key=lambda j: -probs[key][j])[: min(k, len(forecasts[key]))]
        total = sum(probs[key][j] for j in order)
        best, best_fde = 0, math.inf
        for rank, j in enumerate(order):
            fde = math.dist(forecasts[key][j][-1], gt[-1])
            if fde < best_fde:
                best, best_fde = rank, fde
        traj = forecasts[key][order[best]]
        ade = sum(math.dist(traj[t], gt[t]) for t in range(len(gt))) / len(gt)
        p = probs[key][order[best]] / total
        penalty = min(-math.log(p) if p > 0 else math.inf, -math.log(0.05))
        sums["p-minADE"] += ade + penalty
        sums["p-minFDE"] += best_fde + penalty
        sums["p-MR"] += 1.0 if best_fde > threshold else 1.0 - p
        sums["brier-minADE"] += ade + (1 - p) ** 2
        sums["brier-minFDE"] += best_fde + (1 - p) ** 2
    return {name: value / len(gts) for name, value in sums.items()}


@pytest.mark.parametrize("k", [1, 3, 6])
def test_equal_to_a_loop_reference_on_random_samples(k: int) -> None:
    rng = np.random.default_rng(k)
    b, num, t = 40, 8, 5
    gt = np.cumsum(rng.normal(size=(b, t, 2)), axis=1)
    pred = gt[:, None] + rng.normal(scale=2.0, size=(b, num, t, 2))
    probs = rng.dirichlet(np.full(num, 0.3), size=b)  # many tiny probabilities: the cap is reached
    probs[0, :] = 1.0 / num  # a tie: the stable sort keeps the input order
    per = displacement_metrics(pred, probs, gt, None, k=k)
    ours = {key: mean_over(v, per["evaluated"]) for key, v in probabilistic_metrics(per).items()}
    ours["brier-minFDE"] = mean_over(per["brier-minFDE"], per["evaluated"])
    reference = _reference_displacement(
        {i: list(pred[i].tolist()) for i in range(b)}, {i: gt[i].tolist() for i in range(b)},
        {i: probs[i].tolist() for i in range(b)}, k, 2.0,
    )  # fmt: skip
    assert ours == pytest.approx(reference, rel=1e-12, abs=1e-12)


# ----------------------------------------------------------------------------------------------------------
# DAC. The matrix maps a city point (x, y) to image (column, row) = (y - 100, -x + 300): a 90-degree turn and
# a shift, stored as argoverse-api stores it (npyimage_to_city_se2, applied to city points).

MATRIX = np.array([[0.0, 1.0, -100.0], [-1.0, 0.0, 300.0], [0.0, 0.0, 1.0]])


def _reference_point(x: float, y: float, raster: np.ndarray, matrix: np.ndarray) -> bool:
    """argoverse-api's get_raster_layer_points_boolean for one point, from its formula."""
    cx, cy = round(x), round(y)  # Python rounds half to even, as numpy does
    column = int(matrix[0][0] * cx + matrix[0][1] * cy + matrix[0][2])  # int() truncates toward zero
    row = int(matrix[1][0] * cx + matrix[1][1] * cy + matrix[1][2])
    if not (0 < row < raster.shape[0] and 0 < column < raster.shape[1]):
        return False
    return bool(raster[row][column] == 1.0)


def _raster() -> np.ndarray:
    raster = np.zeros((20, 30), dtype=np.uint8)
    raster[5:15, 10:20] = 1  # city x in (285, 295], y in [110, 120)
    raster[0, :] = 1  # row 0 and column 0 are never "on" (strict bounds)
    raster[:, 0] = 1
    raster[3, 3] = 2  # not exactly 1: not driveable
    return raster


def test_point_lookup_hand_worked() -> None:
    raster = _raster()
    points = np.array([
        [290.0, 115.0],   # column 15, row 10: inside
        [285.5, 110.0],   # x rounds to 286 (half to even) -> row 14: inside
        [284.5, 110.0],   # x rounds to 284 -> row 16: outside the block
        [300.0, 115.0],   # row 0: off the raster although the cell holds 1
        [290.0, 100.0],   # column 0: likewise
        [297.0, 103.0],   # row 3, column 3 holds 2
        [-1e6, 115.0],    # far away: off the raster, no index error
    ])  # fmt: skip
    expected = [True, True, False, False, False, False, False]
    assert drivable_points(points, raster, MATRIX).tolist() == expected
    assert [_reference_point(x, y, raster, MATRIX) for x, y in points] == expected


def test_dac_per_sample_counts_the_first_k_stored_trajectories() -> None:
    raster = _raster()
    on = [[290.0, 112.0], [291.0, 113.0]]
    off = [[290.0, 112.0], [270.0, 113.0]]  # its second point leaves the area
    trajectories = np.array([[on, off, on, off], [off, on, on, on]], dtype=np.float64)
    present = np.array([[True, True, True, True], [True, True, True, False]])
    cities = np.array(["X", "X"], dtype=object)
    dac6 = drivable_area_compliance(trajectories, present, cities, {"X": (raster, MATRIX)}, k=6)
    assert dac6.tolist() == pytest.approx([0.5, 2 / 3])  # the absent 4th of sample 1 is not a guess
    dac1 = drivable_area_compliance(trajectories, present, cities, {"X": (raster, MATRIX)}, k=1)
    assert dac1.tolist() == [1.0, 0.0]  # the first stored trajectory, whatever its probability


def test_dac_equals_a_loop_reference_over_two_cities() -> None:
    rng = np.random.default_rng(7)
    rasters = {"A": (_raster(), MATRIX), "B": ((rng.random((40, 40)) < 0.9).astype(np.float64), np.eye(3))}
    b, num, t = 30, 6, 4
    cities = np.array(rng.choice(["A", "B"], size=b), dtype=object)
    centre = np.where((cities == "A")[:, None], [290.0, 115.0], [20.0, 20.0])
    trajectories = centre[:, None, None] + rng.normal(scale=4.0, size=(b, num, t, 2))
    trajectories[:5] = np.round(trajectories[:5]) + 0.5  # exact halves: the rounding rule matters
    present = np.ones((b, num), dtype=bool)
    present[3, 4:] = False
    trajectories[3, 4:] = np.nan
    for k in (1, 3, 6):
        ours = drivable_area_compliance(trajectories, present, cities, rasters, k=k)
        for i in range(b):
            raster, matrix = rasters[cities[i]]
            guesses = [j for j in range(num) if present[i, j]][:k]
            ok = [all(_reference_point(x, y, raster, matrix) for x, y in trajectories[i, j]) for j in guesses]
            assert ours[i] == pytest.approx(sum(ok) / len(guesses)), (k, i)
