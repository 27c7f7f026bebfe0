"""The last guard before a samples row is written: every numeric value finite (NaN only where the schema allows).

`raw.validate.check_scenario` drops out-of-bounds input first; this catches whatever still overflows (a
float32 cast, a division), so that no `inf` or unexpected NaN ever reaches a shard.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.schemas import vectors as S

# Columns that must be finite everywhere.
FINITE_COLUMNS = (
    S.ORIGIN_X_M,
    S.ORIGIN_Y_M,
    S.THETA_RAD,
    S.DT_S,
    S.TARGET_SPEED_MPS,
    S.TIMESTAMPS_S,
    S.AGENT_VECTORS,
    S.MAP_VECTORS,
)
# Columns that are NaN at invalid steps only (their validity mask) and finite elsewhere.
MASKED_COLUMNS = ((S.TARGET_HISTORY, None), (S.TARGET_FUTURE, S.TARGET_FUTURE_VALID))
# Columns where NaN means unknown: never inf.
NAN_UNKNOWN_COLUMNS = (S.TARGET_FUTURE_HEADING_RAD, S.TARGET_FUTURE_SPEED_MPS)


def _floats(value: Any) -> np.ndarray:
    """`value` as a float array: a float array as it is (finiteness does not depend on the float width, and a
    float32 row is not copied to float64 per column), anything else as float64."""
    array = np.asarray(value)
    return array if array.dtype.kind == "f" else array.astype(np.float64)


def _history_valid(row: dict[str, Any]) -> np.ndarray:
    history = _floats(row[S.TARGET_HISTORY]).reshape(-1, 2)
    return np.any(~np.isnan(history), axis=1)


def check_row(row: dict[str, Any]) -> None:
    """InputError("non_finite") naming the column when a value of `row` is not finite where it must be."""
    sid = str(row.get(S.SAMPLE_ID))
    for column in FINITE_COLUMNS:
        values = _floats(row[column])
        if not np.all(np.isfinite(values)):
            raise InputError("non_finite", f"sample {sid}: column {column} would hold a non-finite value")
    for column, mask_column in MASKED_COLUMNS:
        values = _floats(row[column]).reshape(-1, 2)
        valid = _history_valid(row) if mask_column is None else np.asarray(row[mask_column], dtype=bool)
        if not np.all(np.isfinite(values[valid])) or np.any(np.isinf(values)):
            raise InputError("non_finite", f"sample {sid}: column {column} would hold a non-finite value")
    for column in NAN_UNKNOWN_COLUMNS:
        if np.any(np.isinf(_floats(row.get(column, ())))):
            raise InputError("non_finite", f"sample {sid}: column {column} would hold inf")
