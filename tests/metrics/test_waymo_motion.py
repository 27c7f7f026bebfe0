"""Waymo Open Motion metrics: hand-built cases with known answers and properties.

References are worked by hand from motion_metrics.cc (waymo-research/waymo-open-dataset @ 99a4cb3f) or
computed here independently (the all-point interpolated AP of PASCAL VOC, brute force).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dtnt_pipeline.metrics.waymo_motion import (
    CHALLENGE_CONFIG,
    ObjectInputs,
    StepConfig,
    WaymoMotionConfig,
    average_precision,
    prediction_future_indices,
    speed_scale,
    step_stats,
    waymo_motion_report,
)
from dtnt_pipeline.metrics.waymo_section import waymo_section
from dtnt_pipeline.metrics.waymo_trajectory_type import TrajectoryType, classify_trajectories, map_bucket

P = 16
T = 80


def _straight(speed_mps: float, heading_rad: float = np.pi / 2) -> np.ndarray:
    """(80, 2) 10 Hz future of constant speed along heading, from the origin."""
    t = (np.arange(T) + 1) * 0.1
    return np.stack([np.cos(heading_rad) * speed_mps * t, np.sin(heading_rad) * speed_mps * t], axis=-1)


def _section(pred: np.ndarray, probs: np.ndarray, future: np.ndarray, speed: np.ndarray,
             kinds: np.ndarray, heading: np.ndarray | None = None) -> dict:  # fmt: skip
    """waymo_section of B objects: pred (B, K, 80, 2), futures (B, 80, 2), heading along +y unless given."""
    b = future.shape[0]
    valid = np.ones((b, T), dtype=bool)
    heading = np.full((b, T), np.pi / 2) if heading is None else heading
    result = waymo_section(pred, probs, future, valid, heading, speed, np.broadcast_to(speed[:, None], (b, T)),
                           kinds, np.full(b, 0.1))  # fmt: skip
    assert result is not None
    return result


def test_prediction_steps_are_the_official_2hz_indices() -> None:
    # motion_submission.proto: scenario steps 15, 20, ..., 90 with the current step 10 -> future index step - 11
    assert prediction_future_indices().tolist() == [s - 11 for s in range(15, 91, 5)]
    assert [CHALLENGE_CONFIG.horizon_s(s) for s in CHALLENGE_CONFIG.steps] == [3.0, 5.0, 8.0]


def test_speed_scale() -> None:
    assert speed_scale(np.array([0.0, 1.4, 6.2, 11.0, 30.0])).tolist() == pytest.approx([0.5, 0.5, 0.75, 1.0, 1.0])


def test_perfect_prediction_gives_map_one_for_each_type() -> None:
    futures = np.stack([_straight(10.0), _straight(1.5), _straight(4.0)])
    pred = np.stack(
        [np.stack([f, f + np.array([5.0, 0.0])]) for f in futures]
    )  # the correct one has the top confidence
    report = _section(pred, np.array([[0.7, 0.3]] * 3), futures, np.array([10.0, 1.5, 4.0]), np.array([1, 2, 3]))
    assert set(report["by_type"]) == {"vehicle", "pedestrian", "cyclist"}
    for key in ("mAP", "soft_mAP"):
        for h in ("3s", "5s", "8s", "mean"):
            assert report[f"{key}_{h}"] == 1.0
    assert report["MR_mean"] == 0.0 and report["minFDE_8s"] == pytest.approx(0.0, abs=1e-12)


def test_correct_trajectory_ranked_last_lowers_ap() -> None:
    future = _straight(10.0)[None]
    wrong = [future[0] + [6.0, 0.0], future[0] + [-6.0, 0.0]]
    pred_last = np.stack([wrong[0], wrong[1], future[0]])[None]
    low = _section(pred_last, np.array([[0.5, 0.3, 0.2]]), future, np.array([10.0]), np.array([1]))
    high = _section(pred_last, np.array([[0.2, 0.3, 0.5]]), future, np.array([10.0]), np.array([1]))
    # ranked (0.5 FP), (0.3 FP), (0.2 TP): precision 0, 0, 1/3 at recall 0, 0, 1 -> AP 1/3; MR is 0 either way
    assert low["mAP_8s"] == pytest.approx(1 / 3, abs=1e-7) and high["mAP_8s"] == 1.0
    assert low["MR_8s"] == high["MR_8s"] == 0.0 and low["minFDE_8s"] == high["minFDE_8s"]


def test_map_and_soft_map_by_hand() -> None:
    """Two straight vehicles. A: (0.9 TP), (0.8 TP, a duplicate); B: (0.85 FP), (0.7 TP).

    mAP: ranked 0.9 T, 0.85 F, 0.8 F (duplicate), 0.7 T -> precision 1, 1/2, 1/3, 1/2 at recall 1/2, 1/2,
    1/2, 1 -> AP = 1 * 1/2 + 1/2 * 1/2 = 0.75. Soft mAP drops the duplicate: precision 1, 1/2, 2/3 at
    recall 1/2, 1/2, 1 -> AP = 1/2 + 2/3 * 1/2 = 5/6.
    """
    futures = np.stack([_straight(10.0), _straight(10.0)])
    a = np.stack([futures[0], futures[0] + [0.1, 0.0]])
    b = np.stack([futures[1] + [8.0, 0.0], futures[1]])
    report = _section(np.stack([a, b]), np.array([[0.9, 0.8], [0.85, 0.7]]), futures, np.full(2, 10.0),
                      np.array([1, 1]))  # fmt: skip
    assert report["mAP_8s"] == pytest.approx(0.75, abs=1e-7)
    assert report["soft_mAP_8s"] == pytest.approx(5 / 6, abs=1e-7)


def _voc_all_point_ap(confidence: np.ndarray, tp: np.ndarray, num_gt: int) -> float:
    """Brute force: sum over the ranked samples of (recall step) x (max precision at this or higher recall)."""
    order = sorted(range(len(tp)), key=lambda i: (-confidence[i], tp[i]))
    hits, area, prev_recall = 0, 0.0, 0.0
    precisions, recalls = [], []
    for rank, i in enumerate(order, start=1):
        hits += int(tp[i])
        precisions.append(hits / rank)
        recalls.append(hits / num_gt)
    for j in range(len(order)):
        area += (recalls[j] - prev_recall) * max(precisions[j:])
        prev_recall = recalls[j]
    return area


def test_average_precision_matches_brute_force() -> None:
    rng = np.random.default_rng(7)
    for _ in range(300):
        n = int(rng.integers(1, 12))
        conf = rng.choice([0.1, 0.4, 0.7], n) if rng.random() < 0.5 else rng.random(n)
        tp = rng.random(n) < 0.5
        num_gt = max(int(tp.sum()), 1) + int(rng.integers(0, 3))
        assert average_precision(conf, tp, num_gt) == pytest.approx(_voc_all_point_ap(conf, tp, num_gt), abs=1e-6)
    assert average_precision(np.zeros(0), np.zeros(0, bool), 1) == 0.0


@pytest.mark.parametrize(
    ("end_xy", "end_heading", "speeds", "expected"),
    [
        ((0.0, 2.0), np.pi / 2, (1.0, 1.0), TrajectoryType.STATIONARY),
        ((0.0, 2.0), np.pi / 2, (1.0, 2.5), TrajectoryType.STRAIGHT),  # fast at the end: not stationary
        ((0.0, 60.0), np.pi / 2 + 0.1, (8.0, 8.0), TrajectoryType.STRAIGHT),
        ((-3.0, 60.0), np.pi / 2, (8.0, 8.0), TrajectoryType.STRAIGHT_LEFT),
        ((3.0, 60.0), np.pi / 2, (8.0, 8.0), TrajectoryType.STRAIGHT_RIGHT),
        ((-20.0, 20.0), np.pi, (8.0, 8.0), TrajectoryType.LEFT_TURN),
        ((20.0, 20.0), 0.0, (8.0, 8.0), TrajectoryType.RIGHT_TURN),
        ((-8.0, -1.0), -np.pi / 2, (8.0, 8.0), TrajectoryType.LEFT_U_TURN),
        ((8.0, -1.0), -np.pi / 2 + 0.01, (8.0, 8.0), TrajectoryType.RIGHT_U_TURN),
    ],
)
def test_each_trajectory_type(end_xy: tuple, end_heading: float, speeds: tuple, expected: TrajectoryType) -> None:
    # start at the origin heading +y (the normalised frame): +x is to the right, -x to the left
    kind = classify_trajectories(np.zeros((1, 2)), np.array([np.pi / 2]), np.array([speeds[0]]),
                                 np.array([end_xy]), np.array([end_heading]), np.array([speeds[1]]))  # fmt: skip
    assert kind.tolist() == [expected]
    # and in a rotated, shifted world frame
    rot = 0.7
    c, s = np.cos(rot), np.sin(rot)
    moved = np.array([[c * end_xy[0] - s * end_xy[1] + 5.0, s * end_xy[0] + c * end_xy[1] - 3.0]])
    kind = classify_trajectories(np.array([[5.0, -3.0]]), np.array([np.pi / 2 + rot]), np.array([speeds[0]]),
                                 moved, np.array([end_heading + rot]), np.array([speeds[1]]))  # fmt: skip
    assert kind.tolist() == [expected]


def test_map_bucket_bins_right_u_turns_and_unclassified() -> None:
    assert map_bucket(np.array([6, 7, 4, -1])).tolist() == [7, 7, 4, -1]
    nan = np.array([np.nan])
    assert classify_trajectories(np.zeros((1, 2)), np.zeros(1), np.zeros(1), np.zeros((1, 2)) + nan,
                                 np.zeros(1), np.zeros(1)).tolist() == [-1]  # fmt: skip


def test_buckets_average_separately() -> None:
    """A straight object hit and a left turn missed: bucket APs 1 and 0 -> mAP 0.5 (not the pooled AP)."""
    straight = _straight(8.0)
    turn = np.stack([-np.cumsum(np.full(T, 0.1)) * 2.0, np.cumsum(np.full(T, 0.1)) * 2.0], axis=-1)
    futures = np.stack([straight, turn])
    heading = np.stack([np.full(T, np.pi / 2), np.full(T, 3 * np.pi / 4)])
    heading[1, -1] = np.pi  # ends heading -x: a left turn
    pred = np.stack([straight[None], (turn + np.array([0.0, 30.0]))[None]])
    report = _section(pred, np.ones((2, 1)), futures, np.full(2, 8.0), np.array([1, 1]), heading)
    assert report["mAP_8s"] == pytest.approx(0.5) and report["MR_8s"] == 0.5


def test_stationary_object_and_speed_scaled_thresholds() -> None:
    """A stationary pedestrian (scale 0.5): at 3 s lateral threshold 0.5 m, longitudinal 1.0 m."""
    future = np.zeros((1, T, 2))
    close = np.zeros((1, 1, T, 2)) + np.array([0.45, 0.0])  # lateral (heading +y: x is lateral) 0.45 < 0.5
    far = np.zeros((1, 1, T, 2)) + np.array([0.55, 0.0])
    long_ok = np.zeros((1, 1, T, 2)) + np.array([0.0, 0.95])
    for pred, miss in ((close, 0.0), (far, 1.0), (long_ok, 0.0)):
        report = _section(pred, np.ones((1, 1)), future, np.array([0.3]), np.array([2]))
        assert report["MR_3s"] == miss
        assert report["mAP_3s"] == 1.0 - miss  # the stationary bucket
    assert report["minADE_3s"] == pytest.approx(0.95)


def test_min_ade_uses_the_2hz_steps_only() -> None:
    future = _straight(10.0)[None]
    pred = future[:, None].copy()
    off = np.setdiff1d(np.arange(T), prediction_future_indices())
    pred[0, 0, off] += 50.0  # errors only between the 2 Hz steps
    report = _section(pred, np.ones((1, 1)), future, np.array([10.0]), np.array([1]))
    assert report["minADE_8s"] == pytest.approx(0.0, abs=1e-12) and report["mAP_8s"] == 1.0
    pred = future[:, None].copy()
    pred[0, 0, 4] += [0.0, 1.6]  # step 0 off by 1.6 m: minADE at 3 s averages steps 0..5
    report = _section(pred, np.ones((1, 1)), future, np.array([10.0]), np.array([1]))
    assert report["minADE_3s"] == pytest.approx(1.6 / 6) and report["minADE_8s"] == pytest.approx(1.6 / 16)


def _random_scene(seed: int, b: int = 12, k: int = 6) -> tuple:
    rng = np.random.default_rng(seed)
    speeds = rng.uniform(0.0, 15.0, b)
    headings = rng.uniform(-np.pi, np.pi, b)
    futures = np.stack([_straight(s, h) for s, h in zip(speeds, headings, strict=True)])
    pred = futures[:, None] + rng.normal(0.0, 5.0, (b, k, 1, 2)) * np.linspace(0, 1, T)[None, None, :, None]
    probs = rng.random((b, k)) + 0.05
    heading = np.repeat(headings[:, None], T, axis=1)
    return pred, probs / probs.sum(axis=1, keepdims=True), futures, speeds, rng.integers(1, 4, b), heading


def _inputs_in_frame(scene: tuple, rot: float, shift: np.ndarray) -> ObjectInputs:
    """The scene's ObjectInputs after rotating by rot and shifting by shift (types classified in that frame)."""
    pred, probs, futures, speeds, kinds, heading = scene
    r = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    index = prediction_future_indices()
    pred_w, fut_w, head_w = pred @ r.T + shift, futures @ r.T + shift, heading + rot
    b = len(speeds)
    types = classify_trajectories(np.broadcast_to(shift, (b, 2)), head_w[:, 0], speeds, fut_w[:, -1], head_w[:, -1],
                                  speeds)  # fmt: skip
    return ObjectInputs(pred_w[:, :, index], probs, fut_w[:, index], np.ones((b, P), bool), head_w[:, index],
                        speeds, kinds, types)  # fmt: skip


