"""Trajectory-prediction metrics (numpy only, vectorised over samples).

Every coordinate argument is in one common frame (normally the sample's normalised frame, metres); the
metrics are invariant to the choice as long as predictions, ground truth and headings share it.

Argoverse 1 leaderboard conventions (argoverse-api
``argoverse/evaluation/eval_forecasting.py``, ``get_displacement_errors_and_miss_rate``):

- with probabilities, candidates are sorted by probability, descending and stable (equal probabilities keep
  their input order), the top k are kept and their probabilities renormalised to sum to 1; without
  probabilities the first k candidates are kept and each gets probability 1 / (number kept);
- the best candidate is the one with the minimum FDE, the first one (in the kept order) winning ties;
- minFDE is its FDE and minADE is ITS ADE (not the minimum ADE over candidates; the paper's prose says
  "minimum ADE", the leaderboard computes the ADE of the minimum-FDE candidate, and so do we);
- a miss is minFDE > threshold (strict; 2.0 m on the leaderboard);
- brier-minFDE = minFDE + (1 - p_best)^2 with p_best the renormalised probability of the best candidate.

Extensions beyond Argoverse (whose futures are always complete and whose K is always at least k):

- invalid ground-truth steps (``gt_valid`` False, or a non-finite ``gt`` point) are skipped: ADE is the mean
  over the valid steps, FDE is taken at the LAST VALID step; a sample with no valid step is not evaluated;
- a candidate is absent when its probability is NaN or any of its points at a valid ground-truth step is
  non-finite (pad missing candidates with NaN); absent candidates are never kept, so a sample with fewer
  than k candidates is scored on the ones it has; a sample with none is not evaluated;
- a sample that is not evaluated gets NaN metrics, ``best_index`` -1 and ``evaluated`` False, and the
  reducers leave it out;
- when the kept probabilities sum to 0 they are replaced by uniform ones (as Waymo's metrics do).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

MISS_THRESHOLD_M = 2.0
REPORT_KS = (6, 1)
SUMMARY_KEYS = ("minADE", "minFDE", "MR", "brier-minFDE")

# Waymo Open Motion Dataset miss rate: (horizon_s, lateral_threshold_m, longitudinal_threshold_m).
WAYMO_STEPS: tuple[tuple[float, float, float], ...] = ((3.0, 1.0, 2.0), (5.0, 1.8, 3.6), (8.0, 3.0, 6.0))
WAYMO_SPEED_BOUNDS_MPS = (1.4, 11.0)
WAYMO_SPEED_SCALES = (0.5, 1.0)

_DRAW_CHUNK = 1 << 16  # draws per block in expected_goal_metrics (bounds memory at ~chunk * K * 16 bytes)


# ----------------------------------------------------------------------------------------------------------
# Candidate selection shared by the Argoverse and Waymo metrics


@dataclass(frozen=True)
class _TopK:
    """The kept candidates of every sample, in kept order (k' = min(k, K))."""

    pred: np.ndarray  # (B, k', T, 2) float64 metres
    probs: np.ndarray  # (B, k') float64, renormalised over present candidates, 0 where absent
    present: np.ndarray  # (B, k') bool
    order: np.ndarray  # (B, k') int64, index of each kept candidate on the input K axis


def _validate(
    pred: np.ndarray, probs: np.ndarray | None, gt: np.ndarray, gt_valid: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """Arrays as float64 / bool with checked shapes; the validity mask also drops non-finite GT points."""
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.ndim != 4 or pred.shape[-1] != 2:
        raise ValueError(f"pred must be (B, K, T, 2), got {pred.shape}")
    b, k, t, _ = pred.shape
    if t == 0:
        raise ValueError("pred and gt need at least one future step")
    if gt.shape != (b, t, 2):
        raise ValueError(f"gt must be {(b, t, 2)}, got {gt.shape}")
    valid = np.isfinite(gt).all(-1)
    if gt_valid is not None:
        gt_valid = np.asarray(gt_valid, dtype=bool)
        if gt_valid.shape != (b, t):
            raise ValueError(f"gt_valid must be {(b, t)}, got {gt_valid.shape}")
        valid &= gt_valid
    if probs is not None:
        probs = np.asarray(probs, dtype=np.float64)
        if probs.shape != (b, k):
            raise ValueError(f"probs must be {(b, k)}, got {probs.shape}")
        if np.any(probs < 0):
            raise ValueError("probs must be non-negative")
    return pred, probs, gt, valid


def _renormalise(p: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """(B, k) probabilities summing to 1 over kept entries per row; uniform where a row sums to 0."""
    total = p.sum(axis=1, keepdims=True)
    count = np.maximum(kept.sum(axis=1, keepdims=True), 1)
    uniform = np.where(kept, 1.0 / count, 0.0)
    return np.where(total > 0, p / np.where(total > 0, total, 1.0), uniform)


def _select_top_k(pred: np.ndarray, probs: np.ndarray | None, valid: np.ndarray, k: int) -> _TopK:
    """Keep the k most probable present candidates (stable), or the first k present ones without probs."""
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    present = (np.isfinite(pred).all(-1) | ~valid[:, None, :]).all(-1)
    raw = np.ones(present.shape) if probs is None else probs
    present &= np.isfinite(raw)
    key = np.where(present, raw, -np.inf)
    order = np.argsort(-key, axis=1, kind="stable")[:, :k]
    kept = np.take_along_axis(present, order, axis=1)
    p = np.where(kept, np.take_along_axis(raw, order, axis=1), 0.0)
    kept_pred = np.take_along_axis(pred, order[:, :, None, None], axis=1)
    return _TopK(pred=kept_pred, probs=_renormalise(p, kept), present=kept, order=order)


def _candidate_errors(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ADE over valid steps and FDE at the last valid step: two (B, k) arrays in metres (junk where the
    sample has no valid step or the candidate is absent)."""
    with np.errstate(invalid="ignore"):
        diff = pred - gt[:, None]
    dist = np.hypot(diff[..., 0], diff[..., 1])  # (B, k, T)
    count = np.maximum(valid.sum(axis=1), 1)
    ade = np.where(valid[:, None, :], dist, 0.0).sum(axis=-1) / count[:, None]
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    fde = np.take_along_axis(dist, last[:, None, None], axis=2)[..., 0]
    return ade, fde


def _pick(values: np.ndarray, index: np.ndarray) -> np.ndarray:
    """values[b, index[b]] for (B, k) values and (B,) indices."""
    return np.take_along_axis(values, index[:, None], axis=1)[:, 0]


# ----------------------------------------------------------------------------------------------------------
# Argoverse 1 displacement metrics


def displacement_metrics(
    pred: np.ndarray,
    probs: np.ndarray | None,
    gt: np.ndarray,
    gt_valid: np.ndarray | None,
    *,
    k: int,
    miss_threshold_m: float = MISS_THRESHOLD_M,
) -> dict[str, np.ndarray]:
    """Per-sample Argoverse 1 leaderboard metrics (conventions in the module docstring).

    Args:
        pred: (B, K, T, 2) float metres, K candidate trajectories per sample; NaN pads missing candidates.
        probs: (B, K) non-negative candidate scores (need not sum to 1; NaN marks a missing candidate), or
            None to keep the first k candidates with uniform probabilities.
        gt: (B, T, 2) float metres, ground-truth future.
        gt_valid: (B, T) bool, or None when every finite ground-truth point is valid.
        k: number of candidates kept (6 and 1 on the leaderboard); samples with fewer keep what they have.
        miss_threshold_m: a sample misses when minFDE > this (strict).

    Returns:
        (B,) arrays: ``minADE``, ``minFDE``, ``brier-minFDE`` (float64 metres), ``miss`` (float64, 1.0 / 0.0),
        ``p_best`` (renormalised probability of the best candidate), ``best_index`` (int64 index on the input
        K axis), ``evaluated`` (bool). Unevaluated samples hold NaN and best_index -1.
    """
    pred, probs, gt, valid = _validate(pred, probs, gt, gt_valid)
    top = _select_top_k(pred, probs, valid, k)
    ade, fde = _candidate_errors(top.pred, gt, valid)
    evaluated = np.asarray(top.present.any(axis=1) & valid.any(axis=1))
    best = np.argmin(np.where(top.present, fde, np.inf), axis=1)  # first minimum wins ties
    min_fde = np.where(evaluated, _pick(fde, best), np.nan)
    p_best = np.where(evaluated, _pick(top.probs, best), np.nan)
    return {
        "minADE": np.where(evaluated, _pick(ade, best), np.nan),
        "minFDE": min_fde,
        "miss": np.where(evaluated, (min_fde > miss_threshold_m).astype(np.float64), np.nan),
        "brier-minFDE": min_fde + (1.0 - p_best) ** 2,
        "p_best": p_best,
        "best_index": np.where(evaluated, _pick(top.order, best), -1).astype(np.int64),
        "evaluated": evaluated,
    }


def summarise(per_sample: dict[str, np.ndarray]) -> dict[str, float]:
    """Means over evaluated samples of `displacement_metrics` output.

    Args:
        per_sample: the dict returned by `displacement_metrics` (possibly concatenated over batches).

    Returns:
        ``{"minADE": m, "minFDE": m, "MR": fraction in [0, 1], "brier-minFDE": m}``; all NaN when no sample
        was evaluated.
    """
    evaluated = np.asarray(per_sample["evaluated"], dtype=bool)
    sources = {"minADE": "minADE", "minFDE": "minFDE", "MR": "miss", "brier-minFDE": "brier-minFDE"}
    if not evaluated.any():
        return {key: float("nan") for key in SUMMARY_KEYS}
    return {key: float(np.mean(np.asarray(per_sample[src])[evaluated])) for key, src in sources.items()}


def metrics_report(
    pred: np.ndarray,
    probs: np.ndarray | None,
    gt: np.ndarray,
    gt_valid: np.ndarray | None,
    *,
    miss_threshold_m: float = MISS_THRESHOLD_M,
    ks: Sequence[int] = REPORT_KS,
) -> dict[str, dict[str, float]]:
    """The leaderboard report: ``{"k6": summarise(k=6), "k1": summarise(k=1)}``.

    Args: as `displacement_metrics` (shapes (B, K, T, 2), (B, K) or None, (B, T, 2), (B, T) or None; metres);
    ``ks`` lists the k values reported, each under the key ``f"k{k}"``.
    """
    return {
        f"k{k}": summarise(displacement_metrics(pred, probs, gt, gt_valid, k=k, miss_threshold_m=miss_threshold_m))
        for k in ks
    }


# ----------------------------------------------------------------------------------------------------------
# Waymo Open Motion Dataset miss rate


def waymo_speed_scale(speed_mps: np.ndarray | float) -> np.ndarray:
    """Waymo threshold scale for the speed at the current step: (B,) float64.

    0.5 below 1.4 m/s, 1.0 above 11 m/s, linear in between; NaN for a NaN speed.
    """
    return np.interp(np.asarray(speed_mps, dtype=np.float64), WAYMO_SPEED_BOUNDS_MPS, WAYMO_SPEED_SCALES)


def _horizon_index(dt_s: np.ndarray, horizon_s: float) -> np.ndarray:
    """(B,) future index at horizon_s (index i lies (i + 1) * dt_s after the current step), -1 if dt_s bad."""
    good = np.isfinite(dt_s) & (dt_s > 0)
    steps = np.rint(horizon_s / np.where(good, dt_s, 1.0)).astype(np.int64) - 1
    return np.where(good, steps, -1)


def _waymo_miss_at(
    top: _TopK,
    gt: np.ndarray,
    valid: np.ndarray,
    heading_rad: np.ndarray,
    scale: np.ndarray,
    index: np.ndarray,
    thresholds_m: tuple[float, float],
) -> np.ndarray:
    """(B,) 1.0 miss / 0.0 hit / NaN not evaluated at the per-sample future index ``index``."""
    b, t = valid.shape
    rows = np.arange(b)
    j = np.clip(index, 0, t - 1)
    err = top.pred[rows, :, j] - gt[rows, j][:, None]  # (B, k, 2)
    h = heading_rad[rows, j]
    c, s = np.cos(h)[:, None], np.sin(h)[:, None]
    longitudinal = err[..., 0] * c + err[..., 1] * s
    lateral = -err[..., 0] * s + err[..., 1] * c
    lat_m, lon_m = thresholds_m
    with np.errstate(invalid="ignore"):
        hit = (np.abs(lateral) <= lat_m * scale[:, None]) & (np.abs(longitudinal) <= lon_m * scale[:, None])
    hit &= top.present
    evaluated = (index >= 0) & (index < t) & valid[rows, j] & np.isfinite(h) & np.isfinite(scale)
    evaluated &= top.present.any(axis=1)
    return np.where(evaluated, (~hit.any(axis=1)).astype(np.float64), np.nan)


def waymo_miss(
    pred: np.ndarray,
    probs: np.ndarray | None,
    gt: np.ndarray,
    gt_valid: np.ndarray | None,
    gt_heading_rad: np.ndarray,
    speed_mps: np.ndarray | float,
    dt_s: np.ndarray | float,
    *,
    k: int,
    steps: Sequence[tuple[float, float, float]] = WAYMO_STEPS,
) -> dict[str, np.ndarray]:
    """Per-sample Waymo Open Motion miss indicators at 3 s, 5 s and 8 s.

    Followed: waymo-research/waymo-open-dataset, ``waymo_open_dataset/metrics/motion_metrics.cc``:
    ``GetDisplacementAtStep`` (prediction - GT rotated by minus the GT heading at the step; x is longitudinal,
    y lateral), ``SpeedScaleFactor`` (speed at the current step; ``speed_scale_lower`` below
    ``speed_lower_bound``, ``speed_scale_upper`` above ``speed_upper_bound``, linear between),
    ``IsTruePositive`` (miss when |lateral| / scale > lateral threshold or |longitudinal| / scale >
    longitudinal threshold, i.e. strict against the scaled thresholds), ``ComputeMissRate`` (a sample misses
    when none of its k predictions is a true positive; a sample whose GT is invalid at the step gives no
    measurement), with the challenge configuration (2 Hz predictions, measurement_step 5 / 9 / 15 = 3 / 5 /
    8 s, thresholds (1.0, 2.0), (1.8, 3.6), (3.0, 6.0) m, speed bounds 1.4 / 11.0 m/s, scales 0.5 / 1.0).
    Difference: Waymo scores the first ``max_predictions`` (6) in submission order; we keep the top k by
    probability as `displacement_metrics` does (the same whenever K <= k).

    Args:
        pred, probs, gt, gt_valid: as `displacement_metrics` ((B, K, T, 2) m, (B, K) or None, (B, T, 2) m,
            (B, T) bool or None); future index i lies (i + 1) * dt_s after the current step.
        gt_heading_rad: (B, T) float GT yaw in the frame of ``gt`` (from +x, rad), NaN where unknown.
        speed_mps: (B,) or scalar target speed at the current (last observed) step.
        dt_s: (B,) or scalar step between future points, seconds; a horizon maps to index
            round(horizon_s / dt_s) - 1.
        k: predictions considered per sample.
        steps: (horizon_s, lateral_threshold_m, longitudinal_threshold_m) triples.

    Returns:
        ``{"miss_3s": (B,), "miss_5s": (B,), "miss_8s": (B,)}`` float64: 1.0 miss, 0.0 hit, NaN not evaluated
        (horizon beyond T, GT invalid or heading unknown at the step, NaN speed, or no candidate).
    """
    pred, probs, gt, valid = _validate(pred, probs, gt, gt_valid)
    b = pred.shape[0]
    heading = np.asarray(gt_heading_rad, dtype=np.float64)
    if heading.shape != valid.shape:
        raise ValueError(f"gt_heading_rad must be {valid.shape}, got {heading.shape}")
    scale = np.broadcast_to(waymo_speed_scale(speed_mps), (b,))
    dt = np.broadcast_to(np.asarray(dt_s, dtype=np.float64), (b,))
    top = _select_top_k(pred, probs, valid, k)
    return {
        f"miss_{horizon_s:g}s": _waymo_miss_at(
            top, gt, valid, heading, scale, _horizon_index(dt, horizon_s), (lat_m, lon_m)
        )
        for horizon_s, lat_m, lon_m in steps
    }


def waymo_report(per_sample: dict[str, np.ndarray]) -> dict[str, float]:
    """Miss rate per horizon and their mean from `waymo_miss` output.

    Returns:
        ``{"MR_3s": r, "MR_5s": r, "MR_8s": r, "MR_mean": r}``: each MR is the mean over the samples evaluated
        at that horizon (NaN when none); MR_mean is the mean over the horizons that have a value.
    """
    report: dict[str, float] = {}
    for key, misses in per_sample.items():
        values = np.asarray(misses, dtype=np.float64)
        values = values[np.isfinite(values)]
        report["MR_" + key.removeprefix("miss_")] = float(values.mean()) if values.size else float("nan")
    rates = [r for r in report.values() if np.isfinite(r)]
    report["MR_mean"] = float(np.mean(rates)) if rates else float("nan")
    return report


# ----------------------------------------------------------------------------------------------------------
# Expected metrics against a known endpoint distribution


@dataclass(frozen=True)
class RaggedPoints:
    """Per-sample point sets of varying size: sample b owns ``values[offsets[b]:offsets[b + 1]]``.

    values: (N_total, 2) float64 metres; offsets: (B + 1,) int64, non-decreasing, starting at 0 (a pyarrow
    list column gives both directly: flattened values and its ``offsets``).
    """

    values: np.ndarray
    offsets: np.ndarray

    @classmethod
    def from_list(cls, arrays: Sequence[np.ndarray]) -> RaggedPoints:
        """From B arrays of shape (N_b, 2) metres (N_b may be 0)."""
        parts = [np.asarray(a, dtype=np.float64).reshape(-1, 2) for a in arrays]
        counts = np.array([len(p) for p in parts], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        values = np.concatenate(parts) if parts else np.zeros((0, 2))
        return cls(values=values, offsets=offsets)

    def owner(self) -> np.ndarray:
        """(N_total,) int64 sample index of each point."""
        counts: np.ndarray = np.diff(np.asarray(self.offsets, dtype=np.int64))
        return np.repeat(np.arange(len(counts), dtype=np.int64), counts)


def _as_ragged(draws: RaggedPoints | Sequence[np.ndarray], num_samples: int) -> RaggedPoints:
    """Checked RaggedPoints for num_samples samples with finite (N_total, 2) values."""
    ragged = draws if isinstance(draws, RaggedPoints) else RaggedPoints.from_list(draws)
    values = np.asarray(ragged.values, dtype=np.float64).reshape(-1, 2)
    offsets = np.asarray(ragged.offsets, dtype=np.int64)
    if len(offsets) != num_samples + 1 or offsets[0] != 0 or offsets[-1] != len(values):
        raise ValueError("endpoint_draws must hold one (N_b, 2) set per goal set")
    if np.any(np.diff(offsets) < 0) or not np.isfinite(values).all():
        raise ValueError("endpoint_draws offsets must be non-decreasing and values finite")
    return RaggedPoints(values=values, offsets=offsets)


def _draw_weights(weights: np.ndarray | Sequence[np.ndarray] | None, num_draws: int) -> np.ndarray:
    """(N_total,) non-negative weights, ones when None."""
    if weights is None:
        return np.ones(num_draws)
    if isinstance(weights, np.ndarray):
        w = weights.astype(np.float64).reshape(-1)
    else:
        w = np.concatenate([np.asarray(x, dtype=np.float64).reshape(-1) for x in weights] or [np.zeros(0)])
    if w.shape != (num_draws,) or not np.isfinite(w).all() or np.any(w < 0):
        raise ValueError("draw_weights must be finite, non-negative and match endpoint_draws")
    return w


def _min_goal_distance(goals: np.ndarray, points: np.ndarray, owner: np.ndarray) -> np.ndarray:
    """(N,) distance (m) from each point to the nearest finite goal of its sample (inf if it has none)."""
    out = np.empty(len(points))
    for start in range(0, len(points), _DRAW_CHUNK):
        part = slice(start, start + _DRAW_CHUNK)
        g = goals[owner[part]]  # (n, K, 2)
        d = np.hypot(g[..., 0] - points[part, None, 0], g[..., 1] - points[part, None, 1])
        out[part] = np.where(np.isnan(d), np.inf, d).min(axis=1, initial=np.inf)
    return out


def expected_goal_metrics(
    goal_sets: np.ndarray,
    endpoint_draws: RaggedPoints | Sequence[np.ndarray],
    *,
    miss_threshold_m: float = MISS_THRESHOLD_M,
    draw_weights: np.ndarray | Sequence[np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """Expected miss rate and minFDE of each goal set under a known endpoint distribution (the oracle).

    E[miss] = sum_i w_i [min_k ||g_k - y_i|| > threshold] / sum_i w_i and
    E[minFDE] = sum_i w_i min_k ||g_k - y_i|| / sum_i w_i over the sample's draws y_i (weights 1 for samples
    from truth.parquet, or heatmap probabilities h(c_i)). The miss is strict, as in `displacement_metrics`.

    Args:
        goal_sets: (B, K, 2) float metres; NaN rows pad sets with fewer than K goals.
        endpoint_draws: B sets of (N_b, 2) endpoints, metres, in the goals' frame (list or RaggedPoints).
        miss_threshold_m: miss distance, metres.
        draw_weights: optional non-negative weights, (N_total,) flat or B arrays of (N_b,).

    Returns:
        ``{"expected_MR": (B,), "expected_minFDE": (B,)}`` float64 (fraction, metres); NaN for a sample with
        no finite goal, no draw, or zero total weight.
    """
    goals = np.asarray(goal_sets, dtype=np.float64)
    if goals.ndim != 3 or goals.shape[-1] != 2:
        raise ValueError(f"goal_sets must be (B, K, 2), got {goals.shape}")
    b = goals.shape[0]
    draws = _as_ragged(endpoint_draws, b)
    owner = draws.owner()
    weights = _draw_weights(draw_weights, len(owner))
    has_goal = np.asarray(np.isfinite(goals).all(-1).any(-1))
    dmin = np.where(has_goal[owner], _min_goal_distance(goals, draws.values, owner), 0.0)
    total = np.bincount(owner, weights=weights, minlength=b)
    ok = has_goal & (total > 0)
    denom = np.where(ok, total, 1.0)
    fde = np.bincount(owner, weights=weights * dmin, minlength=b) / denom
    miss = np.bincount(owner, weights=weights * (dmin > miss_threshold_m), minlength=b) / denom
    return {"expected_MR": np.where(ok, miss, np.nan), "expected_minFDE": np.where(ok, fde, np.nan)}
