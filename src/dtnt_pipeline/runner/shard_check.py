"""Committed shards are checked before a resumed run reuses them: a shard that is damaged, changed since it was
written, lacks a column, or was made by another run (another config, other inputs: copied in from another work
directory) is named in one line with the fix."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io.integrity import (
    CONFIG_HASH_KEY,
    INPUT_FINGERPRINT_KEY,
    UNITS_HASH_KEY,
    file_content_hash,
    read_record,
    schema_fingerprint,
    units_hash,
)
from dtnt_pipeline.runner.shards import ShardTask, first_line, shard_path, shard_record_path


@dataclass(frozen=True)
class ResumeCheck:
    """What a reused shard must match: the stage's name (named in the fix), schema, config hash and inputs."""

    stage: str
    schema: pa.Schema
    config_hash: str
    input_fingerprint: str


def check_committed(tasks: Iterable[ShardTask], check: ResumeCheck) -> None:
    """StageError naming the first committed shard of `tasks` that this run must not reuse."""
    for task in tasks:
        path = Path(shard_path(Path(task.out_dir), task.index))
        problem = shard_problem(task, path, check)
        if problem:
            raise StageError(
                f"{path} {problem}: delete it and run the same command again to re-make that {check.stage} "
                "shard, or pass --overwrite to re-make them all"
            )


def shard_problem(task: ShardTask, path: Path, check: ResumeCheck) -> str | None:
    """Why the committed shard at `path` cannot be reused for `task` (None when it can)."""
    try:
        file = pq.ParquetFile(path)
        footer_schema = file.schema_arrow
    except (pa.ArrowException, OSError) as exc:
        return f"is damaged ({first_line(exc)})"
    if schema_fingerprint(footer_schema) != schema_fingerprint(check.schema):
        missing = sorted(set(check.schema.names) - set(footer_schema.names))
        return f"lacks column(s) {', '.join(missing)}" if missing else "has other columns or types than this stage"
    metadata = file.metadata.metadata or {}
    if UNITS_HASH_KEY not in metadata:
        return "was written by an older dtnt-pipeline (no run stamp or content hash)"
    if metadata.get(CONFIG_HASH_KEY) != check.config_hash.encode():
        return "was made with another configuration (copied in from another work directory or run?)"
    if metadata.get(INPUT_FINGERPRINT_KEY) != check.input_fingerprint.encode():
        return "was made from other inputs (copied in from another work directory?)"
    if metadata.get(UNITS_HASH_KEY) != units_hash(task.units).encode():
        return "was made from other input units than this shard's (copied from another shard?)"
    return _content_problem(task, path)


def _content_problem(task: ShardTask, path: Path) -> str | None:
    """Why the file's bytes differ from the record written with it (None when they match)."""
    record = read_record(shard_record_path(Path(task.out_dir), task.index))
    if record is None:
        return f"has no readable record ({shard_record_path(Path(task.out_dir), task.index)})"
    size = path.stat().st_size
    if record.bytes != size:
        return f"is {size} bytes, {record.bytes} when it was written (truncated or replaced?)"
    if file_content_hash(path) != record.content_hash:
        return "has changed since it was written (its content hash differs from its record)"
    return None