def test_invariant_to_a_rigid_motion() -> None:
    scene = _random_scene(1, b=40)
    base = waymo_motion_report(_inputs_in_frame(scene, 0.0, np.zeros(2)))
    moved = waymo_motion_report(_inputs_in_frame(scene, 1.1, np.array([120.0, -45.0])))
    assert 0.0 < base["mAP_mean"] < 1.0 and 0.0 < base["MR_mean"] < 1.0
    for key, value in base.items():
        if key != "by_type":
            assert moved[key] == pytest.approx(value, abs=1e-9), key
    assert moved["by_type"].keys() == base["by_type"].keys()


def test_k1_versus_k6() -> None:
    pred, probs, futures, speeds, kinds, heading = _random_scene(2)
    k6 = _section(pred, probs, futures, speeds, kinds, heading)
    top = np.argmax(probs, axis=1)
    rows = np.arange(len(top))
    k1 = _section(pred[rows, top][:, None], probs[rows, top][:, None], futures, speeds, kinds, heading)
    for h in ("3s", "5s", "8s"):
        assert k6[f"minFDE_{h}"] <= k1[f"minFDE_{h}"] and k6[f"MR_{h}"] <= k1[f"MR_{h}"]
    # K = 1: a sample per object, the only candidate; mAP then equals soft mAP
    assert k1["mAP_mean"] == pytest.approx(k1["soft_mAP_mean"])
    # only the first max_predictions (6) count: a 7th, perfect, lowest-probability candidate changes nothing
    pred7 = np.concatenate([pred, futures[:, None]], axis=1)
    probs7 = np.concatenate([probs, np.full((len(top), 1), 1e-6)], axis=1)
    assert _section(pred7, probs7, futures, speeds, kinds, heading)["minFDE_8s"] == k6["minFDE_8s"]


