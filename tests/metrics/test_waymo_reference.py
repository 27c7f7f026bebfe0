"""Waymo miss rate (metrics/waymo_motion.py, metrics/waymo_section.py) on hand-built turning trajectories.

Expected values are worked out here from the challenge rule (motion_metrics.cc, `tests.support.waymo_scale`):
at the measurement step the error is rotated into the GT heading AT THAT STEP; a hit needs |lateral| <= lat *
scale and |longitudinal| <= lon * scale; thresholds (1.0, 2.0) m at 3 s, (1.8, 3.6) m at 5 s, (3.0, 6.0) m at
8 s, the 2 Hz prediction steps 5, 9 and 15. The real Waymo record: tests/evaluation/test_evaluate_waymo_reference.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from dtnt_pipeline.metrics.waymo_motion import (
    CHALLENGE_CONFIG,
    ObjectInputs,
    StepConfig,
    WaymoMotionConfig,
    speed_scale,
    step_stats,
    waymo_motion_report,
)
from dtnt_pipeline.metrics.waymo_section import waymo_section
from tests.support import WAYMO_HORIZONS as HORIZONS
from tests.support import heading_offset, waymo_scale

T = 16  # 8 s at 2 Hz: the horizons are prediction steps 5, 9 and 15
STEP = {"3s": 5, "5s": 9, "8s": 15}


def _turning_sample(speed: float, lat_share: float, lon_share: float, turn_rad: float = 0.5):
    """GT on a left turn whose heading grows by turn_rad per step; one candidate that, at each horizon step, sits
    at (lat_share * lat, lon_share * lon) * scale in the GT heading frame of that step and 10 m off elsewhere."""
    heading = turn_rad * np.arange(T)
    gt = np.cumsum(np.column_stack([np.cos(heading), np.sin(heading)]) * 3.0, axis=0)
    pred = gt + 10.0
    for key, j in STEP.items():
        lat, lon = HORIZONS[key]
        scale = waymo_scale(speed)
        pred[j] = gt[j] + heading_offset(heading[j], lat_share * lat * scale, lon_share * lon * scale)
    return pred, gt, heading


def _inputs(pred: np.ndarray, gt: np.ndarray, heading: np.ndarray, speed: float, conf=None, valid=None):
    """ObjectInputs of B vehicles: pred (B, K, T, 2), gt (B, T, 2), heading (B, T)."""
    b, k = pred.shape[:2]
    return ObjectInputs(
        pred_m=pred,
        confidence=np.ones((b, k)) if conf is None else conf,
        gt_m=gt,
        gt_valid=np.ones((b, T), dtype=bool) if valid is None else valid,
        gt_heading_rad=heading,
        speed_mps=np.full(b, speed),
        object_type=np.ones(b, dtype=np.int64),
        trajectory_type=np.zeros(b, dtype=np.int8),
    )


def _miss(inputs: ObjectInputs, config: WaymoMotionConfig = CHALLENGE_CONFIG) -> dict[str, np.ndarray]:
    return {f"miss_{config.horizon_s(s):g}s": step_stats(inputs, s, config).miss for s in config.steps}


def _run(cases: list[tuple[float, float, float]]) -> ObjectInputs:
    preds, gts, headings = zip(*(_turning_sample(*c) for c in cases), strict=True)
    speed = cases[0][0]
    return _inputs(np.stack(preds)[:, None], np.stack(gts), np.stack(headings), speed)


@pytest.mark.parametrize("speed, scale", [(0.5, 0.5), (6.2, 0.75), (20.0, 1.0)])
def test_turning_corners_hit_and_beyond_them_miss(speed: float, scale: float) -> None:
    assert waymo_scale(speed) == pytest.approx(scale) and speed_scale(np.array([speed]))[0] == pytest.approx(scale)
    inside = [(speed, a * 0.97, b * 0.97) for a in (1, -1) for b in (1, -1)]  # the four corners of the box
    outside = [(speed, 1.05, 0.5), (speed, -1.05, -0.5), (speed, 0.5, 1.05), (speed, -0.5, -1.05)]
    inputs = _run(inside + outside)
    for miss in _miss(inputs).values():
        np.testing.assert_array_equal(miss, [0.0] * 4 + [1.0] * 4)
    report = waymo_motion_report(inputs)
    assert {k: report[k] for k in ("MR_3s", "MR_5s", "MR_8s", "MR_mean")} == {
        "MR_3s": 0.5,
        "MR_5s": 0.5,
        "MR_8s": 0.5,
        "MR_mean": 0.5,
    }


def test_speed_scale_by_hand() -> None:
    speeds = np.array([0.0, 1.4, 3.8, 6.2, 8.6, 11.0, 30.0, np.nan])
    want = [0.5, 0.5, 0.625, 0.75, 0.875, 1.0, 1.0]
    np.testing.assert_allclose(speed_scale(speeds)[:-1], want, atol=1e-12)
    assert np.isnan(speed_scale(speeds)[-1])


def test_the_heading_is_taken_at_the_horizon_step_not_before() -> None:
    # slow turn (0.2 rad per step): a box corner reached with the heading one step early or late is outside
    for turn in (0.2, -0.2):
        preds, gts, heads = zip(*(_turning_sample(20.0, a * 0.97, b * 0.97, turn) for a in (1, -1) for b in (1, -1)),
                                strict=True)  # fmt: skip
        gt, heading, pred = np.stack(gts), np.stack(heads), np.stack(preds)[:, None]
        assert np.all(_miss(_inputs(pred, gt, heading, 20.0))["miss_5s"] == 0.0)
        shifted = np.roll(heading, 1, axis=1)  # what a one-step-early heading would see
        assert np.any(_miss(_inputs(pred, gt, shifted, 20.0))["miss_5s"] == 1.0)
        constant = np.repeat(heading[:, :1], T, axis=1)  # the current heading for every step
        assert np.any(_miss(_inputs(pred, gt, constant, 20.0))["miss_8s"] == 1.0)


def _section(pred: np.ndarray, probs: np.ndarray, gt: np.ndarray, heading: np.ndarray, valid: np.ndarray, **kw):
    """`waymo_section` of one sample whose 2 Hz arrays are spread over an 80-step 10 Hz future: future index
    (i + 1) * 5 - 1 holds 2 Hz step i."""
    up = lambda a, axis: np.repeat(a, 5, axis=axis)  # noqa: E731
    return waymo_section(up(pred, 2), probs, up(gt, 1), up(valid, 1), up(heading, 1), np.array([20.0]), None,
                         np.array([1]), np.array([0.1]), **kw)  # fmt: skip


def test_any_of_k_by_probability_and_invalid_steps() -> None:
    hit, _, _ = _turning_sample(20.0, 0.5, 0.5)
    miss, gt, heading = _turning_sample(20.0, 1.5, 0.0)
    pred, gt, heading = np.stack([miss, hit])[None], gt[None], heading[None]
    valid = np.ones((1, T), dtype=bool)
    mr = ("MR_3s", "MR_5s", "MR_8s")
    both = _section(pred, np.array([[0.7, 0.3]]), gt, heading, valid)
    assert [both[key] for key in mr] == [0.0, 0.0, 0.0]
    top1 = WaymoMotionConfig(max_predictions=1)  # only the most probable candidate counts
    one = _section(pred, np.array([[0.7, 0.3]]), gt, heading, valid, config=top1)
    assert [one[key] for key in mr] == [1.0, 1.0, 1.0]
    swapped = _section(pred, np.array([[0.3, 0.7]]), gt, heading, valid, config=top1)
    assert [swapped[key] for key in mr] == [0.0, 0.0, 0.0]
    valid[0, STEP["5s"]] = False  # GT invalid at 5 s: no measurement there, the others still count
    part = _section(pred, np.array([[0.7, 0.3]]), gt, heading, valid, config=top1)
    assert part["MR_3s"] == 1.0 and np.isnan(part["MR_5s"]) and part["MR_8s"] == 1.0 and part["MR_mean"] == 1.0
    # in step_stats the first K in the given order count, whatever their confidence
    first = _inputs(pred, gt, heading, 20.0, conf=np.array([[0.3, 0.7]]))
    assert _miss(first, top1)["miss_3s"][0] == 1.0 and _miss(first)["miss_3s"][0] == 0.0


def test_miss_at_non_default_measurement_steps() -> None:
    # a straight GT along +x at 2 Hz; the prediction is 0.6 m to the left at every step
    gt = np.column_stack([np.arange(1.0, 17.0), np.zeros(16)])[None]
    pred = (gt + np.array([0.0, 0.6]))[:, None]
    heading = np.zeros((1, 16))
    config = WaymoMotionConfig(steps=(StepConfig(2, 0.5, 1.0), StepConfig(7, 0.7, 1.0)))
    out = _miss(_inputs(pred, gt, heading, 20.0), config)
    assert set(out) == {"miss_1.5s", "miss_4s"}
    assert out["miss_1.5s"][0] == 1.0 and out["miss_4s"][0] == 0.0
    late = pred.copy()
    late[0, 0, 7, 1] = 5.0  # step 7 is 4 s at 2 Hz
    assert _miss(_inputs(late, gt, heading, 20.0), config)["miss_4s"][0] == 1.0
    report = waymo_motion_report(_inputs(late, gt, heading, 20.0), config)
    assert report["MR_1.5s"] == 1.0 and report["MR_4s"] == 1.0 and "MR_3s" not in report


def test_a_missing_object_is_a_miss_and_keeps_its_type() -> None:
    """Two vehicles hit exactly and one pedestrian without a prediction (`--allow-missing`): the pedestrian
    bucket stays, with MR 1 and mAP 0 at every horizon; the headline MR is the mean over the two types, 0.5,
    and mAP (1 + 0) / 2. Its minADE cannot be measured (NaN), so the headline minADE is the vehicles' 0."""
    _, gt, heading = _turning_sample(5.0, 0.0, 0.0)
    exact = np.stack([gt, gt, gt])[:, None]  # (3, 1, T, 2): every candidate on the truth
    base = _inputs(exact, np.stack([gt] * 3), np.stack([heading] * 3), 5.0)
    kinds = np.array([1, 1, 2])
    missing = np.array([False, False, True])
    inputs = ObjectInputs(**{**base.__dict__, "object_type": kinds, "missing": missing})
    report = waymo_motion_report(inputs)
    assert set(report["by_type"]) == {"vehicle", "pedestrian"}
    assert report["num_missing"] == 1 and report["by_type"]["pedestrian"]["num_missing"] == 1
    for h in ("3s", "5s", "8s"):
        assert report["by_type"]["pedestrian"][f"MR_{h}"] == 1.0
        assert report["by_type"]["pedestrian"][f"mAP_{h}"] == 0.0
        assert report["by_type"]["vehicle"][f"MR_{h}"] == 0.0
        assert report[f"MR_{h}"] == pytest.approx(0.5)
        assert report[f"mAP_{h}"] == pytest.approx(0.5)
        assert np.isnan(report["by_type"]["pedestrian"][f"minADE_{h}"])
        assert report[f"minADE_{h}"] == pytest.approx(0.0)
    # the missing object's candidates are ignored even when present: the same figures
    same = waymo_motion_report(ObjectInputs(**{**inputs.__dict__}))
    assert same["MR_8s"] == report["MR_8s"]


def test_a_missing_vehicle_is_an_unmatched_ground_truth_in_map() -> None:
    """One vehicle hit (confidence 1) and one missing, same bucket: AP = precision 1 up to recall 1/2 = 0.5; MR
    1/2. Without the missing flag (the object left out) AP would be 1 and MR 0."""
    _, gt, heading = _turning_sample(5.0, 0.0, 0.0)
    exact = np.stack([gt, gt])[:, None]
    inputs = _inputs(exact, np.stack([gt] * 2), np.stack([heading] * 2), 5.0)
    inputs = ObjectInputs(**{**inputs.__dict__, "missing": np.array([False, True])})
    report = waymo_motion_report(inputs)
    assert report["mAP_8s"] == pytest.approx(0.5) and report["MR_8s"] == pytest.approx(0.5)
    kept = waymo_motion_report(ObjectInputs(**{**inputs.__dict__, "missing": None}))
    assert kept["mAP_8s"] == pytest.approx(1.0) and kept["MR_8s"] == 0.0
