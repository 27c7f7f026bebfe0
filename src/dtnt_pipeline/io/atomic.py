"""Atomic file writes: write to `<name>.incomplete`, fsync, then rename over the final name."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

INCOMPLETE_SUFFIX = ".incomplete"


def _commit(tmp: Path, final: Path) -> None:
    with open(tmp, "rb") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, final)


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write `data` to `path` so that readers see either the old file or the whole new one."""
    tmp = path.with_name(path.name + INCOMPLETE_SUFFIX)
    try:
        tmp.write_bytes(data)
        _commit(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json_atomic(path: Path, payload: Any) -> None:
    """Atomically write `payload` as indented, key-sorted JSON."""
    write_bytes_atomic(path, (json.dumps(payload, indent=2, sort_keys=True, default=str) + "\n").encode())


def write_jsonl_atomic(path: Path, records: Iterable[dict[str, Any]]) -> None:
    """Atomically write one JSON object per line."""
    lines = [json.dumps(r, sort_keys=True, default=str) for r in records]
    write_bytes_atomic(path, ("\n".join(lines) + ("\n" if lines else "")).encode())


def write_parquet_atomic(path: Path, table: pa.Table, *, compression: str = "zstd") -> None:
    """Atomically write a Parquet file (row groups of at most 1024 rows, so readers can stream)."""
    tmp = path.with_name(path.name + INCOMPLETE_SUFFIX)
    try:
        pq.write_table(table, tmp, compression=compression, row_group_size=1024)
        _commit(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
