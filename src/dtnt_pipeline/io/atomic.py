"""Atomic file writes: write to a unique hidden `.<name>.<pid>-<token>.incomplete`, fsync, then rename over the name.

The temporary name is unique per writer, so two processes writing the same file at once (a retried task, two
array jobs finishing together) never write into each other's temporary file: the last rename wins and readers
always see one whole file.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO, Any

import pyarrow as pa
import pyarrow.parquet as pq

from dtnt_pipeline.io.naming import INCOMPLETE_SUFFIX, temp_name

__all__ = ["INCOMPLETE_SUFFIX", "naming_file", "open_atomic", "temp_path", "write_json_atomic", "write_parquet_atomic"]


def temp_path(path: Path) -> Path:
    """A hidden temporary name beside `path` (Parquet readers skip it), unique to this process and call."""
    return path.with_name(temp_name(path.name, f"{os.getpid()}-{secrets.token_hex(4)}"))


@contextlib.contextmanager
def naming_file(path: Path) -> Iterator[None]:
    """Give an OSError raised inside the block that names no file (a failed write(): "File too large", "No
    space left on device") the name of `path`, the file being written, so every message can say which."""
    try:
        yield
    except OSError as exc:
        if not exc.filename:
            exc.filename = str(path)
        raise


def _commit(tmp: Path, final: Path) -> None:
    with open(tmp, "rb") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, final)


@contextlib.contextmanager
def open_atomic(path: Path, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file for writing; on a clean exit it replaces `path`, on an error it is removed."""
    tmp = temp_path(Path(path))
    try:
        with naming_file(path), open(tmp, mode) as handle:
            yield handle
        with naming_file(path):
            _commit(tmp, Path(path))
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write `data` to `path` so that readers see either the old file or the whole new one."""
    with open_atomic(path, "wb") as handle:
        handle.write(data)


def write_json_atomic(path: Path, payload: Any) -> None:
    """Atomically write `payload` as indented, key-sorted JSON."""
    write_bytes_atomic(path, (json.dumps(payload, indent=2, sort_keys=True, default=str) + "\n").encode())


def write_jsonl_atomic(path: Path, records: Iterable[dict[str, Any]]) -> None:
    """Atomically write one JSON object per line (streamed: `records` may be a generator)."""
    with open_atomic(path, "w") as handle:
        for record in records:
            handle.write(json.dumps(record, sort_keys=True, default=str) + "\n")


def write_parquet_atomic(path: Path, table: pa.Table, *, compression: str = "zstd") -> None:
    """Atomically write a Parquet file (row groups of at most 1024 rows, so readers can stream)."""
    tmp = temp_path(Path(path))
    try:
        with naming_file(path):
            pq.write_table(table, tmp, compression=compression, row_group_size=1024)
            _commit(tmp, Path(path))
    finally:
        tmp.unlink(missing_ok=True)
