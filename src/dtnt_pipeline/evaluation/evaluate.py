"""`dtnt evaluate`: predictions.parquet + WORK_DIR/vectors/ (+ truth.parquet) -> metrics.json.

Predictions are in the world frame; they are rotated into each sample's normalised frame (metrics are
invariant to that rigid motion) so that the Waymo heading frame and the truth draws line up.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from dtnt_pipeline.bounds import check_value
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.argoverse1_section import DacInputs, argoverse1_columns, dac_inputs
from dtnt_pipeline.io.arrow import ragged
from dtnt_pipeline.metrics import (
    RaggedPoints,
    displacement_metrics,
    expected_goal_metrics,
    summarise,
)
from dtnt_pipeline.metrics.coverage import all_samples_miss_rate, coverage, require_complete
from dtnt_pipeline.metrics.waymo_section import waymo_section
from dtnt_pipeline.predict.check_predictions import json_safe, read_predictions_table, read_truth_table
from dtnt_pipeline.runner.errors_log import SkippedTargets, skipped_targets
from dtnt_pipeline.runner.fingerprint import check_fingerprint
from dtnt_pipeline.schemas import predictions as P
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.workdir import VECTORS

GT_COLUMNS = [
    S.SAMPLE_ID, S.SCENARIO_ID, S.DATASET, S.ORIGIN_X_M, S.ORIGIN_Y_M, S.THETA_RAD, S.DT_S, S.TARGET_SPEED_MPS,
    S.TARGET_FUTURE, S.TARGET_FUTURE_VALID, S.TARGET_FUTURE_HEADING_RAD, S.TARGET_TYPE, S.CITY,
]  # fmt: skip
TRUTH_TOLERANCE_M = 0.05  # a truth file's target_now vs the vectors' origin (the same recorded position)
OPTIONAL_GT_COLUMNS = [S.TARGET_FUTURE_SPEED_MPS]  # absent in work directories written before it existed


@dataclass(frozen=True)
class GroundTruth:
    """Ground truth of every sample, normalised frame; (B, T) padded with invalid steps."""

    sample_ids: np.ndarray
    scenario_ids: np.ndarray
    datasets: np.ndarray
    origin_m: np.ndarray  # (B, 2) world
    theta_rad: np.ndarray  # (B,)
    dt_s: np.ndarray
    speed_mps: np.ndarray
    future_m: np.ndarray  # (B, T, 2)
    valid: np.ndarray  # (B, T)
    heading_rad: np.ndarray  # (B, T)
    object_type: np.ndarray | None = None  # (B,) AgentType
    future_speed_mps: np.ndarray | None = None  # (B, T), NaN unknown
    cities: np.ndarray | None = None  # (B,) the vectors' city column (Argoverse 1 DAC)
    map_dir: Path | None = None  # the map directory the vectors manifest records (Argoverse 1)


def _padded(column: pa.ChunkedArray, width: int, fill: Any, dtype: type = np.float64) -> np.ndarray:
    offsets, values = ragged(column)
    counts = np.diff(offsets)
    shape = (len(counts), int(counts.max(initial=0))) + ((width,) if width else ())
    out: np.ndarray = np.full(shape, fill, dtype=dtype)
    row = np.repeat(np.arange(len(counts)), counts)
    out[row, np.arange(len(values)) - offsets[row]] = values
    return out


def load_ground_truth(vectors_dir: Path) -> GroundTruth:
    """Every sample's future from `vectors_dir` (only the columns evaluation needs)."""
    view = VECTORS.open(vectors_dir, GT_COLUMNS)
    map_dir = view.manifest.get("config", {}).get("map_dir")
    names = set(view.columns)
    table = view.read_table(GT_COLUMNS + [c for c in OPTIONAL_GT_COLUMNS if c in names])
    speeds = table.column(S.TARGET_FUTURE_SPEED_MPS) if S.TARGET_FUTURE_SPEED_MPS in names else None
    valid = _padded(table.column(S.TARGET_FUTURE_VALID), 0, False, bool)
    return GroundTruth(
        sample_ids=np.asarray(table.column(S.SAMPLE_ID).to_pylist(), dtype=object),
        scenario_ids=np.asarray(table.column(S.SCENARIO_ID).to_pylist(), dtype=object),
        datasets=np.asarray(table.column(S.DATASET).to_pylist(), dtype=object),
        origin_m=np.column_stack([table.column(S.ORIGIN_X_M).to_numpy(), table.column(S.ORIGIN_Y_M).to_numpy()]),
        theta_rad=table.column(S.THETA_RAD).to_numpy(),
        dt_s=table.column(S.DT_S).to_numpy(),
        speed_mps=table.column(S.TARGET_SPEED_MPS).to_numpy(),
        future_m=_padded(table.column(S.TARGET_FUTURE), 2, np.nan),
        valid=valid,
        heading_rad=_padded(table.column(S.TARGET_FUTURE_HEADING_RAD), 0, np.nan),
        object_type=table.column(S.TARGET_TYPE).to_numpy(),
        future_speed_mps=None if speeds is None else _padded(speeds, 0, np.nan),
        cities=np.asarray(table.column(S.CITY).to_pylist(), dtype=object),
        map_dir=Path(map_dir) if map_dir else None,
    )


