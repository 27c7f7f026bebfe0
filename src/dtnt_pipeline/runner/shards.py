"""Stage-directory pieces shared by the stage runner (runner/stage.py) and the manifest merge (runner/merge.py).

Shard naming (`part-00000.parquet` + its `_errors/part-00000.jsonl` error file; the metadata names are owned by
io/naming.py), committing one shard (its rows streamed into io/shard_writer.py), the per-shard summaries, the run
counts (`StageResult`) and the complete `_manifest.json` + `_errors.jsonl`.
"""

from __future__ import annotations

import contextlib
import json
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io import naming, os_errors
from dtnt_pipeline.io.atomic import INCOMPLETE_SUFFIX, open_atomic, write_json_atomic, write_jsonl_atomic
from dtnt_pipeline.io.integrity import ShardRecord, read_record, stamp
from dtnt_pipeline.io.shard_writer import ShardWriter
from dtnt_pipeline.runner.errors_log import ERRORS_FILE, ErrorRecord, iter_errors
from dtnt_pipeline.runner.manifest import MANIFEST_FILE

SHARD_PATTERN = "part-{index:05d}.parquet"
NUM_INPUTS_KEY = b"dtnt.num_inputs"  # Parquet metadata: inputs the shard consumed (samples, records, files)
_SHARD_RE = re.compile(r"^part-(?P<index>\d+)\.parquet$")


@dataclass(frozen=True)
class ShardTask:
    """One shard's work: its index, its input units and everything `process` needs (picklable).

    config_hash / input_fingerprint: the run's, stamped into the shard's metadata (io/integrity.py `stamp`).
    """

    index: int
    units: tuple[str, ...]
    config: Any
    out_dir: str
    config_hash: str = ""
    input_fingerprint: str = ""


@dataclass
class ShardOutput:
    """What `process` returns: the rows, the error records and how many inputs it consumed.

    batches: instead of `table`, an iterator of tables streamed into the shard (memory: one row group); it may
    append to `errors` and add to `num_inputs` while it is consumed (the runner reads both afterwards).
    """

    table: pa.Table
    errors: list[ErrorRecord] = field(default_factory=list)
    num_inputs: int = 0
    batches: Iterable[pa.Table] | None = None


@dataclass(frozen=True)
class ShardSummary:
    """What a worker reports back after committing a shard (small, so results stream cheaply)."""

    index: int
    rows: int
    num_inputs: int
    num_skipped: int
    num_warnings: int
    first_error: str | None


@dataclass(frozen=True)
class StageResult:
    """Counts of a finished run (of this job's shards only, for one job of several).

    manifest_path: the manifest this run wrote (`_manifest.json`, or the job's `_manifest.shard-I-of-N.json`);
    complete: whether `_manifest.json` now describes the whole stage (False for a job whose siblings are not
    all done yet: run `dtnt merge-manifests` when they are).
    """

    out_dir: Path
    num_inputs: int
    num_rows: int
    num_skipped: int
    num_warnings: int
    num_shards: int
    num_shards_reused: int
    elapsed_s: float
    manifest_path: Path | None = None
    complete: bool = True

    @property
    def error_rate(self) -> float:
        """Share of inputs skipped (1.0 when inputs were skipped and none was read)."""
        if not self.num_inputs:
            return 1.0 if self.num_skipped else 0.0
        return self.num_skipped / self.num_inputs


def shard_path(out_dir: Path, index: int) -> Path:
    """Path of shard `index`."""
    return Path(out_dir) / SHARD_PATTERN.format(index=index)


def shard_errors_path(out_dir: Path, index: int) -> Path:
    """Path of shard `index`'s error file (`_errors/part-NNNNN.jsonl`)."""
    return naming.shard_errors_path(Path(out_dir), SHARD_PATTERN.format(index=index))


def shard_record_path(out_dir: Path, index: int) -> Path:
    """Path of shard `index`'s record (`_shards/part-NNNNN.json`: rows, bytes, schema, content hash)."""
    return naming.shard_record_path(Path(out_dir), SHARD_PATTERN.format(index=index))


def task_stamp(task: ShardTask) -> dict[bytes, bytes]:
    """The metadata that ties `task`'s shard to its run (config hash, input fingerprint, its units' hash)."""
    return stamp(task.config_hash, task.input_fingerprint, task.units)


def shard_indices_present(out_dir: Path) -> list[int]:
    """Indices of the committed shards (`part-NNNNN.parquet`) in a stage directory, sorted."""
    found = (_SHARD_RE.match(p.name) for p in Path(out_dir).glob("part-*.parquet"))
    return sorted(int(m["index"]) for m in found if m)


def os_reason(exc: OSError) -> str:
    """An OSError as a short human reason, with the file it concerns (io.os_errors.os_reason)."""
    return os_errors.os_reason(exc)


@contextlib.contextmanager
def writing(directory: Path) -> Iterator[None]:
    """Turn an OSError (disk full, read-only, permission) met while writing into `directory` into a StageError."""
    try:
        yield
    except OSError as exc:
        raise StageError(
            f"cannot write to {directory}: {os_reason(exc)}. Shards already written are kept: free some space "
            "or fix the permissions, then run the same command again to resume"
        ) from exc


