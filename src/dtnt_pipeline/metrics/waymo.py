"""Waymo Open Motion Dataset miss rate: speed-scaled lateral / longitudinal thresholds at 3, 5 and 8 s.

Candidates are chosen as for the Argoverse metrics (metrics/candidates.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dtnt_pipeline.metrics.candidates import TopK, select_top_k, validate_inputs

# Waymo Open Motion Dataset miss rate: (horizon_s, lateral_threshold_m, longitudinal_threshold_m).
WAYMO_STEPS: tuple[tuple[float, float, float], ...] = ((3.0, 1.0, 2.0), (5.0, 1.8, 3.6), (8.0, 3.0, 6.0))
WAYMO_SPEED_BOUNDS_MPS = (1.4, 11.0)
WAYMO_SPEED_SCALES = (0.5, 1.0)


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
    top: TopK,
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
    pred, probs, gt, valid = validate_inputs(pred, probs, gt, gt_valid)
    b = pred.shape[0]
    heading = np.asarray(gt_heading_rad, dtype=np.float64)
    if heading.shape != valid.shape:
        raise ValueError(f"gt_heading_rad must be {valid.shape}, got {heading.shape}")
    scale = np.broadcast_to(waymo_speed_scale(speed_mps), (b,))
    dt = np.broadcast_to(np.asarray(dt_s, dtype=np.float64), (b,))
    top = select_top_k(pred, probs, valid, k)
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
