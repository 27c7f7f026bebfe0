"""dtnt synth multimodality (issue 16): the share of targets with two likely endpoints in different directions,
computed here from the written files alone (truth draws + the raw CSV's target position), the speed spread,
the renamed lane-sequence figure, and hand-worked cases of synth/modes.py."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.synth.modes import along_track_spread_m, bearing_spread_deg, is_multimodal, likely_endpoints
from dtnt_pipeline.synth.run import SynthConfig, run_synth
from tests.support import invoke

N = 64
SEED = 21


@pytest.fixture(scope="module")
def av1_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """N Argoverse 1 scenarios with 128 draws each, --stats."""
    out = tmp_path_factory.mktemp("mm") / "av1"
    run_synth(SynthConfig("argoverse1", N, str(out), seed=SEED, num_futures=128, workers=2, stats=True))
    return out


def _agent_now(csv_path: Path) -> tuple[float, float]:
    """The AGENT's position at its 20th timestamp (the last observed of Argoverse 1), read from the CSV."""
    rows = [r for r in csv.DictReader(csv_path.open()) if r["OBJECT_TYPE"] == "AGENT"]
    rows.sort(key=lambda r: float(r["TIMESTAMP"]))
    return float(rows[19]["X"]), float(rows[19]["Y"])


def _brute_force_multimodal(draws: list[tuple[float, float]], origin: tuple[float, float]) -> bool:
    """The issue's definition, point by point in plain Python."""
    n = len(draws)
    likely = []
    for px, py in draws:
        if math.hypot(px - origin[0], py - origin[1]) <= 5.0:
            continue
        support = sum(1 for qx, qy in draws if math.hypot(px - qx, py - qy) <= 2.0)
        if support >= 0.1 * n:
            likely.append(math.atan2(py - origin[1], px - origin[0]))
    for a in likely:
        for b in likely:
            d = abs(a - b) % (2 * math.pi)
            if math.degrees(min(d, 2 * math.pi - d)) > 25.0:
                return True
    return False


def test_multimodal_share_from_files(av1_set: Path) -> None:
    truth = pq.read_table(av1_set / "truth.parquet").to_pylist()
    flags = []
    for row in truth:
        origin = _agent_now(av1_set / "data" / f"{row['scenario_id']}.csv")
        assert origin == pytest.approx(tuple(row["target_now"]), abs=1e-9)
        flags.append(_brute_force_multimodal([tuple(p) for p in row["future_endpoints"]], origin))
    share = float(np.mean(flags))
    assert share >= 0.4
    stats = json.loads((av1_set / "stats.json").read_text())
    assert stats["multimodal_endpoints"]["share"] == pytest.approx(share, abs=1e-12)
    assert "plausible_routes" not in stats
    assert "next segment" in stats["lane_sequences"]["definition"]
    # the lane-sequence figure counts more than distinct directions
    assert stats["lane_sequences"]["share_two_or_more"] >= share


def test_speed_spread(av1_set: Path) -> None:
    """Along-track endpoint spread of the most frequent route: real-like metres at 3 s, computed by hand."""
    truth = pq.read_table(av1_set / "truth.parquet", columns=["future_endpoints", "draw_route"]).to_pylist()
    spreads = []
    for row in truth:
        pts = np.array(row["future_endpoints"])
        routes = np.array(row["draw_route"])
        top = np.bincount(routes).argmax()
        p = pts[routes == top] - pts[routes == top].mean(axis=0)
        cov = p.T @ p / len(p)
        largest = 0.5 * (cov[0, 0] + cov[1, 1]) + math.sqrt(0.25 * (cov[0, 0] - cov[1, 1]) ** 2 + cov[0, 1] ** 2)
        spreads.append(math.sqrt(largest))
    assert 1.5 <= float(np.median(spreads)) <= 6.0
    stats = json.loads((av1_set / "stats.json").read_text())
    assert stats["along_track_spread_m"]["p50"] == pytest.approx(float(np.median(spreads)), rel=1e-9)


def test_cli_reports_the_share(tmp_path: Path) -> None:
    code, text = invoke(["synth", "--format", "argoverse1", "--scenarios", "6", "--out", str(tmp_path / "o"),
                         "--futures", "16", "--stats"])  # fmt: skip
    assert code == 0, text
    assert "multimodal targets" in text and "lane sequences (incl. the same road's next segment)" in text


# ----------------------------------------------------------------------------------- hand-worked cases
def _cluster(center: tuple[float, float], count: int, rng: np.random.Generator, sigma: float = 0.3) -> np.ndarray:
    return np.asarray(center) + sigma * rng.standard_normal((count, 2))


