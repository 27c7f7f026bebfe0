"""The preprocess shard streams its samples in tables of at most STREAM_ROWS rows plus one scenario's (issue 28:
one Arrow conversion per batch, not per scenario), every sample once, in input order."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pytest

from dtnt_pipeline.runner.stage import ShardTask
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.vectors import run as vrun
from tests.support import same_table

GENERATED = Path(__file__).resolve().parents[2] / "data_samples" / "argoverse1"


def _shard(stream_rows: int, monkeypatch: pytest.MonkeyPatch) -> list[pa.Table]:
    monkeypatch.setattr(vrun, "STREAM_ROWS", stream_rows)
    units = tuple(sorted(str(p) for p in (GENERATED / "data").glob("*.csv"))[:5])
    config = vrun.PreprocessConfig(format="argoverse1", inputs=(), map_dir=str(GENERATED / "map_files"))
    out = vrun.process_shard(ShardTask(index=0, units=units, config=config, out_dir=""))
    assert out.table.num_rows == 0
    return list(out.batches or ())


def test_rows_stream_in_batches_in_order(monkeypatch: pytest.MonkeyPatch) -> None:
    one_each = _shard(1, monkeypatch)  # a table per scenario: the reference order
    batched = _shard(2, monkeypatch)
    whole = _shard(10_000, monkeypatch)
    ids = [i for t in one_each for i in t.column(S.SAMPLE_ID).to_pylist()]
    assert len(ids) == 5 and [t.num_rows for t in one_each] == [1] * 5  # one sample per Argoverse 1 file
    assert [t.num_rows for t in batched] == [2, 2, 1] and len(whole) == 1
    for tables in (batched, whole):
        assert same_table(pa.concat_tables(tables), pa.concat_tables(one_each))  # NaN-aware, value for value