def test_top_level_is_the_mean_over_types() -> None:
    pred, probs, futures, speeds, kinds, heading = _random_scene(3, b=30)
    report = _section(pred, probs, futures, speeds, kinds, heading)
    for key in ("minADE_5s", "MR_8s", "mAP_3s", "soft_mAP_mean"):
        assert report[key] == pytest.approx(np.mean([t[key] for t in report["by_type"].values()]))
    assert report["num_objects"] == 30 == sum(t["num_objects"] for t in report["by_type"].values())


def test_invalid_ground_truth_gives_no_measurement() -> None:
    stats_inputs = ObjectInputs(
        pred_m=np.zeros((2, 1, P, 2)), confidence=np.ones((2, 1)), gt_m=np.zeros((2, P, 2)),
        gt_valid=np.array([[True] * P, [True] * 5 + [False] * (P - 5)]), gt_heading_rad=np.zeros((2, P)),
        speed_mps=np.zeros(2), object_type=np.array([1, 1]), trajectory_type=np.zeros(2, np.int8),
    )  # fmt: skip
    stats = step_stats(stats_inputs, StepConfig(5, 1.0, 2.0))
    assert stats.miss.tolist()[0] == 0.0 and np.isnan(stats.miss[1]) and np.isnan(stats.min_fde_m[1])
    assert stats.min_ade_m[1] == 0.0  # minADE averages the valid steps 0..4
    assert waymo_motion_report(stats_inputs)["by_type"]["vehicle"]["num_objects"] == 2


