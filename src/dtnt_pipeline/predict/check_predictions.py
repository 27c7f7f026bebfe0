"""Reading a predictions file for `dtnt evaluate` with one-line refusals instead of tracebacks.

Refused (StageError naming the file and the fix): a missing file, a directory, a file that is not Parquet, a
missing column, a column of the wrong type, a non-finite trajectory point, and probabilities that are not
finite, negative, not one per trajectory, or sum to more than 1 (or to 0).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.runner.fingerprint import open_parquet
from dtnt_pipeline.schemas import predictions as P

FIX = "write predictions with `dtnt predict` (or in the columns README.md documents)"
SUM_TOLERANCE = 1e-3


def read_predictions_table(path: Path, columns: Sequence[str]) -> pa.Table:
    """The `columns` of predictions file `path`, checked (module doc); StageError otherwise."""
    file = open_parquet(path, "predictions file", "run `dtnt predict` first" if not Path(path).exists() else FIX)
    have = file.schema_arrow.names
    missing = [c for c in columns if c not in have]
    if missing:
        raise StageError(
            f"predictions file {path} lacks the column(s) {', '.join(missing)} (has: {', '.join(have)}): {FIX}"
        )
    for name in columns:
        expected, found = P.ARROW_SCHEMA.field(name).type, file.schema_arrow.field(name).type
        if not _compatible(found, expected):
            raise StageError(f"predictions file {path}: column {name} is {found}, expected {expected}: {FIX}")
    table = file.read(columns=list(columns))
    check_values(table, path)
    return table


def _compatible(found: pa.DataType, expected: pa.DataType) -> bool:
    if found == expected:
        return True
    if pa.types.is_string(expected):
        return pa.types.is_string(found) or pa.types.is_large_string(found)
    try:
        pa.array([], type=found).cast(expected)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return False
    return str(found).count("list") == str(expected).count("list")


def check_values(table: pa.Table, path: Path) -> None:
    """StageError for non-finite trajectories or bad probabilities in a predictions table."""
    ids = table.column(P.SAMPLE_ID).to_pylist() if P.SAMPLE_ID in table.column_names else None

    def where(row: int) -> str:
        return f"sample {ids[row]}" if ids is not None else f"row {row}"

    if P.TRAJECTORIES in table.column_names:
        trajectories = table.column(P.TRAJECTORIES).combine_chunks()
        points = pc.list_flatten(pc.list_flatten(trajectories)).flatten().to_numpy(zero_copy_only=False)
        bad = ~np.isfinite(points.astype(np.float64))
        if bad.any():
            per_row = pc.list_value_length(pc.list_flatten(trajectories)).to_numpy(zero_copy_only=False)
            point_rows = np.repeat(_rows_of(trajectories), per_row * 2)
            raise StageError(
                f"predictions file {path}: {where(int(point_rows[np.flatnonzero(bad)[0]]))} has a "
                f"non-finite trajectory point ({int(bad.sum())} in all); the model that made it may "
                "have diverged: retrain it and predict again"
            )
    if P.PROBABILITIES in table.column_names:
        _check_probabilities(table, where, path)


def _rows_of(column: pa.Array) -> np.ndarray:
    """(items,) the row of each item of a list column."""
    counts = pc.list_value_length(column).fill_null(0).to_numpy(zero_copy_only=False)
    return np.repeat(np.arange(len(counts)), counts)


def _check_probabilities(table: pa.Table, name: Callable[[int], str], path: Path) -> None:
    probs = table.column(P.PROBABILITIES).combine_chunks()
    values = pc.list_flatten(probs).to_numpy(zero_copy_only=False).astype(np.float64)
    rows = _rows_of(probs)
    bad = ~np.isfinite(values) | (values < 0)
    if bad.any():
        raise StageError(
            f"predictions file {path}: {name(int(rows[np.flatnonzero(bad)[0]]))} has a negative or "
            f"non-finite probability: probabilities are >= 0 and sum to 1 per sample"
        )
    counts = pc.list_value_length(probs).fill_null(0).to_numpy(zero_copy_only=False)
    if P.TRAJECTORIES in table.column_names:
        k = pc.list_value_length(table.column(P.TRAJECTORIES).combine_chunks()).fill_null(0)
        mismatch = np.flatnonzero(counts != k.to_numpy(zero_copy_only=False))
        if len(mismatch):
            raise StageError(
                f"predictions file {path}: {name(int(mismatch[0]))} has {int(counts[mismatch[0]])} "
                f"probabilities for {int(k[mismatch[0]].as_py())} trajectories: give one per trajectory"
            )
    sums = np.bincount(rows, weights=values, minlength=len(counts))
    off = np.flatnonzero((sums > 1 + SUM_TOLERANCE) | ((sums <= 0) & (counts > 0)))
    if len(off):
        raise StageError(
            f"predictions file {path}: the probabilities of {name(int(off[0]))} sum to "
            f"{float(sums[off[0]]):.6g}: they must sum to 1 (at most) per sample"
        )


TRUTH_COLUMNS = ("scenario_id", "future_endpoints", "target_now")


def read_truth_table(path: Path) -> pa.Table:
    """scenario_id, future_endpoints and target_now (the target's recorded position at "now", world metres:
    what ties the file to the samples) of a `dtnt synth` truth.parquet; StageError in one line otherwise."""
    fix = "give the truth.parquet that `dtnt synth` wrote beside the scenarios"
    file = open_parquet(path, "truth file", fix)
    missing = [c for c in TRUTH_COLUMNS if c not in file.schema_arrow.names]
    if missing:
        raise StageError(f"truth file {path} lacks the column(s) {', '.join(missing)}: {fix}")
    return file.read(columns=list(TRUTH_COLUMNS))


def json_safe(value: Any) -> Any:
    """`value` with every non-finite float (a metric over no samples) replaced by None (JSON null), numpy
    scalars as plain Python numbers: what json.dumps(allow_nan=False) accepts."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value