def world_to_sample_frames(points: np.ndarray, origin_m: np.ndarray, theta_rad: np.ndarray) -> np.ndarray:
    """(B, ..., 2) world points -> each sample's normalised frame, with (B, 2) origins and (B,) angles."""
    shape = (points.shape[0],) + (1,) * (points.ndim - 2)
    c, s = np.cos(theta_rad).reshape(shape), np.sin(theta_rad).reshape(shape)
    dx = points[..., 0] - origin_m[:, 0].reshape(shape)
    dy = points[..., 1] - origin_m[:, 1].reshape(shape)
    return np.stack([c * dx - s * dy, s * dx + c * dy], axis=-1)


def _top_k_goals(trajectories: np.ndarray, probs: np.ndarray, k: int) -> np.ndarray:
    order = np.argsort(-np.nan_to_num(probs, nan=-np.inf), axis=1, kind="stable")[:, :k]
    ends = trajectories[:, :, -1]
    return np.take_along_axis(ends, order[..., None], axis=1)


def _finite_mean(values: np.ndarray) -> float:
    """Mean of the finite entries; NaN (JSON null) when there are none, without numpy's empty-slice warning."""
    finite = np.asarray(values, dtype=np.float64)
    finite = finite[np.isfinite(finite)]
    return float(finite.mean()) if len(finite) else float("nan")


def read_truth(truth_path: Path, gt: GroundTruth, rows: np.ndarray) -> tuple[pa.Table, dict[str, int]]:
    """(truth table, scenario id -> its row) of a truth file checked to describe the samples `rows` of `gt`:
    every scenario present and its target's position at "now" (`target_now`) that of a sample of the scenario
    (the vectors' origin) within TRUTH_TOLERANCE_M; StageError naming the file otherwise (another run's truth
    with the same scenario ids)."""
    truth = read_truth_table(truth_path)
    index = {sid: i for i, sid in enumerate(truth.column("scenario_id").to_pylist())}
    missing = [sid for sid in gt.scenario_ids[rows] if sid not in index]
    if missing:
        raise StageError(f"{truth_path} has no future_endpoints for {len(missing)} scenario(s), e.g. {missing[:3]}")
    now = np.asarray(truth.column("target_now").to_pylist(), dtype=np.float64).reshape(-1, 2)
    at = now[[index[s] for s in gt.scenario_ids[rows]]]
    gap = np.nan_to_num(np.hypot(*(at - gt.origin_m[rows]).T), nan=np.inf)
    best: dict[str, float] = {}
    for sid, d in zip(gt.scenario_ids[rows], gap, strict=True):
        best[sid] = min(best.get(sid, np.inf), float(d))
    wrong = [sid for sid, d in best.items() if not d <= TRUTH_TOLERANCE_M]
    if wrong:
        raise StageError(
            f"{truth_path} does not describe these samples: the target of {len(wrong)} scenario(s) (e.g. {wrong[0]}) "
            f"is {best[wrong[0]]:.3g} m from its position in the vectors (another run's truth.parquet?): give the "
            "truth.parquet that `dtnt synth` wrote beside these scenarios"
        )
    return truth, index


