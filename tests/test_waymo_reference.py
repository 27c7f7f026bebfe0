"""Waymo miss rate on hand-built turning trajectories and, through `evaluate()`, on the real Waymo record.

Expected values are worked out here from the challenge rule (motion_metrics.cc): at the horizon step the error
is rotated into the GT heading AT THAT STEP; a hit needs |lateral| <= lat * scale and |longitudinal| <=
lon * scale, scale = 0.5 below 1.4 m/s, 1.0 above 11 m/s, linear between; thresholds (1.0, 2.0) m at 3 s,
(1.8, 3.6) m at 5 s, (3.0, 6.0) m at 8 s. Future index i lies (i + 1) * dt after the current step.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.evaluation.evaluate import evaluate, load_ground_truth
from dtnt_pipeline.evaluation.metrics import waymo_miss, waymo_report, waymo_speed_scale
from dtnt_pipeline.evaluation.schema import predictions_table
from dtnt_pipeline.raw.tfrecord import iter_tfrecord
from dtnt_pipeline.raw.waymo_proto import decode_scenario
from dtnt_pipeline.vectors.run import PreprocessConfig, preprocess

HORIZONS = {"3s": (1.0, 2.0), "5s": (1.8, 3.6), "8s": (3.0, 6.0)}


def _scale(speed: float) -> float:
    return min(1.0, max(0.5, 0.5 + 0.5 * (speed - 1.4) / (11.0 - 1.4)))


def _offset(heading: float, lateral: float, longitudinal: float) -> np.ndarray:
    """A world offset given in the frame of `heading` (x along it, y to its left)."""
    return longitudinal * np.array([math.cos(heading), math.sin(heading)]) + lateral * np.array(
        [-math.sin(heading), math.cos(heading)]
    )


# --------------------------------------------------------------------------- hand-built turning trajectories

DT = 0.5
T = 16  # 8 s at 2 Hz: the horizons are future indices 5, 9 and 15
STEP = {"3s": 5, "5s": 9, "8s": 15}


def _turning_sample(speed: float, lat_share: float, lon_share: float, turn_rad: float = 0.5):
    """GT on a left turn whose heading grows by turn_rad per step; one candidate that, at each horizon step, sits
    at (lat_share * lat, lon_share * lon) * scale in the GT heading frame of that step and 10 m off elsewhere."""
    heading = turn_rad * np.arange(T)
    gt = np.cumsum(np.column_stack([np.cos(heading), np.sin(heading)]) * 3.0, axis=0)
    pred = gt + 10.0
    for key, j in STEP.items():
        lat, lon = HORIZONS[key]
        pred[j] = gt[j] + _offset(heading[j], lat_share * lat * _scale(speed), lon_share * lon * _scale(speed))
    return pred, gt, heading


def _run(cases: list[tuple[float, float, float]], k: int = 6) -> dict[str, np.ndarray]:
    preds, gts, headings = zip(*(_turning_sample(*c) for c in cases), strict=True)
    speeds = np.array([c[0] for c in cases])
    return waymo_miss(np.stack(preds)[:, None], None, np.stack(gts), None, np.stack(headings), speeds, DT, k=k)


@pytest.mark.parametrize("speed, scale", [(0.5, 0.5), (6.2, 0.75), (20.0, 1.0)])
def test_turning_corners_hit_and_beyond_them_miss(speed: float, scale: float) -> None:
    assert _scale(speed) == pytest.approx(scale) and waymo_speed_scale(speed) == pytest.approx(scale)
    inside = [(speed, a * 0.97, b * 0.97) for a in (1, -1) for b in (1, -1)]  # the four corners of the box
    outside = [(speed, 1.05, 0.5), (speed, -1.05, -0.5), (speed, 0.5, 1.05), (speed, -0.5, -1.05)]
    out = _run(inside + outside)
    for key in ("miss_3s", "miss_5s", "miss_8s"):
        np.testing.assert_array_equal(out[key], [0.0] * 4 + [1.0] * 4)
    report = waymo_report(out)
    assert report == {"MR_3s": 0.5, "MR_5s": 0.5, "MR_8s": 0.5, "MR_mean": 0.5}


def test_speed_scale_by_hand() -> None:
    speeds = np.array([0.0, 1.4, 3.8, 6.2, 8.6, 11.0, 30.0, np.nan])
    want = [0.5, 0.5, 0.625, 0.75, 0.875, 1.0, 1.0]
    np.testing.assert_allclose(waymo_speed_scale(speeds)[:-1], want, atol=1e-12)
    assert np.isnan(waymo_speed_scale(speeds)[-1])


def test_the_heading_is_taken_at_the_horizon_step_not_before() -> None:
    # slow turn (0.2 rad per step): a box corner reached with the heading one step early or late is outside
    for turn in (0.2, -0.2):
        preds, gts, heads = zip(*(_turning_sample(20.0, a * 0.97, b * 0.97, turn) for a in (1, -1) for b in (1, -1)),
                                strict=True)  # fmt: skip
        gt, heading = np.stack(gts), np.stack(heads)
        pred = np.stack(preds)[:, None]
        assert np.all(waymo_miss(pred, None, gt, None, heading, 20.0, DT, k=1)["miss_5s"] == 0.0)
        shifted = np.roll(heading, 1, axis=1)  # what a one-step-early heading would see
        assert np.any(waymo_miss(pred, None, gt, None, shifted, 20.0, DT, k=1)["miss_5s"] == 1.0)
        constant = np.repeat(heading[:, :1], T, axis=1)  # the current heading for every step
        assert np.any(waymo_miss(pred, None, gt, None, constant, 20.0, DT, k=1)["miss_8s"] == 1.0)


def test_any_of_k_by_probability_and_invalid_steps() -> None:
    hit, _, _ = _turning_sample(20.0, 0.5, 0.5)
    miss, gt, heading = _turning_sample(20.0, 1.5, 0.0)
    pred = np.stack([miss, hit])[None]
    both = waymo_miss(pred, np.array([[0.7, 0.3]]), gt[None], None, heading[None], 20.0, DT, k=2)
    assert [both[key][0] for key in ("miss_3s", "miss_5s", "miss_8s")] == [0.0, 0.0, 0.0]
    top1 = waymo_miss(pred, np.array([[0.7, 0.3]]), gt[None], None, heading[None], 20.0, DT, k=1)
    assert [top1[key][0] for key in ("miss_3s", "miss_5s", "miss_8s")] == [1.0, 1.0, 1.0]
    swapped = waymo_miss(pred, np.array([[0.3, 0.7]]), gt[None], None, heading[None], 20.0, DT, k=1)
    assert swapped["miss_3s"][0] == 0.0
    valid = np.ones((1, T), dtype=bool)
    valid[0, STEP["5s"]] = False  # GT invalid at 5 s: no measurement there, the others still count
    part = waymo_miss(pred, np.array([[0.7, 0.3]]), gt[None], valid, heading[None], 20.0, DT, k=1)
    assert part["miss_3s"][0] == 1.0 and np.isnan(part["miss_5s"][0]) and part["miss_8s"][0] == 1.0
    report = waymo_report(part)
    assert math.isnan(report.pop("MR_5s")) and report == {"MR_3s": 1.0, "MR_8s": 1.0, "MR_mean": 1.0}
    # 5 s at 0.5 s steps is index 9; at 1 s steps it would be index 4
    coarse = waymo_miss(pred, None, gt[None], None, heading[None], 20.0, 1.0, k=2)
    assert coarse["miss_5s"][0] == 1.0 and coarse["miss_8s"][0] == 1.0


# --------------------------------------------------------------------------- the real Waymo record, evaluate()

# per target: (lateral share, longitudinal share) of the thresholds at 3 s, 5 s, 8 s
DESIGN = [
    {"3s": (0.9, 0.9), "5s": (-0.9, 0.5), "8s": (0.3, -0.9)},  # hit, hit, hit
    {"3s": (1.1, 0.0), "5s": (0.9, -0.9), "8s": (0.0, 1.1)},  # miss, hit, miss
    {"3s": (0.0, -1.1), "5s": (-1.2, 0.0), "8s": (0.5, 0.5)},  # miss, miss, hit
]


@pytest.fixture(scope="module")
def waymo_work(waymo_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("waymo_eval")
    preprocess(PreprocessConfig(format="waymo", inputs=(str(waymo_file),)), work, progress=False)
    return work


def _designed_predictions(waymo_file: Path, work: Path) -> tuple[Path, dict[str, float], list[float]]:
    """World-frame predictions from the raw proto (GT + designed offsets), the hand-computed Waymo MRs and each
    target's final displacement (metres)."""
    proto = decode_scenario(next(iter(iter_tfrecord(waymo_file))).data)
    now = proto.current_time_index
    gt = load_ground_truth(work / "vectors")
    ids, scen, trajectories, goals = [], [], [], []
    misses: dict[str, list[float]] = {key: [] for key in HORIZONS}
    final = []
    for request, design in zip(proto.tracks_to_predict, DESIGN, strict=True):
        track = proto.tracks[request.track_index]
        states = track.states[now + 1 :]
        scale = _scale(math.hypot(track.states[now].velocity_x, track.states[now].velocity_y))
        world = np.array([(s.center_x, s.center_y) for s in states])
        pred = world.copy()
        for key, (lat_share, lon_share) in design.items():
            j = int(key[0]) * 10 - 1
            lat, lon = HORIZONS[key]
            pred[j] = world[j] + _offset(states[j].heading, lat_share * lat * scale, lon_share * lon * scale)
            if states[j].valid:
                misses[key].append(float(abs(lat_share) > 1 or abs(lon_share) > 1))
        last = max(i for i, s in enumerate(states) if s.valid)
        final.append(float(np.hypot(*(pred[last] - world[last]))))
        sid = next(s for s in gt.sample_ids if s.endswith(f"/{track.id}"))
        ids.append(sid)
        scen.append(proto.scenario_id)
        trajectories.append(pred[None])
        goals.append(pred[None, -1])
    table = predictions_table(ids, scen, ["t"] * len(ids), trajectories, [np.ones(1)] * len(ids), goals, "test")
    path = work / "designed.parquet"
    pq.write_table(table, path)
    rates = {f"MR_{key}": float(np.mean(v)) for key, v in misses.items()}
    rates["MR_mean"] = float(np.mean(list(rates.values())))
    return path, rates, final


def test_evaluate_waymo_branch_on_the_real_record(waymo_file: Path, waymo_work: Path) -> None:
    path, rates, final = _designed_predictions(waymo_file, waymo_work)
    report = evaluate(waymo_work / "vectors", path)
    assert report["num_predicted"] == 3
    assert report["waymo"] == pytest.approx(rates, abs=1e-9)
    assert rates["MR_3s"] > 0 and rates["MR_8s"] < 1  # the design separates the horizons
    assert report["k6"]["minFDE"] == pytest.approx(np.mean(final), abs=1e-4)
    for threshold in (0.5, 3.0):
        other = evaluate(waymo_work / "vectors", path, miss_threshold_m=threshold)
        assert other["miss_threshold_m"] == threshold
        assert other["k6"]["MR"] == pytest.approx(np.mean([f > threshold for f in final]))
        assert other["waymo"] == pytest.approx(rates, abs=1e-9)  # the Waymo rule has its own thresholds
