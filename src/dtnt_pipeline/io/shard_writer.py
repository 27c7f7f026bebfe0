"""A streaming, atomic Parquet shard writer: rows go to disk one row group at a time.

A stage's `process` may hand its rows over as an iterator of small tables (one scenario's samples, say); the
writer buffers at most `row_group_rows` rows, writes them as one row group of a hidden temporary file and
renames the file to its final name on `commit`. Memory is bounded by one row group, whatever the shard size.
Every byte goes through io/integrity.py's `HashingSink`, so the shard's content hash and size are known when it
closes; `commit(record_path=...)` writes them (a `ShardRecord`) before the rename.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType

import pyarrow as pa
import pyarrow.parquet as pq

from dtnt_pipeline.io.atomic import temp_path, write_json_atomic
from dtnt_pipeline.io.integrity import HashingSink, ShardRecord, schema_fingerprint

ROW_GROUP_ROWS = 256  # rows per Parquet row group: what readers and the writer hold at once


class ShardWriter:
    """Write one Parquet shard from a stream of tables with `schema` (cast when only the types differ).

    Use as a context manager: `commit(metadata, record_path)` closes the file, adds the key-value metadata,
    writes the shard's record and renames the file to `path`; leaving the block without a commit (an exception)
    deletes the temporary file. `record` is the committed shard's ShardRecord.
    """

    def __init__(self, path: Path, schema: pa.Schema, *, row_group_rows: int = ROW_GROUP_ROWS,
                 compression: str = "zstd") -> None:  # fmt: skip
        self.path = Path(path)
        self.schema = schema
        self.row_group_rows = max(1, row_group_rows)
        self.rows = 0
        self.record: ShardRecord | None = None
        self._tmp = temp_path(self.path)
        self._sink = HashingSink(open(self._tmp, "wb"))  # noqa: SIM115 (closed by the writer or __exit__)
        self._writer = pq.ParquetWriter(self._sink, schema, compression=compression)
        self._pending: list[pa.Table] = []
        self._pending_rows = 0

    def write(self, table: pa.Table) -> None:
        """Add rows; a full row group is written at once."""
        if table.num_rows == 0:
            return
        if table.schema != self.schema:
            table = table.cast(self.schema)
        self._pending.append(table)
        self._pending_rows += table.num_rows
        self.rows += table.num_rows
        while self._pending_rows >= self.row_group_rows:
            self._flush(self.row_group_rows)

    def write_all(self, tables: Iterable[pa.Table]) -> None:
        """`write` every table of an iterable (consumed lazily)."""
        for table in tables:
            self.write(table)

    def _flush(self, rows: int) -> None:
        merged = pa.concat_tables(self._pending).combine_chunks()
        self._writer.write_table(merged.slice(0, rows).replace_schema_metadata(self.schema.metadata),
                                 row_group_size=rows)  # fmt: skip
        rest = merged.slice(rows)
        self._pending = [rest] if rest.num_rows else []
        self._pending_rows = rest.num_rows

    def commit(self, metadata: dict[bytes, bytes] | None = None, record_path: Path | None = None) -> ShardRecord:
        """Write the last row group and the footer (with `metadata` added), fsync, write the shard's record to
        `record_path` (when given) and rename the shard into place; return the record."""
        if self._pending_rows:
            self._flush(self._pending_rows)
        if metadata:
            self._writer.add_key_value_metadata(metadata)
        self._writer.close()
        self._sink.close()
        with open(self._tmp, "rb") as handle:
            os.fsync(handle.fileno())
        stored = pq.read_schema(self._tmp)  # the footer's schema: what readers see (list fields renamed)
        self.record = ShardRecord(self.path.name, self.rows, self._sink.bytes, schema_fingerprint(stored),
                                  self._sink.content_hash())  # fmt: skip
        if record_path is not None:
            Path(record_path).parent.mkdir(exist_ok=True)
            write_json_atomic(Path(record_path), self.record.to_json())
        os.replace(self._tmp, self.path)
        return self.record

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if isinstance(exc, OSError) and not exc.filename:
            exc.filename = str(self.path)  # a failed write() names no file: say which shard it was
        if self._tmp.exists():
            if self._writer.is_open:
                with contextlib.suppress(OSError):  # the footer of a failed file may not be writable either
                    self._writer.close()
            with contextlib.suppress(OSError):  # nor its buffered bytes: the file is deleted anyway
                self._sink.close()
            self._tmp.unlink(missing_ok=True)
