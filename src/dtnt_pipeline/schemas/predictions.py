"""Schema of `predictions.parquet` (written by `dtnt predict`, read by `dtnt evaluate` and `dtnt plot`).

One row per sample: ``trajectories`` (K, T, 2) float64 metres in the WORLD frame, ``probabilities`` (K,)
summing to 1, ``goals`` (K, 2) world (the trajectories' intended endpoints: by default each trajectory's last
point, see `dtnt predict --endpoint`), ``selector`` the goal-selection method that made them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyarrow as pa

from dtnt_pipeline.schemas.columns import column, described_schema

SCHEMA_VERSION = 1
STAGE = "predictions"  # the folder of `dtnt ablation` (OUT/predictions/<selector>.parquet)

SAMPLE_ID = "sample_id"
SCENARIO_ID = "scenario_id"
TRACK_ID = "track_id"
TRAJECTORIES = "trajectories"
PROBABILITIES = "probabilities"
GOALS = "goals"
SELECTOR = "selector"

_POINT = pa.list_(pa.float64(), 2)
ARROW_SCHEMA = described_schema(
    [
        column(SAMPLE_ID, pa.string(), unit="none", frame="none", description="the vectors row's sample id"),
        column(SCENARIO_ID, pa.string(), unit="none", frame="none", description="the dataset's scenario id"),
        column(TRACK_ID, pa.string(), unit="none", frame="none", description="the target's track id"),
        column(TRAJECTORIES, pa.list_(pa.list_(_POINT)), unit="m", frame="world", components=("x", "y"),
               description="(K, T, 2) predicted future trajectories, the data's future time steps"),
        column(PROBABILITIES, pa.list_(pa.float64()), unit="1", frame="none",
               description="(K,) probability of each trajectory, summing to 1"),
        column(GOALS, pa.list_(_POINT), unit="m", frame="world", components=("x", "y"),
               description="(K, 2) the trajectories' intended endpoints"),
        column(SELECTOR, pa.string(), unit="none", frame="none", description="the goal-selection method"),
    ]
)  # fmt: skip


def trajectories_column(trajectories: Sequence[np.ndarray]) -> pa.Array:
    """list<list<[x, y]>> column from per-row (K_b, T, 2) arrays."""
    arrays = [np.asarray(t, dtype=np.float64).reshape(-1, np.shape(t)[-2], 2) for t in trajectories]
    outer = np.concatenate([[0], np.cumsum([a.shape[0] for a in arrays])]).astype(np.int32)
    inner_counts = np.concatenate([np.full(a.shape[0], a.shape[1]) for a in arrays]) if arrays else np.zeros(0)
    inner = np.concatenate([[0], np.cumsum(inner_counts)]).astype(np.int32)
    flat = np.concatenate([a.reshape(-1) for a in arrays]) if arrays else np.zeros(0)
    points = pa.FixedSizeListArray.from_arrays(pa.array(flat, type=pa.float64()), 2)
    rows = pa.ListArray.from_arrays(pa.array(inner), points)
    return pa.ListArray.from_arrays(pa.array(outer), rows, type=ARROW_SCHEMA.field(TRAJECTORIES).type)


def padded_trajectories(column: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """(B, K_max, T, 2) float64 from a trajectories column; missing candidates are NaN.

    Every trajectory of the column must have the same T (one dataset per predictions file).
    """
    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    outer = array.offsets.to_numpy().astype(np.int64)
    outer -= outer[0]
    rows = array.flatten()
    inner = rows.offsets.to_numpy().astype(np.int64)
    lengths = np.diff(inner)
    num_rows = len(array)
    if len(lengths) == 0:
        return np.full((num_rows, 0, 0, 2), np.nan)
    if (lengths != lengths[0]).any():
        raise ValueError("predictions mix trajectory lengths; write one predictions file per dataset")
    points = rows.flatten().flatten().to_numpy(zero_copy_only=False).reshape(-1, int(lengths[0]), 2)
    counts = np.diff(outer)
    out = np.full((num_rows, int(counts.max(initial=0)), int(lengths[0]), 2), np.nan)
    row_of = np.repeat(np.arange(num_rows), counts)
    slot = np.arange(len(points)) - outer[row_of]
    out[row_of, slot] = points
    return out


def padded_vectors(column: pa.Array | pa.ChunkedArray, width: int = 0) -> np.ndarray:
    """(B, K_max) float64 (width 0) or (B, K_max, width) from a list column; missing entries are NaN."""
    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    offsets = array.offsets.to_numpy().astype(np.int64)
    offsets -= offsets[0]
    flat = array.flatten()
    values = (flat.flatten() if width else flat).to_numpy(zero_copy_only=False).astype(np.float64)
    if width:
        values = values.reshape(-1, width)
    counts = np.diff(offsets)
    shape: tuple[int, ...] = (len(array), int(counts.max(initial=0))) + ((width,) if width else ())
    out = np.full(shape, np.nan)
    row_of = np.repeat(np.arange(len(array)), counts)
    out[row_of, np.arange(len(values)) - offsets[row_of]] = values
    return out


def predictions_table(
    sample_ids: Sequence[str],
    scenario_ids: Sequence[str],
    track_ids: Sequence[str],
    trajectories: Sequence[np.ndarray],
    probabilities: Sequence[np.ndarray],
    goals: Sequence[np.ndarray],
    selector: str,
) -> pa.Table:
    """A predictions table; trajectories (K, T, 2), probabilities (K,), goals (K, 2) per row, world frame."""
    goal_arrays = [np.asarray(g, dtype=np.float64).reshape(-1, 2) for g in goals]
    goal_offsets = np.concatenate([[0], np.cumsum([len(g) for g in goal_arrays])]).astype(np.int32)
    goal_flat = np.concatenate([g.ravel() for g in goal_arrays]) if goal_arrays else np.zeros(0)
    goal_points = pa.FixedSizeListArray.from_arrays(pa.array(goal_flat, type=pa.float64()), 2)
    columns = [
        pa.array(list(sample_ids), pa.string()),
        pa.array(list(scenario_ids), pa.string()),
        pa.array(list(track_ids), pa.string()),
        trajectories_column(trajectories),
        pa.array([np.asarray(p, dtype=np.float64) for p in probabilities], ARROW_SCHEMA.field(PROBABILITIES).type),
        pa.ListArray.from_arrays(pa.array(goal_offsets), goal_points, type=ARROW_SCHEMA.field(GOALS).type),
        pa.array([selector] * len(sample_ids), pa.string()),
    ]
    return pa.Table.from_arrays(columns, schema=ARROW_SCHEMA)