def _truth_draws(truth_path: Path, gt: GroundTruth, rows: np.ndarray) -> RaggedPoints:
    truth, index = read_truth(truth_path, gt, rows)
    picked = truth.column("future_endpoints").take(pa.array([index[s] for s in gt.scenario_ids[rows]]))
    offsets, values = ragged(picked)
    owner = np.repeat(np.arange(len(rows)), np.diff(offsets))
    local = world_to_sample_frames(values[:, None, :], gt.origin_m[rows][owner], gt.theta_rad[rows][owner])
    return RaggedPoints(values=local[:, 0], offsets=offsets)


def _read_predictions(path: Path, gt: GroundTruth) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Ground-truth rows, trajectories in the samples' frames and in the world frame, probabilities."""
    table = read_predictions_table(path, [P.SAMPLE_ID, P.TRAJECTORIES, P.PROBABILITIES])
    index = {sid: i for i, sid in enumerate(gt.sample_ids)}
    ids = table.column(P.SAMPLE_ID).to_pylist()
    unknown = [s for s in ids if s not in index]
    if unknown:
        raise StageError(f"{len(unknown)} prediction(s) are for samples not in the data, e.g. {unknown[:3]}")
    rows = np.array([index[s] for s in ids], dtype=np.int64)
    if len(set(ids)) != len(ids):
        raise StageError(f"{path} holds more than one prediction for some samples")
    trajectories = P.padded_trajectories(table.column(P.TRAJECTORIES))
    probs = P.padded_vectors(table.column(P.PROBABILITIES))
    local = world_to_sample_frames(trajectories, gt.origin_m[rows], gt.theta_rad[rows])
    return rows, local, trajectories, probs


def _argoverse1_dac(
    gt: GroundTruth, rows: np.ndarray, world: np.ndarray, probs: np.ndarray, map_dir: Path | None
) -> tuple[DacInputs | None, str] | None:
    """The DAC inputs and their note when every predicted sample is Argoverse 1; None for other data."""
    if len(rows) == 0 or not (gt.datasets[rows] == "argoverse1").all():
        return None
    cities = gt.cities[rows] if gt.cities is not None else np.full(len(rows), "", dtype=object)
    return dac_inputs(map_dir if map_dir is not None else gt.map_dir, world, probs, cities)


def _waymo(
    gt: GroundTruth, rows: np.ndarray, pred: np.ndarray, probs: np.ndarray, missing_rows: np.ndarray
) -> dict[str, Any] | None:
    """The Waymo Open Motion section (`waymo_section`) of the predicted samples ``rows`` and the samples
    ``missing_rows`` without a prediction (each a miss in its type's bucket); None without 8 s futures."""
    every = np.concatenate([rows, missing_rows])
    blank = np.full((len(missing_rows), *pred.shape[1:]), np.nan)
    pred = np.concatenate([pred, blank])
    probs = np.concatenate([probs, np.full((len(missing_rows), probs.shape[1]), np.nan)])
    missing = np.arange(len(every)) >= len(rows)
    speeds = None if gt.future_speed_mps is None else gt.future_speed_mps[every]
    kinds = np.zeros(len(every), dtype=np.int8) if gt.object_type is None else gt.object_type[every]
    return waymo_section(pred, probs, gt.future_m[every], gt.valid[every], gt.heading_rad[every],
                         gt.speed_mps[every], speeds, kinds, gt.dt_s[every], missing=missing)  # fmt: skip