def test_two_directions() -> None:
    rng = np.random.default_rng(0)
    ahead = _cluster((30.0, 0.0), 60, rng)
    angle = math.radians(40.0)
    turn = _cluster((20 * math.cos(angle), 20 * math.sin(angle)), 40, rng)
    draws = np.concatenate([ahead, turn])
    assert is_multimodal(draws, np.zeros(2))
    assert bearing_spread_deg(draws, np.zeros(2)) == pytest.approx(40.0, abs=5.0)  # the largest pair over both clusters
    assert _brute_force_multimodal([tuple(p) for p in draws], (0.0, 0.0))


def test_same_direction_two_speeds_is_not_multimodal() -> None:
    rng = np.random.default_rng(1)
    draws = np.concatenate([_cluster((20.0, 0.0), 50, rng), _cluster((35.0, 1.0), 50, rng)])
    assert not is_multimodal(draws, np.zeros(2))
    assert bearing_spread_deg(draws, np.zeros(2)) < 5.0


def test_thresholds() -> None:
    rng = np.random.default_rng(2)
    main = _cluster((30.0, 0.0), 91, rng, 0.1)
    rare = _cluster((0.0, 30.0), 9, rng, 0.1)  # 9% < 10%: not a likely endpoint
    assert not is_multimodal(np.concatenate([main, rare]), np.zeros(2))
    assert is_multimodal(np.concatenate([main[:90], _cluster((0.0, 30.0), 10, rng, 0.1)]), np.zeros(2))
    near = _cluster((0.0, 4.0), 40, rng, 0.1)  # within 5 m of the target: excluded
    draws = np.concatenate([main[:60], near])
    assert likely_endpoints(draws, np.zeros(2)).sum() == 60
    assert not is_multimodal(draws, np.zeros(2))
    # at a smaller radius the spread-out cluster no longer holds 10% of the draws within it
    wide = np.concatenate([main[:80], _cluster((0.0, 30.0), 20, rng, 1.5)])
    assert likely_endpoints(wide, np.zeros(2), radius_m=0.3)[80:].sum() == 0
    assert is_multimodal(wide, np.zeros(2))


def test_along_track_spread_hand_worked() -> None:
    pts = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [50.0, 50.0]])
    routes = np.array([1, 1, 1, 0])
    assert along_track_spread_m(pts, routes) == pytest.approx(math.sqrt(8.0 / 3.0))
    assert along_track_spread_m(pts[:1], routes[:1]) == 0.0


def test_intent_factors_have_the_rare_tail() -> None:
    """Future draws' desired-speed factors: log-normal, except RARE_INTENT_SHARE of hard braking (0-50%) or
    speeding up (130-180%), RARE_BRAKE of them braking."""
    from dtnt_pipeline.synth import simulate

    factors = simulate._intent_factors(200_000, np.random.default_rng(0))
    brake, speed_up = factors < 0.5, (factors >= 1.3) & (factors <= 1.8)
    rare = simulate.RARE_INTENT_SHARE
    # the log-normal (sigma 0.15) puts 3.4e-6 below 0.5 and 4% in [1.3, 1.8]
    assert brake.mean() == pytest.approx(rare * simulate.RARE_BRAKE, abs=0.005)
    usual_share = math.erfc(math.log(1.3) / (simulate.FUTURE_SPEED_SIGMA * math.sqrt(2))) / 2
    usual_share -= math.erfc(math.log(1.8) / (simulate.FUTURE_SPEED_SIGMA * math.sqrt(2))) / 2
    want = rare * (1 - simulate.RARE_BRAKE) + (1 - rare) * usual_share
    assert speed_up.mean() == pytest.approx(want, abs=0.005)
    assert factors.min() >= 0.0 and np.median(factors) == pytest.approx(1.0, abs=0.02)


def test_six_goals_cannot_cover_every_future(av1_set: Path) -> None:
    """The futures have a tail: the optimiser's six goals on the truth draws themselves (MR objective, 2 m) miss
    a few percent of them, as on real data, not ~0."""
    from dtnt_pipeline.optimize.api import optimize_goal_set
    from dtnt_pipeline.optimize.settings import Budget, Objective

    budget = Budget(time_ms=None, max_evals=20_000, seed=0)  # a true cap (issue 25); 400 was nominal
    misses = []
    for row in pq.read_table(av1_set / "truth.parquet", columns=["future_endpoints"]).to_pylist():
        draws = np.array(row["future_endpoints"], dtype=np.float64)
        goals = optimize_goal_set(draws, np.full(len(draws), 1.0 / len(draws)), Objective(k=6), budget).goals
        # miss share by hand: draws farther than 2 m from every goal
        d = np.hypot(*(draws[:, None, :] - goals[None, :, :]).transpose(2, 0, 1)).min(axis=1)
        misses.append(float((d > 2.0).mean()))
    assert 0.015 <= float(np.mean(misses)) <= 0.08  # 3.1% here; 0.95% before the rare intents
