"""Waymo Open Motion metrics: hand-built cases with known answers, properties, and the real record.

References are worked by hand from motion_metrics.cc (waymo-research/waymo-open-dataset @ 99a4cb3f) or
computed here independently (the all-point interpolated AP of PASCAL VOC, brute force).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.evaluation.evaluate import evaluate, load_ground_truth
from dtnt_pipeline.evaluation.schema import predictions_table
from dtnt_pipeline.evaluation.waymo_motion_metrics import (
    CHALLENGE_CONFIG,
    ObjectInputs,
    StepConfig,
    average_precision,
    prediction_future_indices,
    speed_scale,
    step_stats,
    waymo_motion_report,
)
from dtnt_pipeline.evaluation.waymo_section import waymo_section
from dtnt_pipeline.evaluation.waymo_trajectory_type import TrajectoryType, classify_trajectories, map_bucket
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, preprocess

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


def test_evaluate_on_the_real_waymo_record(waymo_file: Path, tmp_path: Path) -> None:
    work = tmp_path / "w"
    preprocess(PreprocessConfig("waymo", (str(waymo_file),)), work, progress=False)
    gt = load_ground_truth(work / "vectors")
    assert gt.future_speed_mps is not None and np.isfinite(gt.future_speed_mps[gt.valid]).all()
    trajectories = []
    for b in range(len(gt.sample_ids)):
        local = np.nan_to_num(gt.future_m[b])[None] + np.array([[[0.0, 0.0]], [[0.0, 40.0]]])
        trajectories.append(to_world(local, gt.origin_m[b, 0], gt.origin_m[b, 1], gt.theta_rad[b]))
    n = len(trajectories)
    table = predictions_table(list(gt.sample_ids), list(gt.scenario_ids), ["t"] * n, trajectories,
                              [np.array([0.8, 0.2])] * n, [t[:, -1] for t in trajectories], "test")  # fmt: skip
    pq.write_table(table, tmp_path / "p.parquet")
    report = evaluate(work / "vectors", tmp_path / "p.parquet")["waymo"]
    kinds = {1: "vehicle", 2: "pedestrian", 3: "cyclist"}
    assert set(report["by_type"]) == {kinds[int(t)] for t in gt.object_type}
    assert report["num_objects"] == n
    assert report["mAP_mean"] == 1.0 and report["soft_mAP_mean"] == 1.0 and report["MR_mean"] == 0.0
    assert report["minADE_mean"] == pytest.approx(0.0, abs=1e-9)


def test_end_speed_falls_back_to_the_last_two_valid_steps() -> None:
    """Without target_future_speed_mps (older work directories) the end speed comes from the positions."""
    from dtnt_pipeline.evaluation.waymo_section import trajectory_types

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


def test_work_directory_without_the_future_speed_column(waymo_file: Path, tmp_path: Path) -> None:
    """A vectors stage written before target_future_speed_mps existed still evaluates (speeds from positions)."""
    import shutil

    work = tmp_path / "w"
    preprocess(PreprocessConfig("waymo", (str(waymo_file),)), work, progress=False)
    old = tmp_path / "old"
    shutil.copytree(work, old)
    for shard in (old / "vectors").glob("part-*.parquet"):
        table = pq.read_table(shard)
        pq.write_table(table.drop(["target_future_speed_mps"]), shard)
    gt_old, gt_new = load_ground_truth(old / "vectors"), load_ground_truth(work / "vectors")
    assert gt_old.future_speed_mps is None and gt_new.future_speed_mps is not None
    local = [np.nan_to_num(gt_new.future_m[b])[None] for b in range(len(gt_new.sample_ids))]
    world = [to_world(x, *gt_new.origin_m[b], gt_new.theta_rad[b]) for b, x in enumerate(local)]
    n = len(world)
    table = predictions_table(list(gt_new.sample_ids), list(gt_new.scenario_ids), ["t"] * n, world,
                              [np.ones(1)] * n, [w[:, -1] for w in world], "test")  # fmt: skip
    pq.write_table(table, tmp_path / "p.parquet")
    before = evaluate(old / "vectors", tmp_path / "p.parquet")["waymo"]
    after = evaluate(work / "vectors", tmp_path / "p.parquet")["waymo"]
    assert before["mAP_mean"] == after["mAP_mean"] == 1.0 and before["num_objects"] == after["num_objects"] == n