def test_end_speed_falls_back_to_the_last_two_valid_steps() -> None:
    """Without target_future_speed_mps (older work directories) the end speed comes from the positions."""
    from dtnt_pipeline.metrics.waymo_section import trajectory_types

    slow = _straight(0.2)  # 1.6 m in 8 s: stationary when the end speed is known to be small
    fast_end = slow.copy()
    fast_end[-1] = fast_end[-2] + np.array([0.0, 0.25])  # 2.5 m/s over the last step, 1.85 m in all
    valid = np.ones((2, T), bool)
    valid[1, -2] = False  # the last two VALID steps of row 1 are indices 77 and 79: 0.2 s apart
    futures = np.stack([slow, fast_end])
    heading = np.full((2, T), np.pi / 2)
    speeds = np.full(2, 0.2)
    known = trajectory_types(futures, valid, heading, speeds, np.full((2, T), 0.2), np.full(2, 0.1))
    assert known.tolist() == [TrajectoryType.STATIONARY] * 2
    estimated = trajectory_types(futures, valid, heading, speeds, None, np.full(2, 0.1))
    # row 0: 0.2 m/s -> stationary; row 1: (0.25 + 0.02) m over 0.2 s = 1.35 m/s -> still stationary
    assert estimated.tolist() == [TrajectoryType.STATIONARY] * 2
    fast_end[-1] = fast_end[-3] + np.array([0.0, 0.5])  # 0.5 m over 0.2 s = 2.5 m/s -> straight
    estimated = trajectory_types(np.stack([slow, fast_end]), valid, heading, speeds, None, np.full(2, 0.1))
    assert estimated.tolist() == [TrajectoryType.STATIONARY, TrajectoryType.STRAIGHT]


