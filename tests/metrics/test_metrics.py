"""Evaluation metrics and NMS: hand-computed cases, published reference values, brute-force cross-checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dtnt_pipeline.metrics import (
    RaggedPoints,
    displacement_metrics,
    expected_goal_metrics,
    metrics_report,
    summarise,
)
from dtnt_pipeline.predict.nms import nms_select, nms_select_batch

# ----------------------------------------------------------------------------------------------------------
# Argoverse-style displacement metrics, hand-computed
#
# gt = (0, 1), (0, 2)
# A = (1, 1), (1, 2)      distances 1, 1     ADE 1.00  FDE 1.0
# B = (0, 4), (0, 2.5)    distances 3, 0.5   ADE 1.75  FDE 0.5
# C = (0, 1), (0, 3)      distances 0, 1     ADE 0.50  FDE 1.0

GT = np.array([[[0.0, 1.0], [0.0, 2.0]]])
A = [[1.0, 1.0], [1.0, 2.0]]
B = [[0.0, 4.0], [0.0, 2.5]]
C = [[0.0, 1.0], [0.0, 3.0]]


def _metrics(cands, probs, k, gt=GT, valid=None, **kw):
    pred = np.array([cands], dtype=np.float64)
    p = None if probs is None else np.array([probs], dtype=np.float64)
    out = displacement_metrics(pred, p, gt, valid, k=k, **kw)
    return {key: value[0] for key, value in out.items()}


def test_min_ade_is_the_ade_of_the_min_fde_candidate():
    m = _metrics([A, B, C], [0.5, 0.3, 0.2], k=3)
    assert m["minFDE"] == pytest.approx(0.5)
    assert m["minADE"] == pytest.approx(1.75)  # B's ADE, not min over candidates (0.5, C's)
    assert m["best_index"] == 1
    assert m["miss"] == 0.0
    assert m["p_best"] == pytest.approx(0.3)
    assert m["brier-minFDE"] == pytest.approx(0.5 + 0.7**2)  # 0.99


def test_top_k_by_probability_and_renormalisation():
    # k=2 keeps A (0.5) and B (0.3): renormalised 0.625 / 0.375; best B: 0.5 + 0.625^2 = 0.890625
    m = _metrics([A, B, C], [0.5, 0.3, 0.2], k=2)
    assert m["minFDE"] == pytest.approx(0.5)
    assert m["p_best"] == pytest.approx(0.375)
    assert m["brier-minFDE"] == pytest.approx(0.890625)
    # B is now the least probable: k=2 keeps A (0.5) and C (0.4); FDE tie 1.0 -> A (first by probability)
    m = _metrics([A, B, C], [0.5, 0.1, 0.4], k=2)
    assert m["minFDE"] == pytest.approx(1.0)
    assert m["minADE"] == pytest.approx(1.0)  # A's ADE, not C's 0.5
    assert m["best_index"] == 0
    assert m["p_best"] == pytest.approx(0.5 / 0.9)
    assert m["brier-minFDE"] == pytest.approx(1.0 + (0.4 / 0.9) ** 2)  # 1.197530...
    # k=1 keeps the most probable only; its probability renormalises to 1, brier = minFDE
    m = _metrics([A, B, C], [0.5, 0.3, 0.2], k=1)
    assert (m["minFDE"], m["minADE"], m["brier-minFDE"]) == pytest.approx((1.0, 1.0, 1.0))


def test_ties_first_wins():
    # without probabilities the input order decides: C before A -> C wins the FDE tie
    m = _metrics([C, A], None, k=2)
    assert m["best_index"] == 0
    assert m["minADE"] == pytest.approx(0.5)
    assert m["p_best"] == pytest.approx(0.5)  # uniform over the kept
    # equal probabilities: stable sort keeps input order, k=1 keeps the first
    m = _metrics([A, B, C], [0.4, 0.2, 0.4], k=1)
    assert m["best_index"] == 0
    m = _metrics([C, B, A], [0.4, 0.2, 0.4], k=1)
    assert m["best_index"] == 0
    assert m["minADE"] == pytest.approx(0.5)


def test_miss_threshold_is_strict():
    gt = np.array([[[0.0, 0.0]]])
    at = _metrics([[[0.0, 2.0]]], None, k=1, gt=gt)
    above = _metrics([[[0.0, np.nextafter(2.0, 3.0)]]], None, k=1, gt=gt)
    assert at["minFDE"] == 2.0 and at["miss"] == 0.0
    assert above["miss"] == 1.0
    assert _metrics([[[0.0, 1.5]]], None, k=1, gt=gt, miss_threshold_m=1.0)["miss"] == 1.0


def test_invalid_gt_steps_ade_over_valid_fde_at_last_valid():
    gt = np.array([[[0.0, 1.0], [0.0, 2.0], [np.nan, np.nan]]])
    valid = np.array([[True, True, False]])
    cand = [[0.0, 2.0], [0.0, 4.0], [np.nan, np.nan]]  # NaN at the invalid step is fine
    m = _metrics([cand], None, k=6, gt=gt, valid=valid)
    assert m["minADE"] == pytest.approx((1.0 + 2.0) / 2)
    assert m["minFDE"] == pytest.approx(2.0)
    # a valid flag set to False on a finite point also drops it: FDE now at step 0
    gt2 = np.array([[[0.0, 1.0], [0.0, 2.0], [0.0, 3.0]]])
    m = _metrics([[[0.0, 2.0], [0.0, 4.0], [0.0, 9.0]]], None, k=6, gt=gt2, valid=np.array([[True, False, False]]))
    assert (m["minADE"], m["minFDE"]) == pytest.approx((1.0, 1.0))


def test_fewer_candidates_than_k_and_unevaluated_samples():
    nan = [[np.nan, np.nan], [np.nan, np.nan]]
    pred = np.array([[A, B, nan], [nan, nan, nan], [A, C, B]])
    probs = np.array([[0.2, 0.1, np.nan], [0.3, 0.3, 0.4], [0.1, 0.2, 0.7]])
    gt = np.repeat(GT, 3, axis=0)
    out = displacement_metrics(pred, probs, gt, None, k=6)
    assert out["evaluated"].tolist() == [True, False, True]
    assert out["minFDE"][0] == pytest.approx(0.5)
    assert out["p_best"][0] == pytest.approx(1 / 3)  # 0.1 / (0.2 + 0.1)
    assert np.isnan(out["minADE"][1]) and out["best_index"][1] == -1
    assert out["best_index"][2] == 2
    s = summarise(out)
    assert s["minFDE"] == pytest.approx(0.5)  # samples 0 and 2 only
    assert s["MR"] == 0.0
    assert s["minADE"] == pytest.approx(1.75)
    # no GT step valid at all: not evaluated
    empty = displacement_metrics(pred[:1], None, np.full((1, 2, 2), np.nan), None, k=6)
    assert not empty["evaluated"][0]
    assert all(math.isnan(v) for v in summarise(empty).values())


def test_metrics_report_names():
    pred = np.array([[A, B, C]])
    report = metrics_report(pred, np.array([[0.5, 0.3, 0.2]]), GT, None)
    assert set(report) == {"k6", "k1"}
    assert set(report["k6"]) == {"minADE", "minFDE", "MR", "brier-minFDE"}
    assert report["k6"]["minFDE"] == pytest.approx(0.5)
    assert report["k1"]["minFDE"] == pytest.approx(1.0)


def _reference_sample(pred, probs, gt, valid, k, thr):
    """Straightforward per-sample loop of the leaderboard rule (argoverse-api style)."""
    idx = [i for i in range(len(pred)) if np.isfinite(pred[i][valid]).all()]
    if probs is not None:
        idx = [i for i in idx if np.isfinite(probs[i])]
        idx = sorted(idx, key=lambda i: -probs[i])[:k]  # sorted() is stable
        p = np.array([probs[i] for i in idx])
        p = p / p.sum() if p.sum() > 0 else np.full(len(idx), 1 / len(idx))
    else:
        idx = idx[:k]
        p = np.full(len(idx), 1 / len(idx))
    last = np.nonzero(valid)[0][-1]
    best, best_fde = 0, math.inf
    for j, i in enumerate(idx):
        fde = math.hypot(*(pred[i][last] - gt[last]))
        if fde < best_fde:
            best, best_fde = j, fde
    d = np.hypot(*(pred[idx[best]][valid] - gt[valid]).T)
    return d.mean(), best_fde, float(best_fde > thr), best_fde + (1 - p[best]) ** 2


@pytest.mark.parametrize("with_probs", [True, False])
def test_vectorised_matches_reference_loop(with_probs):
    rng = np.random.default_rng(0)
    b, kk, t = 40, 8, 5
    pred = np.round(rng.normal(0, 2, (b, kk, t, 2)), 0)  # integer grid -> many exact FDE ties
    gt = np.round(rng.normal(0, 2, (b, t, 2)), 0)
    valid = rng.random((b, t)) < 0.8
    valid[:, 0] = True
    pred[rng.random((b, kk)) < 0.2] = np.nan
    pred[:, 0] = 0.0  # at least one candidate everywhere
    probs = np.round(rng.random((b, kk)), 1) if with_probs else None
    for k in (1, 3, 6, 10):
        out = displacement_metrics(pred, probs, gt, valid, k=k)
        for i in range(b):
            ref = _reference_sample(pred[i], None if probs is None else probs[i], gt[i], valid[i], k, 2.0)
            got = (out["minADE"][i], out["minFDE"][i], out["miss"][i], out["brier-minFDE"][i])
            assert got == pytest.approx(ref), (k, i)


# ----------------------------------------------------------------------------------------------------------
# Cross-check with argoverse-api's published unit test: argoverse/argoverse-api,
# tests/test_eval_forecasting.py::test_compute_forecasting_metric (max_n_guesses=2, horizon=30,
# miss_threshold=1.0). Its inputs, rewritten compactly: forecast 1 = gt + (1, 0) at every step; forecast 2 =
# gt + (2, 0) for the first 23 steps, then (98..103, 3960). Expected (rounded to 2 decimals there):
# case 1 (both, probs 0.8 / 0.2): minADE 1.0, minFDE 1.0, MR 0.0, p-minADE 1.22, p-minFDE 1.22, p-MR 0.20;
# case 2 (forecast 2 only, prob 1.0): minADE 3.23, minFDE 11.31, MR 1.0, p-* identical.
# p-minFDE = minFDE + min(-ln p_best, -ln 0.05) and p-MR = 1 if miss else 1 - p_best are argoverse-api's
# eval_forecasting.py definitions, rebuilt here from our p_best; brier-minFDE is not in that test, so case 1
# checks 1.0 + (1 - 0.8)^2 = 1.04 from the same file's formula.

AV_GT_X = [93] * 11 + [94] * 10 + [95] * 3 + [94] * 4 + [95] * 2
AV_GT_Y = [3979, 3978, 3977, 3976, 3976, 3975, 3974, 3973, 3972, 3971, 3970, 3969, 3969, 3968, 3967]
AV_GT_Y += [3966, 3966, 3965, 3964, 3963, 3962, 3961, 3960, 3959, 3957, 3957, 3956, 3955, 3953, 3952]


def _argoverse_case():
    gt = np.stack([AV_GT_X, AV_GT_Y], axis=1).astype(np.float64)
    f1 = gt + np.array([1.0, 0.0])
    f2 = gt + np.array([2.0, 0.0])
    f2[23:] = np.stack([[98, 98, 99, 100, 101, 102, 103], [3960] * 7], axis=1)
    return gt, f1, f2


def _p_metrics(m):
    penalty = min(-math.log(m["p_best"]), -math.log(0.05))
    p_mr = 1.0 if m["miss"] else 1.0 - m["p_best"]
    return round(m["minADE"] + penalty, 2), round(m["minFDE"] + penalty, 2), round(p_mr, 2)


def test_argoverse_api_published_values():
    gt, f1, f2 = _argoverse_case()
    assert gt.shape == (30, 2)
    m = _metrics([f1, f2], [0.8, 0.2], k=2, gt=gt[None], miss_threshold_m=1.0)
    assert (round(m["minADE"], 2), round(m["minFDE"], 2), m["miss"]) == (1.0, 1.0, 0.0)
    assert _p_metrics(m) == (1.22, 1.22, 0.2)
    assert m["brier-minFDE"] == pytest.approx(1.04)
    m = _metrics([f2], [1.0], k=2, gt=gt[None], miss_threshold_m=1.0)
    assert (round(m["minADE"], 2), round(m["minFDE"], 2), m["miss"]) == (3.23, 11.31, 1.0)
    assert _p_metrics(m) == (3.23, 11.31, 1.0)


# ----------------------------------------------------------------------------------------------------------
# Expected metrics against a known endpoint distribution


def test_expected_goal_metrics_hand_case():
    goals = np.array([[[0.0, 0.0], [10.0, 0.0]]])
    draws = [np.array([[1.0, 0.0], [0.0, 3.0], [10.0, 0.5], [5.0, 0.0], [12.0, 0.0]])]
    # nearest distances 1, 3, 0.5, 5, 2 (exactly the threshold: not a miss)
    out = expected_goal_metrics(goals, draws, miss_threshold_m=2.0)
    assert out["expected_minFDE"][0] == pytest.approx((1 + 3 + 0.5 + 5 + 2) / 5)
    assert out["expected_MR"][0] == pytest.approx(2 / 5)
    weighted = expected_goal_metrics(goals, draws, draw_weights=[np.array([1.0, 0, 0, 1.0, 0])])
    assert weighted["expected_minFDE"][0] == pytest.approx(3.0)
    assert weighted["expected_MR"][0] == pytest.approx(0.5)


def test_expected_goal_metrics_matches_brute_force():
    rng = np.random.default_rng(1)
    b, kk = 25, 6
    goals = rng.normal(0, 4, (b, kk, 2))
    goals[rng.random((b, kk)) < 0.3] = np.nan
    goals[3] = np.nan  # a sample without goals
    draws = [rng.normal(0, 4, (int(rng.integers(0, 30)), 2)) for _ in range(b)]
    draws[5] = np.zeros((0, 2))  # a sample without draws
    weights = [rng.random(len(d)) for d in draws]
    out = expected_goal_metrics(goals, RaggedPoints.from_list(draws), miss_threshold_m=2.0, draw_weights=weights)
    for i in range(b):
        g = goals[i][np.isfinite(goals[i]).all(1)]
        if len(g) == 0 or len(draws[i]) == 0:
            assert np.isnan(out["expected_MR"][i]) and np.isnan(out["expected_minFDE"][i])
            continue
        dmin = [min(math.hypot(*(y - gk)) for gk in g) for y in draws[i]]
        w = weights[i]
        assert out["expected_minFDE"][i] == pytest.approx(np.dot(w, dmin) / w.sum())
        assert out["expected_MR"][i] == pytest.approx(np.dot(w, np.array(dmin) > 2.0) / w.sum())


# ----------------------------------------------------------------------------------------------------------
# NMS
#
# goals on the x axis at 0, 1, 2, 3, 10 with probabilities 0.1, 0.4, 0.3, 0.05, 0.15; threshold 1.5 m:
# pick 1 (0.4) -> suppresses 0 and 2 (1 m away); pick 4 (0.15); pick 3 (0.05); nothing left.

LINE = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [10.0, 0.0]])
LINE_P = np.array([0.1, 0.4, 0.3, 0.05, 0.15])


def test_nms_greedy_and_fill():
    assert nms_select(LINE, LINE_P, k=3, threshold_m=1.5).tolist() == [1, 4, 3]
    # k=4: greedy gives 3, the fill adds the most probable suppressed goal (2, p=0.3), then 0
    assert nms_select(LINE, LINE_P, k=4, threshold_m=1.5).tolist() == [1, 4, 3, 2]
    assert nms_select(LINE, LINE_P, k=5, threshold_m=1.5).tolist() == [1, 4, 3, 2, 0]
    # a larger radius: 1 suppresses 0, 2, 3 (3 is 2 m away) -> [1, 4] then fill 2, 0
    assert nms_select(LINE, LINE_P, k=4, threshold_m=2.5).tolist() == [1, 4, 2, 0]
    assert nms_select(LINE, LINE_P, k=2, threshold_m=0.0).tolist() == [1, 2]  # no suppression


def test_nms_threshold_strict_ties_and_short_input():
    two = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert nms_select(two, np.array([0.6, 0.4]), k=2, threshold_m=1.0).tolist() == [0, 1]  # d == thr survives
    assert nms_select(two, np.array([0.5, 0.5]), k=1, threshold_m=5.0).tolist() == [0]  # tie: lower index
    assert nms_select(two, np.array([0.5, 0.5]), k=6, threshold_m=5.0).tolist() == [0, 1]  # only 2 goals
    assert nms_select(np.zeros((0, 2)), np.zeros(0), k=3, threshold_m=1.0).tolist() == []


def _nms_reference(goals, probs, k, thr):
    """Plain Python loop of the same rule."""
    order = sorted(range(len(goals)), key=lambda i: -probs[i])
    alive, picked = list(order), []
    while alive and len(picked) < k:
        j = alive.pop(0)
        picked.append(j)
        alive = [i for i in alive if math.hypot(*(goals[i] - goals[j])) >= thr]
    rest = [i for i in order if i not in picked]
    return (picked + rest)[:k]


def test_nms_batch_matches_reference_and_padding():
    rng = np.random.default_rng(2)
    b, n = 30, 40
    goals = np.round(rng.uniform(0, 8, (b, n, 2)), 1)
    probs = np.round(rng.random((b, n)), 2)  # ties occur
    valid = rng.random((b, n)) < 0.9
    got = nms_select_batch(goals, probs, k=6, threshold_m=2.0, valid=valid)
    for i in range(b):
        idx = np.nonzero(valid[i])[0]
        ref = _nms_reference(goals[i][idx], probs[i][idx], 6, 2.0)
        assert got[i].tolist() == idx[ref].tolist()
    few = nms_select_batch(goals[:2, :3], probs[:2, :3], k=5, threshold_m=1.0)
    assert few.shape == (2, 5) and (few[:, 3:] == -1).all()