def execute_shard(process: Callable[[ShardTask], ShardOutput], task: ShardTask, schema: pa.Schema) -> ShardSummary:
    """Run `process` on one shard, streaming its rows into the shard's hidden temporary file, then commit its
    error file, its record (`_shards/`) and then its parquet (the rename is the commit point)."""
    output = process(task)
    schema = schema.with_metadata({**(output.table.schema.metadata or {}), **(schema.metadata or {})})
    out_dir = Path(task.out_dir)
    with writing(out_dir), ShardWriter(shard_path(out_dir, task.index), schema) as writer:
        writer.write_all(output.batches if output.batches is not None else [output.table])
        errors_path = shard_errors_path(out_dir, task.index)
        errors_path.parent.mkdir(exist_ok=True)
        write_jsonl_atomic(errors_path, (e.to_json() for e in output.errors))
        metadata = {NUM_INPUTS_KEY: str(output.num_inputs).encode(), **task_stamp(task)}
        writer.commit(metadata, shard_record_path(out_dir, task.index))
    skipped = [e for e in output.errors if e.skipped]
    first = output.errors[0] if output.errors else None
    return ShardSummary(
        index=task.index,
        rows=writer.rows,
        num_inputs=output.num_inputs,
        num_skipped=len(skipped),
        num_warnings=len(output.errors) - len(skipped),
        first_error=f"{first.path}: {first.reason}" if first else None,
    )


def summarise_shards(out_dir: Path, shards: Sequence[tuple[int, int]]) -> tuple[list[dict[str, Any]], dict[str, int]]:
    """(manifest shard entries, counts) of committed shards given as (index, number of input units).

    An entry is the shard's record (`_shards/part-NNNNN.json`: name, rows, bytes, schema fingerprint, content
    hash, written with the shard) plus its input count: the one its `process` reported (kept in the Parquet
    metadata), else its units.

    Reads only Parquet footers, the records and the error files, one record at a time (memory does not grow
    with the dataset). StageError when a shard is missing, has no record or differs from it in size or rows.
    """
    entries: list[dict[str, Any]] = []
    skipped = warnings = 0
    for index, inputs in shards:
        path = shard_path(out_dir, index)
        if not path.exists():
            raise StageError(f"{out_dir} lacks shard {path.name}: run the stage again to write it")
        record, recorded = _checked_record(out_dir, index)
        entries.append({**record.to_json(), "inputs": int(recorded) if recorded is not None else inputs})
        for error in iter_errors(shard_errors_path(out_dir, index)):
            skipped += 1 if error.get("skipped", True) else 0
            warnings += 0 if error.get("skipped", True) else 1
    counts = {
        "inputs": sum(e["inputs"] for e in entries),
        "rows": sum(e["rows"] for e in entries),
        "skipped": skipped,
        "warnings": warnings,
        "shards": len(entries),
    }
    return entries, counts


def _checked_record(out_dir: Path, index: int) -> tuple[ShardRecord, bytes | None]:
    """(record, recorded input count) of a committed shard; StageError when the record is missing or does not
    describe the file (its size, its row count)."""
    import pyarrow.parquet as pq

    path = shard_path(out_dir, index)
    record = read_record(shard_record_path(out_dir, index))
    fix = "delete it and run the stage again to re-make it, or pass --overwrite to re-make them all"
    if record is None:
        raise StageError(f"{path} has no record of its content hash ({shard_record_path(out_dir, index)}): {fix}")
    try:
        file = pq.ParquetFile(path)
    except (pa.ArrowException, OSError) as exc:
        raise StageError(f"{path} is damaged ({first_line(exc)}): {fix}") from exc
    if record.name != path.name or record.bytes != path.stat().st_size or record.rows != file.metadata.num_rows:
        raise StageError(
            f"{path} is {path.stat().st_size} bytes and {file.metadata.num_rows} rows, its record says "
            f"{record.bytes} bytes and {record.rows} rows (replaced after it was written?): {fix}"
        )
    return record, (file.metadata.metadata or {}).get(NUM_INPUTS_KEY)


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message (its type name when it has none)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def write_errors_log(out_dir: Path, indices: Sequence[int]) -> None:
    """Concatenate the shards' error files, in shard order, into `_errors.jsonl` (streamed, atomic)."""
    with open_atomic(Path(out_dir) / ERRORS_FILE) as sink:
        for index in indices:
            for record in iter_errors(shard_errors_path(out_dir, index)):
                sink.write(json.dumps(record, sort_keys=True, default=str) + "\n")


def remove_stale_temp_files(out_dir: Path) -> None:
    """Delete shard temp files left by killed workers (call only when no shard write can be in flight)."""
    for folder in (Path(out_dir), Path(out_dir) / naming.ERRORS_DIR):
        for path in folder.glob(f"{naming.TEMP_PREFIX}*{INCOMPLETE_SUFFIX}"):
            path.unlink(missing_ok=True)


def write_complete_manifest(
    out_dir: Path, manifest: dict[str, Any], shards: Sequence[tuple[int, int]]
) -> dict[str, Any]:
    """Write `_errors.jsonl` and the complete `_manifest.json` (base `manifest` + counts + shards); return it."""
    entries, counts = summarise_shards(out_dir, shards)
    write_errors_log(out_dir, [index for index, _ in shards])
    full = {**manifest, "complete": True, "counts": counts, "shards": entries}
    write_json_atomic(Path(out_dir) / MANIFEST_FILE, full)
    remove_stale_temp_files(out_dir)
    return full
