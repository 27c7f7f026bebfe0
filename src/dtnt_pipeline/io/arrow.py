"""Columnar conversion between per-row numpy arrays and Arrow list columns (no per-element Python loops)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa


def _offsets(lengths: Sequence[int]) -> np.ndarray:
    offsets = np.zeros(len(lengths) + 1, dtype=np.int32)
    np.cumsum(lengths, out=offsets[1:])
    return offsets


def list_column(values: Sequence[Any], field_type: pa.DataType) -> pa.Array:
    """One Arrow column of `field_type` from a sequence of per-row values.

    Row values of list<fixed_size_list<T, w>> columns are (n, w) arrays; of list<T> columns (n,) arrays or
    lists; scalars otherwise.
    """
    if not pa.types.is_list(field_type):
        return pa.array(list(values), type=field_type)
    inner = field_type.value_type
    if pa.types.is_string(inner):
        return pa.array([list(v) for v in values], type=field_type)
    if pa.types.is_fixed_size_list(inner):
        width = inner.list_size
        dtype = inner.value_type.to_pandas_dtype()
        arrays: list[np.ndarray] = [np.asarray(v, dtype=dtype).reshape(-1, width) for v in values]
        flat = np.concatenate([a.ravel() for a in arrays]) if arrays else np.zeros(0, dtype=dtype)
        child = pa.FixedSizeListArray.from_arrays(pa.array(flat, type=inner.value_type), width)
        return pa.ListArray.from_arrays(pa.array(_offsets([len(a) for a in arrays])), child, type=field_type)
    dtype = inner.to_pandas_dtype()
    arrays_1d: list[np.ndarray] = [np.asarray(v, dtype=dtype).ravel() for v in values]
    flat = np.concatenate(arrays_1d) if arrays_1d else np.zeros(0, dtype=dtype)
    return pa.ListArray.from_arrays(
        pa.array(_offsets([len(a) for a in arrays_1d])), pa.array(flat, type=inner), type=field_type
    )


def rows_to_table(rows: Sequence[dict[str, Any]], schema: pa.Schema) -> pa.Table:
    """A table of `schema` from row dicts (every schema column must be present in every row)."""
    columns = [list_column([r[f.name] for r in rows], f.type) for f in schema]
    return pa.Table.from_arrays(columns, schema=schema)


def ragged(column: pa.ChunkedArray | pa.Array) -> tuple[np.ndarray, np.ndarray]:
    """(offsets (R + 1,), values) of a list column; values are (n, w) for (fixed-size) list children.

    A column of one chunk is read in place (combine_chunks would copy every buffer); numeric values then view
    Arrow's read-only memory, as they did in the combined copy.
    """
    if isinstance(column, pa.ChunkedArray):
        array = column.chunk(0) if column.num_chunks == 1 else column.combine_chunks()
    else:
        array = column
    raw = array.offsets.to_numpy()
    offsets = raw.astype(np.int64)
    offsets -= offsets[0]
    flat = _child(array, int(raw[0]), int(raw[-1]))
    if pa.types.is_fixed_size_list(flat.type):
        width = flat.type.list_size
        return offsets, _fixed_child(flat).to_numpy(zero_copy_only=False).reshape(-1, width)
    if pa.types.is_list(flat.type) or pa.types.is_large_list(flat.type):  # list<list<T>> of uniform width
        inner = flat.flatten().to_numpy(zero_copy_only=False)
        return offsets, inner.reshape(len(flat), -1) if len(flat) else inner.reshape(0, 0)
    return offsets, flat.to_numpy(zero_copy_only=False)


def _child(array: pa.Array, first: int, last: int) -> pa.Array:
    """The values of list `array`'s rows (offsets first..last): a slice of its child when no row is null (no
    compute call), else flatten(), which skips the null rows' values."""
    return array.values.slice(first, last - first) if array.null_count == 0 else array.flatten()


def _fixed_child(flat: pa.FixedSizeListArray) -> pa.Array:
    """The values of fixed-size-list `flat`: a slice of its child when none is null, else flatten()."""
    width = flat.type.list_size
    return flat.values.slice(flat.offset * width, len(flat) * width) if flat.null_count == 0 else flat.flatten()


def row_array(column: pa.ChunkedArray | pa.Array, row: int) -> np.ndarray:
    """The numpy value of one row of a list column ((n, w) for fixed-size-list children)."""
    offsets, values = ragged(column.slice(row, 1))
    return values[offsets[0] : offsets[1]]
