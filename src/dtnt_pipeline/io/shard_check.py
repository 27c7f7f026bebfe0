"""Committed shards are checked before a resumed run reuses them: a damaged one is named with the fix."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from dtnt_pipeline.errors import StageError


def check_committed(paths: Iterable[Path], stage: str) -> None:
    """StageError naming the first shard whose Parquet footer cannot be read."""
    for path in paths:
        try:
            pq.ParquetFile(path).metadata  # noqa: B018 (reads and checks the footer)
        except (pa.ArrowException, OSError) as exc:
            reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise StageError(
                f"{path} is damaged ({reason}): delete it and run '{stage}' again to re-make that shard, "
                "or pass --overwrite to re-make them all"
            ) from exc
