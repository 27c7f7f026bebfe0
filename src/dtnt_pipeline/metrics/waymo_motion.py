"""The Waymo Open Motion challenge metrics (minADE, minFDE, miss rate, mAP, soft mAP) in numpy.

Followed: waymo-research/waymo-open-dataset @ 99a4cb3f, ``src/waymo_open_dataset/metrics/motion_metrics.cc``
(``GetChallengeConfig``, ``ComputeMinAverageDisplacement``, ``IsMatch``, ``SpeedScaleFactor``,
``ComputeMissRate``, ``ComputeMeanAveragePrecision``, ``ComputePrCurve``, ``ComputeMapMetric``),
``motion_metrics_utils.cc`` (``PredictionToTrackStep``, ``ClassifyTrack``: `waymo_trajectory_type`) and
``protos/motion_metrics.proto`` (``MotionMetricsConfig`` defaults):

- predictions are at 2 Hz: prediction step i lies (i + 1) / 2 s after the current step, i.e. track step
  (i + 1) * 5 + 10, future index (i + 1) * 5 - 1 of an 80-step 10 Hz future (`prediction_future_indices`);
- measurement steps 5 / 9 / 15 (3 / 5 / 8 s) with (lateral, longitudinal) thresholds (1.0, 2.0), (1.8, 3.6),
  (3.0, 6.0) m, scaled by the speed at the current step (0.5 below 1.4 m/s, 1.0 above 11 m/s, linear between);
  a candidate is a true positive when neither |error| / scale exceeds its threshold, the error rotated into
  the ground truth's heading at the measurement step;
- minADE averages the 2 Hz errors at the valid steps 0..measurement step; minFDE is the error at the step;
- the first ``max_predictions`` (6) candidates count; for mAP they are ranked by confidence, each object adds
  one sample per candidate (after the first true positive, further ones are false positives for mAP and
  dropped for soft mAP) to the bucket of its ground-truth trajectory type, and each bucket's AP is the area
  under the precision envelope (precision and recall in float32 as in ``PrSample``); mAP is the mean over
  the non-empty buckets.

An object without a prediction (``ObjectInputs.missing``: `dtnt evaluate --allow-missing`) is a miss at every
measurement step where its truth is known and an unmatched ground truth in its mAP bucket (it adds to the
recall's denominator; a bucket holding only such objects has AP 0); its minADE / minFDE cannot be measured and
are left out of those means. The type of a missing object keeps its bucket in ``by_type``.

Metrics are per object type; the leaderboard figures are the means over the object types (vehicle,
pedestrian, cyclist) present, and ``*_mean`` the mean over the three measurement times.
Not computed: the overlap rate (it needs every object's box over the future, which the vectors stage does
not keep).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dtnt_pipeline.metrics.waymo_trajectory_type import NUM_TYPES, map_bucket

OBJECT_TYPES = {"vehicle": 1, "pedestrian": 2, "cyclist": 3}  # Track.ObjectType = AgentType values
METRIC_NAMES = ("minADE", "minFDE", "MR", "mAP", "soft_mAP")


@dataclass(frozen=True)
class StepConfig:
    """One measurement step of `MotionMetricsConfig.step_configurations`."""

    measurement_step: int
    lateral_miss_threshold_m: float
    longitudinal_miss_threshold_m: float


@dataclass(frozen=True)
class WaymoMotionConfig:
    """`GetChallengeConfig()` of motion_metrics.cc."""

    track_steps_per_second: int = 10
    prediction_steps_per_second: int = 2
    track_history_samples: int = 10
    track_future_samples: int = 80
    speed_lower_bound_mps: float = 1.4
    speed_upper_bound_mps: float = 11.0
    speed_scale_lower: float = 0.5
    speed_scale_upper: float = 1.0
    steps: tuple[StepConfig, ...] = field(
        default=(StepConfig(5, 1.0, 2.0), StepConfig(9, 1.8, 3.6), StepConfig(15, 3.0, 6.0))
    )
    max_predictions: int = 6

    @property
    def num_prediction_steps(self) -> int:
        """Points per submitted trajectory: 16."""
        return self.track_future_samples * self.prediction_steps_per_second // self.track_steps_per_second

    def horizon_s(self, step: StepConfig) -> float:
        """Seconds after the current step of a measurement step: (step + 1) / prediction_steps_per_second."""
        return (step.measurement_step + 1) / self.prediction_steps_per_second


CHALLENGE_CONFIG = WaymoMotionConfig()


def prediction_future_indices(config: WaymoMotionConfig = CHALLENGE_CONFIG) -> np.ndarray:
    """(P,) int64 indices into a future of ``track_future_samples`` steps (index j lies (j + 1) track steps
    after the current one) of the 2 Hz prediction steps: 4, 9, ..., 79 for the challenge."""
    ratio = config.track_steps_per_second // config.prediction_steps_per_second
    return (np.arange(config.num_prediction_steps, dtype=np.int64) + 1) * ratio - 1


def speed_scale(speed_mps: np.ndarray, config: WaymoMotionConfig = CHALLENGE_CONFIG) -> np.ndarray:
    """(B,) threshold scale factor of `SpeedScaleFactor` from (B,) speeds at the current step; NaN stays NaN."""
    speed = np.asarray(speed_mps, dtype=np.float64)
    lo, hi = config.speed_lower_bound_mps, config.speed_upper_bound_mps
    fraction = (speed - lo) / (hi - lo)
    scale = config.speed_scale_lower + (config.speed_scale_upper - config.speed_scale_lower) * fraction
    scale = np.where(speed < lo, config.speed_scale_lower, scale)
    return np.where(speed > hi, config.speed_scale_upper, scale)


@dataclass(frozen=True)
class ObjectInputs:
    """B objects to score; P = num_prediction_steps, K candidates (NaN rows are absent candidates).

    pred_m: (B, K, P, 2) 2 Hz predicted positions; confidence: (B, K); gt_m: (B, P, 2) ground truth at the
    prediction steps; gt_valid: (B, P) bool; gt_heading_rad: (B, P) ground-truth yaw (same frame as the
    positions); speed_mps: (B,) speed at the current step; object_type: (B,) int (1 vehicle, 2 pedestrian,
    3 cyclist); trajectory_type: (B,) int8 `classify_trajectories` (-1 unclassified); missing: (B,) bool, the
    object has no prediction at all (None: every object has one).
    """

    pred_m: np.ndarray
    confidence: np.ndarray
    gt_m: np.ndarray
    gt_valid: np.ndarray
    gt_heading_rad: np.ndarray
    speed_mps: np.ndarray
    object_type: np.ndarray
    trajectory_type: np.ndarray
    missing: np.ndarray | None = None


@dataclass(frozen=True)
class StepStats:
    """Per-object figures at one measurement step (NaN: no measurement) and the mAP samples.

    min_ade_m, min_fde_m, miss: (B,); true_positive: (B, K') bool per candidate ranked by confidence,
    measured: (B, K') bool (a candidate that gives a sample), K' = min(K, max_predictions); missing: (B,) bool,
    an object without a prediction whose truth is known at the step (a miss, an unmatched ground truth).
    """

    min_ade_m: np.ndarray
    min_fde_m: np.ndarray
    miss: np.ndarray
    ranked_confidence: np.ndarray
    true_positive: np.ndarray
    measured: np.ndarray
    missing: np.ndarray | None = None


def _first_k(inputs: ObjectInputs, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pred = np.asarray(inputs.pred_m, np.float64)[:, :k]
    conf = np.asarray(inputs.confidence, np.float64)[:, :k]
    present = np.isfinite(conf) & np.isfinite(pred).all(axis=(2, 3))
    if inputs.missing is not None:
        present &= ~np.asarray(inputs.missing, bool)[:, None]
    return pred, conf, present


def _is_match(inputs: ObjectInputs, pred: np.ndarray, step: StepConfig, config: WaymoMotionConfig) -> np.ndarray:
    """(B, K) bool true positive at the measurement step (IsMatch)."""
    m = step.measurement_step
    err = pred[:, :, m] - np.asarray(inputs.gt_m, np.float64)[:, None, m]
    heading = np.asarray(inputs.gt_heading_rad, np.float64)[:, m, None]
    c, s = np.cos(heading), np.sin(heading)
    scale = speed_scale(inputs.speed_mps, config)[:, None]
    longitudinal = (c * err[..., 0] + s * err[..., 1]) / scale
    lateral = (-s * err[..., 0] + c * err[..., 1]) / scale
    lat_m, lon_m = (
        float(np.float32(step.lateral_miss_threshold_m)),
        float(np.float32(step.longitudinal_miss_threshold_m)),
    )
    with np.errstate(invalid="ignore"):
        return ~((np.abs(lateral) > lat_m) | (np.abs(longitudinal) > lon_m))


def step_stats(inputs: ObjectInputs, step: StepConfig, config: WaymoMotionConfig = CHALLENGE_CONFIG) -> StepStats:
    """Per-object minADE / minFDE / miss and the ranked true positives at one measurement step."""
    pred, conf, present = _first_k(inputs, config.max_predictions)
    m = step.measurement_step
    gt = np.asarray(inputs.gt_m, np.float64)
    valid = np.asarray(inputs.gt_valid, bool)
    dist = np.hypot(*np.moveaxis(pred[:, :, : m + 1] - gt[:, None, : m + 1], -1, 0))  # (B, K, m+1)
    steps_valid = valid[:, None, : m + 1]
    count = steps_valid.sum(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        ade = np.where(steps_valid, dist, 0.0).sum(axis=2) / count
    ade = np.where(present & (count > 0), ade, np.inf)
    fde = np.where(present & valid[:, None, m], dist[:, :, m], np.inf)
    has_ade, has_fde = np.isfinite(ade).any(axis=1), np.isfinite(fde).any(axis=1)
    min_ade = np.where(has_ade, ade.min(axis=1, initial=np.inf), np.nan)
    min_fde = np.where(has_fde, fde.min(axis=1, initial=np.inf), np.nan)
    known = valid[:, m] & np.isfinite(np.asarray(inputs.gt_heading_rad, np.float64)[:, m])
    known &= np.isfinite(speed_scale(inputs.speed_mps, config))
    match = _is_match(inputs, pred, step, config) & present
    measured = present & known[:, None]
    missing = np.zeros(len(known), bool) if inputs.missing is None else np.asarray(inputs.missing, bool) & known
    miss = np.where(measured.any(axis=1), (~(match & measured).any(axis=1)).astype(np.float64), np.nan)
    miss = np.where(missing, 1.0, miss)
    order = np.argsort(-np.where(present, conf, -np.inf), axis=1, kind="stable")
    ranked = np.take_along_axis(conf, order, axis=1)
    return StepStats(
        min_ade_m=min_ade,
        min_fde_m=min_fde,
        miss=miss,
        ranked_confidence=ranked,
        true_positive=np.take_along_axis(match, order, axis=1),
        measured=np.take_along_axis(measured, order, axis=1),
        missing=missing,
    )


def average_precision(confidence: np.ndarray, true_positive: np.ndarray, num_trajectories: int) -> float:
    """AP of one bucket (`ComputePrCurve` + `ComputeMeanAveragePrecision`): (N,) float confidences, (N,) bool.

    Samples are sorted by confidence (float32), false positives first among equal confidences; precision
    and recall are float32; the area sums the precision envelope from the right. 0.0 without samples.
    """
    if len(confidence) == 0:
        return 0.0
    conf = np.asarray(confidence, np.float32)
    tp = np.asarray(true_positive, bool)
    order = np.lexsort((tp, -conf.astype(np.float64)))
    cum = np.cumsum(tp[order]).astype(np.float32)
    precision = cum / np.arange(1, len(order) + 1, dtype=np.float32)
    recall = cum / np.float32(num_trajectories)
    area = 0.0
    hp, hr = float(precision[-1]), float(recall[-1])
    for i in range(len(order) - 1, -1, -1):
        if precision[i] > hp:
            area += hp * (hr - float(recall[i]))
            hp, hr = float(precision[i]), float(recall[i])
    return float(area + hr * hp)


def _ap_samples(stats: StepStats, soft: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(B, K') keep mask, (B, K') sample value; (B,) bool object measured (Compute­MeanAveragePrecision)."""
    tp = stats.true_positive & stats.measured
    found_before = np.cumsum(tp, axis=1) - tp > 0
    if soft:
        keep = stats.measured & ~(tp & found_before)
        value = tp
    else:
        keep = stats.measured
        value = tp & ~found_before
    measured = np.asarray(stats.measured.any(axis=1), dtype=bool)
    return keep, value, measured


def mean_average_precision(stats: StepStats, bucket: np.ndarray, *, soft: bool = False) -> float:
    """mAP over the trajectory-type buckets (`ComputeMapMetric`) of one object group; (B,) bucket per object
    (`map_bucket`, -1 objects are skipped). 0.0 when no bucket has a sample, as the official code. Missing
    objects (`StepStats.missing`) count in their bucket's number of trajectories; a bucket of only those has AP 0.
    """
    keep, value, measured = _ap_samples(stats, soft)
    missing = np.zeros(len(bucket), bool) if stats.missing is None else stats.missing
    aps = []
    for b in range(NUM_TYPES):
        rows = (bucket == b) & (measured | missing)
        if not rows.any():
            continue
        mask = keep[rows]
        if not mask.any():
            if missing[rows].any():
                aps.append(0.0)
            continue
        aps.append(average_precision(stats.ranked_confidence[rows][mask], value[rows][mask], int(rows.sum())))
    return float(np.mean(aps)) if aps else 0.0


def _mean(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")


def _subset(inputs: ObjectInputs, rows: np.ndarray) -> ObjectInputs:
    """The objects ``rows`` of `inputs`."""
    missing = None if inputs.missing is None else np.asarray(inputs.missing)[rows]
    arrays = {f: np.asarray(getattr(inputs, f))[rows] for f in inputs.__dataclass_fields__ if f != "missing"}
    return ObjectInputs(**arrays, missing=missing)


def _group_metrics(inputs: ObjectInputs, rows: np.ndarray, config: WaymoMotionConfig) -> dict[str, float]:
    sub = _subset(inputs, rows)
    bucket = map_bucket(sub.trajectory_type)
    out: dict[str, float] = {}
    for step in config.steps:
        stats = step_stats(sub, step, config)
        suffix = f"_{config.horizon_s(step):g}s"
        out["minADE" + suffix] = _mean(stats.min_ade_m)
        out["minFDE" + suffix] = _mean(stats.min_fde_m)
        out["MR" + suffix] = _mean(stats.miss)
        out["mAP" + suffix] = mean_average_precision(stats, bucket)
        out["soft_mAP" + suffix] = mean_average_precision(stats, bucket, soft=True)
    return _with_means(out, config)


def _with_means(out: dict[str, float], config: WaymoMotionConfig) -> dict[str, float]:
    for name in METRIC_NAMES:
        values = np.array([out[f"{name}_{config.horizon_s(s):g}s"] for s in config.steps])
        out[f"{name}_mean"] = _mean(values)
    return out


def waymo_motion_report(inputs: ObjectInputs, config: WaymoMotionConfig = CHALLENGE_CONFIG) -> dict[str, Any]:
    """The ``waymo`` section of metrics.json.

    Returns ``{"minADE_3s", ..., "soft_mAP_8s", "<metric>_mean", "num_objects", "by_type": {"vehicle":
    {...same keys...}, ...}}``: by_type holds the object types with at least one object (missing ones
    included); each top-level figure is the mean of that figure over those types (NaN values skipped), as the
    leaderboard prints it. ``num_missing`` (overall and per type) counts the objects without a prediction.
    """
    kinds = np.asarray(inputs.object_type)
    missing = np.zeros(len(kinds), bool) if inputs.missing is None else np.asarray(inputs.missing, bool)
    by_type: dict[str, dict[str, Any]] = {}
    for name, code in OBJECT_TYPES.items():
        rows = kinds == code
        if rows.any():
            counts = {"num_objects": int(rows.sum()), "num_missing": int(missing[rows].sum())}
            by_type[name] = {**_group_metrics(inputs, rows, config), **counts}
    report: dict[str, float] = {}
    for step in config.steps:
        for name in METRIC_NAMES:
            key = f"{name}_{config.horizon_s(step):g}s"
            report[key] = _mean(np.array([t[key] for t in by_type.values()], dtype=np.float64))
    num_objects = int(sum(t["num_objects"] for t in by_type.values()))
    num_missing = int(sum(t["num_missing"] for t in by_type.values()))
    return {**_with_means(report, config), "num_objects": num_objects, "num_missing": num_missing, "by_type": by_type}