# ----------------------------------------------------------------------------------------------------------
# The miss rule at the measurement steps (worked from IsMatch / SpeedScaleFactor; the cases of the former
# metrics.waymo tests). Errors are applied at every 2 Hz step of a ground truth at unit steps.


def _step_inputs(errors: list, heading: float, speed: float, valid: np.ndarray | None = None) -> ObjectInputs:
    gt = np.cumsum(np.ones((1, P, 2)), axis=1)
    pred = gt[:, None] + np.asarray(errors, dtype=np.float64)[None, :, None, :]
    k = pred.shape[1]
    valid = np.ones((1, P), dtype=bool) if valid is None else valid
    return ObjectInputs(pred, np.full((1, k), 1.0 / k), gt, valid, np.full((1, P), heading), np.array([speed]),
                        np.array([1]), np.zeros(1, np.int8))  # fmt: skip


def _misses(errors: list, heading: float, speed: float, valid: np.ndarray | None = None) -> list[float]:
    """Miss of one object at 3, 5 and 8 s."""
    inputs = _step_inputs(errors, heading, speed, valid)
    return [float(step_stats(inputs, step).miss[0]) for step in CHALLENGE_CONFIG.steps]


def test_miss_lateral_versus_longitudinal() -> None:
    up = math.pi / 2  # heading +y: lateral is x, longitudinal is y; 3 s thresholds (1.0, 2.0) at speed >= 11
    assert _misses([[0.9, 0.0]], up, 20.0)[0] == 0.0
    assert _misses([[1.1, 0.0]], up, 20.0)[0] == 1.0
    assert _misses([[0.0, 1.9]], up, 20.0)[0] == 0.0
    assert _misses([[0.0, 2.1]], up, 20.0)[0] == 1.0
    assert _misses([[1.9, 0.0]], 0.0, 20.0)[0] == 0.0  # heading +x: x is longitudinal
    assert _misses([[1.0, 2.0]], up, 20.0)[0] == 0.0  # at both thresholds: not a miss (strict)
    diag = 1.5 / math.sqrt(2)
    assert _misses([[diag, diag]], math.pi / 4, 20.0)[0] == 0.0  # along the 45 deg heading
    assert _misses([[-diag, diag]], math.pi / 4, 20.0)[0] == 1.0  # 1.5 m across it
    # later steps have wider thresholds: lateral 1.5 misses at 3 s, hits at 5 s (1.8) and 8 s (3.0)
    assert _misses([[1.5, 0.0]], up, 20.0) == [1.0, 0.0, 0.0]