def evaluate(
    vectors_dir: Path,
    predictions_path: Path,
    truth_path: Path | None = None,
    *,
    miss_threshold_m: float = 2.0,
    allow_missing: bool = False,
    map_dir: Path | None = None,
) -> dict[str, Any]:
    """The metrics report: {"k6": {...}, "k1": {...}, counts, optional "waymo" and "expected" sections}.

    Each "kK" section holds MR over the predicted samples ("MR", "num_evaluated") beside "MR_all_samples"
    over every target ("num_targets": the samples with a future, "num_with_future", plus the targets
    preprocess skipped, "num_skipped_by_preprocess"), a missing prediction counted as a miss. Skipped
    targets count only where the data has futures (a test split has nothing to miss). Argoverse 1
    data adds p-minADE, p-minFDE, p-MR, brier-minADE and DAC (`evaluation.argoverse1_section`; the rasters
    from `map_dir`, else the vectors manifest's map_dir; "DAC_note" says where they came from or why DAC is
    null). Raises StageError when a target with a future lacks a prediction, unless `allow_missing`.
    """
    check_value("miss_threshold_m", miss_threshold_m)
    gt = load_ground_truth(vectors_dir)
    check_fingerprint(predictions_path, vectors_dir)
    if truth_path is not None:  # refused before the metrics when it belongs to other samples
        read_truth(Path(truth_path), gt, np.arange(len(gt.sample_ids)))
    has_future = np.asarray(gt.valid.any(axis=1), dtype=bool)
    skipped = skipped_targets(vectors_dir, set(gt.sample_ids)) if has_future.any() else SkippedTargets(0, ())
    rows, pred, world, probs = _read_predictions(predictions_path, gt)
    if pred.shape[2] != gt.future_m.shape[1]:
        raise StageError(f"predictions have {pred.shape[2]} steps, the data's future has {gt.future_m.shape[1]}")
    future, valid = gt.future_m[rows], gt.valid[rows]
    report: dict[str, Any] = {"num_samples": len(gt.sample_ids), "num_predicted": len(rows)}
    report["num_without_prediction"] = len(gt.sample_ids) - len(rows)
    report["num_without_future"] = int((~valid.any(axis=1)).sum())
    report["num_skipped_by_preprocess"] = skipped.count
    av1 = _argoverse1_dac(gt, rows, world, probs, map_dir)
    if av1 is not None:
        report["DAC_note"] = av1[1]
    for k in (6, 1):
        per = displacement_metrics(pred, probs, future, valid, k=k, miss_threshold_m=miss_threshold_m)
        cover = coverage(has_future, rows, per["evaluated"], skipped.count, skipped.examples)
        if not allow_missing:
            require_complete(cover, gt.sample_ids)
        report[f"k{k}"] = summarise(per) | {
            "num_evaluated": len(cover.predicted),
            "MR_all_samples": all_samples_miss_rate(per["miss"], per["evaluated"], cover),
            "num_with_future": cover.num_with_future,
            "num_targets": cover.num_targets,
        }
        if av1 is not None:
            report[f"k{k}"] |= argoverse1_columns(per, av1[0], k)
    report["num_missing_with_future"] = cover.num_missing
    report["miss_threshold_m"] = miss_threshold_m
    waymo = gt.datasets[rows] == "waymo"
    missing_waymo = cover.missing[gt.datasets[cover.missing] == "waymo"]
    if waymo.any() or len(missing_waymo):
        section = _waymo(gt, rows[waymo], pred[waymo], probs[waymo], missing_waymo)
        if section is not None:
            report["waymo"] = section | {"num_skipped_by_preprocess": skipped.count}
    if truth_path is not None:
        draws = _truth_draws(Path(truth_path), gt, rows)
        expected = {}
        for k in (6, 1):
            per_e = expected_goal_metrics(_top_k_goals(pred, probs, k), draws, miss_threshold_m=miss_threshold_m)
            expected[f"k{k}"] = {key: _finite_mean(v) for key, v in per_e.items()}
        report["expected"] = expected
    return json_safe(report)
