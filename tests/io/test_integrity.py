"""The shard writer's record (rows, bytes, schema fingerprint, content hash computed while writing) against the
file itself, hashed with hashlib here; the record's parsing fallbacks; the run stamp."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.io.integrity import (
    CONFIG_HASH_KEY,
    INPUT_FINGERPRINT_KEY,
    UNITS_HASH_KEY,
    ShardRecord,
    file_content_hash,
    read_record,
    schema_fingerprint,
    stamp,
    units_hash,
)
from dtnt_pipeline.io.naming import shard_record_path
from dtnt_pipeline.io.shard_writer import ShardWriter
from dtnt_pipeline.schemas import goals, heatmaps, predictions, pseudo_labels, vectors

SCHEMA = pa.schema([("sample_id", pa.string()), ("xy", pa.list_(pa.list_(pa.float32(), 2))), ("n", pa.int32())])


def _table(rows: int, seed: int = 0) -> pa.Table:
    rng = np.random.default_rng(seed)
    xy = [rng.normal(size=(int(rng.integers(0, 5)), 2)).astype(np.float32).tolist() for _ in range(rows)]
    return pa.table({"sample_id": [f"s{i}" for i in range(rows)], "xy": xy, "n": list(range(rows))}, schema=SCHEMA)


@pytest.mark.parametrize("rows,row_group_rows", [(0, 4), (1, 4), (9, 4), (300, 256)])
def test_the_hash_computed_while_writing_is_the_files_hash(tmp_path: Path, rows: int, row_group_rows: int) -> None:
    path = tmp_path / "part-00000.parquet"
    with ShardWriter(path, SCHEMA, row_group_rows=row_group_rows) as writer:
        for start in range(0, rows, 7):  # small tables, several row groups, a last partial one
            writer.write(_table(rows, seed=1).slice(start, 7))
        record = writer.commit({b"k": b"v"}, shard_record_path(tmp_path, path.name))
    data = path.read_bytes()
    assert record.content_hash == "sha256:" + hashlib.sha256(data).hexdigest()
    assert record.bytes == len(data) and record.rows == rows == pq.ParquetFile(path).metadata.num_rows
    assert record.name == path.name
    assert record.schema_fingerprint == schema_fingerprint(pq.read_schema(path))
    assert read_record(shard_record_path(tmp_path, path.name)) == record
    assert (pq.ParquetFile(path).metadata.metadata or {})[b"k"] == b"v"


def test_a_failed_write_leaves_neither_shard_nor_record(tmp_path: Path) -> None:
    path = tmp_path / "part-00000.parquet"
    with pytest.raises(RuntimeError), ShardWriter(path, SCHEMA) as writer:
        writer.write(_table(3))
        raise RuntimeError("worker died")
    assert list(tmp_path.rglob("*")) == []


def test_file_content_hash_reads_in_blocks(tmp_path: Path) -> None:
    path = tmp_path / "big.bin"
    data = np.random.default_rng(0).bytes(3 * (1 << 20) + 17)  # several 1 MiB blocks and a remainder
    path.write_bytes(data)
    assert file_content_hash(path) == "sha256:" + hashlib.sha256(data).hexdigest()


@pytest.mark.parametrize("module", [vectors, goals, heatmaps, pseudo_labels, predictions])
def test_schema_fingerprint_survives_a_parquet_round_trip(tmp_path: Path, module: object) -> None:
    schema = module.ARROW_SCHEMA  # type: ignore[attr-defined]
    pq.write_table(schema.empty_table(), tmp_path / "e.parquet")
    stored = pq.read_schema(tmp_path / "e.parquet")
    assert schema_fingerprint(stored) == schema_fingerprint(schema)
    assert schema_fingerprint(stored) != schema_fingerprint(schema.remove(0))  # a dropped column
    other = pa.int64() if schema[-1].type == pa.string() else pa.string()
    changed = schema.set(len(schema) - 1, pa.field(schema[-1].name, other))
    assert schema_fingerprint(changed) != schema_fingerprint(schema)  # another type
    assert schema_fingerprint(schema.with_metadata({"x": "y"})) == schema_fingerprint(schema)  # metadata ignored


def test_the_run_stamp_names_config_inputs_and_units() -> None:
    got = stamp("cfg", "inputs", ("a", "b"))
    assert got[CONFIG_HASH_KEY] == b"cfg" and got[INPUT_FINGERPRINT_KEY] == b"inputs"
    assert got[UNITS_HASH_KEY] == units_hash(["a", "b"]).encode() != units_hash(["b", "a"]).encode()


GOOD = {"name": "part-00000.parquet", "rows": 3, "bytes": 10, "schema_fingerprint": "f", "content_hash": "sha256:0"}


@pytest.mark.parametrize(
    "payload",
    [[1, 2], "x", None, {k: v for k, v in GOOD.items() if k != "content_hash"}, {**GOOD, "rows": "3"},
     {**GOOD, "bytes": True}, {**GOOD, "name": 5}],
)  # fmt: skip
def test_a_malformed_record_is_none(payload: object) -> None:
    assert ShardRecord.from_json(payload) is None


def test_record_round_trip_and_unreadable_files(tmp_path: Path) -> None:
    assert ShardRecord.from_json(GOOD) == ShardRecord(**GOOD)  # type: ignore[arg-type]
    assert ShardRecord(**GOOD).to_json() == GOOD  # type: ignore[arg-type]
    assert read_record(tmp_path / "missing.json") is None
    (tmp_path / "bad.json").write_text("{bad")
    assert read_record(tmp_path / "bad.json") is None
    (tmp_path / "list.json").write_text(json.dumps([1, 2]))
    assert read_record(tmp_path / "list.json") is None
    (tmp_path / "good.json").write_text(json.dumps(GOOD))
    assert read_record(tmp_path / "good.json") == ShardRecord(**GOOD)  # type: ignore[arg-type]