def test_miss_thresholds_scale_with_speed() -> None:
    up = math.pi / 2
    assert _misses([[0.6, 0.0]], up, 1.0)[0] == 1.0  # threshold 0.5 * 1.0
    assert _misses([[0.4, 0.0]], up, 1.0)[0] == 0.0
    assert _misses([[0.7, 0.0]], up, 6.2)[0] == 0.0  # threshold 0.75
    assert _misses([[0.8, 0.0]], up, 6.2)[0] == 1.0
    assert _misses([[0.0, 1.6]], up, 6.2)[0] == 1.0  # longitudinal 0.75 * 2.0 = 1.5
    assert _misses([[0.0, 1.4]], up, 6.2)[0] == 0.0


def test_miss_any_of_k_and_not_measured() -> None:
    up = math.pi / 2
    assert _misses([[5.0, 0.0], [0.5, 0.0]], up, 20.0)[0] == 0.0
    valid = np.ones((1, P), dtype=bool)
    valid[0, 9] = False
    out = _misses([[0.5, 0.0]], up, 20.0, valid)
    assert out[0] == 0.0 and np.isnan(out[1]) and out[2] == 0.0
    assert np.isnan(_misses([[0.5, 0.0]], np.nan, 20.0)).all()  # heading unknown at the step
    assert np.isnan(_misses([[0.5, 0.0]], up, np.nan)).all()  # speed unknown


def test_only_the_top_probability_candidates_are_scored() -> None:
    """max_predictions = 1: the most probable candidate alone decides the miss, whatever its position."""
    future = _straight(20.0)[None]
    pred = np.stack([future[0] + [5.0, 0.0], future[0] + [0.5, 0.0]])[None]
    one = WaymoMotionConfig(max_predictions=1)
    args = (future, np.ones((1, T), bool), np.full((1, T), np.pi / 2), np.array([20.0]), None, np.array([1]),
            np.full(1, 0.1))  # fmt: skip
    wrong_first = waymo_section(pred, np.array([[0.9, 0.1]]), *args, config=one)
    right_first = waymo_section(pred, np.array([[0.1, 0.9]]), *args, config=one)
    assert wrong_first is not None and right_first is not None
    assert wrong_first["MR_3s"] == 1.0 and right_first["MR_3s"] == 0.0
    both = waymo_section(pred, np.array([[0.9, 0.1]]), *args)
    assert both is not None and both["MR_3s"] == 0.0


def test_report_skips_steps_without_a_measurement_and_other_horizons() -> None:
    """An object valid to 3 s only: MR_5s / MR_8s are NaN and the mean is over the measured steps."""
    valid = np.zeros((1, P), dtype=bool)
    valid[0, :6] = True
    report = waymo_motion_report(_step_inputs([[1.5, 0.0]], math.pi / 2, 20.0, valid))
    assert report["MR_3s"] == 1.0 and math.isnan(report["MR_5s"]) and math.isnan(report["MR_8s"])
    assert report["MR_mean"] == 1.0 and report["by_type"]["vehicle"]["MR_mean"] == 1.0
    assert set(report["by_type"]) == {"vehicle"}
    # an Argoverse-length future (30 steps of 0.1 s) has no 8 s horizon: no Waymo section at all
    gt30 = np.zeros((1, 30, 2))
    assert waymo_section(np.zeros((1, 1, 30, 2)), np.ones((1, 1)), gt30, np.ones((1, 30), bool),
                         np.zeros((1, 30)), np.ones(1), None, np.array([1]), np.full(1, 0.1)) is None  # fmt: skip
