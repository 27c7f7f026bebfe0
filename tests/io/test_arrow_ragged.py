"""io.arrow.ragged against the rows' own Python lists: list, fixed-size-list and list<list> columns, sliced,
one chunk or several, with null rows (issue 28: one chunk is read in place, a child without null rows is sliced
rather than flattened by a compute call; both must give what the combined, flattened copy gave)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dtnt_pipeline.io.arrow import ragged, row_array

TYPES = {
    "float": (pa.list_(pa.float32()), 0),
    "bool": (pa.list_(pa.bool_()), 0),
    "pairs": (pa.list_(pa.list_(pa.float32(), 2)), 2),
    "triples": (pa.list_(pa.list_(pa.float64())), 3),
}


def _row(kind: str, n: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    if kind == "float":
        return rng.random(n).astype(np.float32).tolist()
    if kind == "bool":
        return (rng.random(n) < 0.5).tolist()
    width = TYPES[kind][1]
    return rng.random((n, width)).tolist()


def _expected(column: pa.Array | pa.ChunkedArray, kind: str) -> tuple[list[int], list]:
    """Offsets and values from to_pylist: a null row counts as empty."""
    rows = [r or [] for r in column.to_pylist()]
    return [0, *np.cumsum([len(r) for r in rows]).tolist()], [v for r in rows for v in r]


@settings(max_examples=60, deadline=None)
@given(
    kind=st.sampled_from(sorted(TYPES)),
    lengths=st.lists(st.one_of(st.none(), st.integers(0, 4)), max_size=8),
    cut=st.tuples(st.integers(0, 8), st.integers(0, 8)),
    chunks=st.integers(1, 3),
)
def test_ragged_matches_the_rows(kind: str, lengths: list[int | None], cut: tuple[int, int], chunks: int) -> None:
    type_, width = TYPES[kind]
    rows = [None if n is None else _row(kind, n, i) for i, n in enumerate(lengths)]
    array = pa.array(rows, type=type_)
    start = min(cut[0], len(array))
    sliced = array.slice(start, max(0, min(cut[1], len(array) - start)))
    for column in (array, sliced, pa.chunked_array([sliced] * chunks, type=type_)):
        offsets, values = ragged(column)
        want_offsets, want_values = _expected(column, kind)
        assert offsets.dtype == np.int64 and offsets.tolist() == want_offsets
        if not want_values:
            assert values.size == 0
        else:
            assert values.shape == ((len(want_values), width) if width else (len(want_values),))
            assert values.tolist() == want_values


def test_one_chunk_is_read_in_place_and_stays_read_only() -> None:
    array = pa.array([[1.0, 2.0], [], [3.0]], type=pa.list_(pa.float32()))
    _, values = ragged(pa.chunked_array([array]))
    assert np.shares_memory(values, array.values.to_numpy())
    with pytest.raises(ValueError):
        values[0] = 5.0


def test_row_array_of_a_sliced_fixed_size_column() -> None:
    array = pa.array([[[1.0, 2.0]], [[3.0, 4.0], [5.0, 6.0]], None, [[7.0, 8.0]]],
                     type=pa.list_(pa.list_(pa.float32(), 2)))  # fmt: skip
    column = pa.chunked_array([array.slice(1)])
    assert row_array(column, 0).tolist() == [[3.0, 4.0], [5.0, 6.0]]
    assert row_array(column, 1).shape == (0, 2)
    assert row_array(column, 2).tolist() == [[7.0, 8.0]]
