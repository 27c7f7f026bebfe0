"""The one way a stage's output is read: `open_stage` returns the shards its manifest vouches for, verified.

    view = open_stage(WORK / "vectors", "vectors", 3, "dtnt preprocess", columns=[...])
    for batch in view.iter_batches(columns=[...]): ...

Only the shards `_manifest.json` lists are read (a `part-*.parquet` it does not list is ignored and noted);
each must have the size, row count and schema fingerprint the manifest records (checked always: a footer
read), the columns its consumer needs and, with `verify_hash` (the default: see docs/benchmarks.md for the
cost), the content hash its writer computed while writing it (io/integrity.py). Any mismatch, a damaged file
or a manifest that is not a JSON object is one StageError line naming the file and the fix: re-run the command
that writes the stage with --overwrite. Reading a verified shard turns Arrow's errors into the same kind of line.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io.integrity import ShardRecord, file_content_hash, schema_fingerprint
from dtnt_pipeline.runner.manifest import manifest_hash, read_manifest, require_stage

_LOG = logging.getLogger("dtnt.stage")
_SHARD_NAME = re.compile(r"^part-\d+\.parquet$")


def _fix(command: str) -> str:
    return f"re-run `{command}` with --overwrite"


def _reason(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


@dataclass(frozen=True)
class Shard:
    """One verified shard of a stage: its path, row count and the command that re-makes it (for messages)."""

    path: Path
    rows: int
    command: str

    @property
    def name(self) -> str:
        """The shard's file name (`part-00000.parquet`)."""
        return self.path.name

    def read(self, columns: Sequence[str] | None = None) -> pa.Table:
        """The shard's rows (only `columns` when given); StageError when the file cannot be decoded."""
        return read_shard(self.path, columns, command=self.command)

    def iter_batches(self, columns: Sequence[str] | None = None, batch_size: int = 256) -> Iterator[pa.RecordBatch]:
        """Stream the shard in record batches (memory: one batch)."""
        try:
            file = pq.ParquetFile(self.path)
            yield from file.iter_batches(batch_size=batch_size, columns=_cols(columns))
        except (pa.ArrowException, OSError) as exc:
            raise StageError(f"{self.path} cannot be read ({_reason(exc)}): {_fix(self.command)}") from exc


def _cols(columns: Sequence[str] | None) -> list[str] | None:
    return None if columns is None else list(columns)


def read_shard(path: Path, columns: Sequence[str] | None = None, *, command: str | None = None) -> pa.Table:
    """One shard's rows (a worker reading a shard `open_stage` verified); StageError naming the file, the
    missing column or Arrow's reason, and the fix, instead of Arrow's own exception."""
    fix = _fix(command) if command else "re-run the command that writes this stage with --overwrite"
    try:
        file = pq.ParquetFile(path)
        missing = [c for c in columns or () if c not in file.schema_arrow.names]
        if missing:
            raise StageError(f"{path} lacks column(s) {', '.join(missing)}: {fix}")
        return file.read(columns=_cols(columns))
    except (pa.ArrowException, OSError) as exc:
        raise StageError(f"{path} cannot be read ({_reason(exc)}): {fix}") from exc


@dataclass(frozen=True)
class StageView:
    """A complete stage's verified shards (in manifest order) and its manifest.

    columns: the columns every shard has; strays: `part-*.parquet` files in the folder that the manifest does
    not list (ignored).
    """

    stage_dir: Path
    manifest: dict[str, Any]
    shards: tuple[Shard, ...]
    columns: tuple[str, ...]
    strays: tuple[Path, ...]

    @property
    def paths(self) -> tuple[Path, ...]:
        """The shards' paths."""
        return tuple(s.path for s in self.shards)

    @property
    def num_rows(self) -> int:
        """Rows in all shards."""
        return sum(s.rows for s in self.shards)

    def by_name(self) -> dict[str, Shard]:
        """Shard file name -> shard."""
        return {s.name: s for s in self.shards}

    def iter_batches(self, columns: Sequence[str] | None = None, batch_size: int = 256) -> Iterator[pa.RecordBatch]:
        """Stream record batches over every shard (memory bounded by one batch)."""
        for shard in self.shards:
            yield from shard.iter_batches(columns, batch_size)

    def read_table(self, columns: Sequence[str] | None = None) -> pa.Table:
        """All shards as one table (for small data: evaluation, figures, tests)."""
        if not self.shards:
            raise StageError(f"{self.stage_dir} has no shards")
        return pa.concat_tables([s.read(columns) for s in self.shards])


def check_made_from(view: StageView, upstream_dir: Path) -> None:
    """StageError when `view`'s stage was made from another output than the one in `upstream_dir` (its manifest
    records the hash of the upstream manifest it read: a stage folder copied in from another work directory)."""
    upstream = read_manifest(Path(upstream_dir))
    if upstream is None:
        return
    made_from = (view.manifest.get("upstream") or {}).get(upstream.get("stage"))
    if made_from is not None and made_from != manifest_hash(upstream):
        raise StageError(
            f"{view.stage_dir} was made from another {upstream.get('stage')} output than {upstream_dir} (copied in "
            "from another work directory?): re-run the command that writes it with --overwrite"
        )


def open_stage(
    stage_dir: Path,
    stage: str,
    schema_version: int,
    command: str,
    *,
    columns: Sequence[str] = (),
    verify_hash: bool = True,
    allow_empty: bool = False,
) -> StageView:
    """The verified shards of a complete stage (see the module docstring); `columns`: what the consumer needs.

    StageError (one line naming the file and the fix) when the manifest is missing, unreadable, of another
    stage or version, incomplete or lists no shard records (an older version), and when a listed shard is
    missing, of another size, row count or schema, lacks a needed column or (with `verify_hash`) has changed;
    and, unless `allow_empty`, when the stage holds no row (a consumer of 0 readable inputs fails).
    """
    stage_dir = Path(stage_dir)
    manifest = require_stage(stage_dir, stage, schema_version, command)
    records = _records(stage_dir, manifest, command)
    shards = tuple(_verified(stage_dir / r.name, r, command, columns, verify_hash) for r in records)
    if not allow_empty and not any(s.rows for s in shards):
        raise StageError(
            f"{stage_dir} holds no rows (every input of `{command}` was skipped? see its _errors.jsonl): "
            "nothing to read"
        )
    common = _common_columns(shards)
    listed = {r.name for r in records}
    strays = tuple(sorted(p for p in stage_dir.glob("part-*.parquet") if p.name not in listed))
    if strays:
        _LOG.warning(
            "%s: ignoring %d shard(s) its manifest does not list: %s",
            stage_dir, len(strays), ", ".join(p.name for p in strays[:5]),
        )  # fmt: skip
    return StageView(stage_dir, manifest, shards, common, strays)


def _records(stage_dir: Path, manifest: dict[str, Any], command: str) -> list[ShardRecord]:
    """The manifest's shard records; StageError when one is missing its hash (an older version) or malformed."""
    entries = manifest.get("shards")
    if not isinstance(entries, list):
        raise StageError(f"{stage_dir}/_manifest.json lists no shards: {_fix(command)}")
    records = []
    for entry in entries:
        record = ShardRecord.from_json(entry)
        if record is None or not _SHARD_NAME.match(record.name):
            raise StageError(
                f"{stage_dir}/_manifest.json lists a shard without its size, schema and content hash ({entry!r:.60}): "
                f"written by an older dtnt-pipeline or edited; {_fix(command)}"
            )
        records.append(record)
    return records


def _verified(path: Path, record: ShardRecord, command: str, columns: Sequence[str], verify_hash: bool) -> Shard:
    """The shard at `path` once it matches its manifest record (StageError otherwise)."""
    if not path.is_file():
        raise StageError(f"{path} is listed in its manifest but missing: {_fix(command)}")
    size = path.stat().st_size
    if size != record.bytes:
        raise StageError(
            f"{path} is {size} bytes, its manifest says {record.bytes} (truncated or replaced?): {_fix(command)}"
        )
    try:
        file = pq.ParquetFile(path)
        schema = file.schema_arrow
    except (pa.ArrowException, OSError) as exc:
        raise StageError(f"{path} is damaged ({_reason(exc)}): {_fix(command)}") from exc
    missing = [c for c in columns if c not in schema.names]
    if missing:
        raise StageError(f"{path} lacks column(s) {', '.join(missing)}: {_fix(command)}")
    if schema_fingerprint(schema) != record.schema_fingerprint or file.metadata.num_rows != record.rows:
        raise StageError(
            f"{path} has other columns or rows than its manifest records (replaced after it was written?): "
            f"{_fix(command)}"
        )
    if verify_hash and file_content_hash(path) != record.content_hash:
        raise StageError(
            f"{path} has changed since it was written (its content hash differs from its manifest's): {_fix(command)}"
        )
    return Shard(path, record.rows, command)


def _common_columns(shards: Sequence[Shard]) -> tuple[str, ...]:
    """The columns of the first shard (every shard was checked against the manifest's schema fingerprints)."""
    return tuple(pq.read_schema(shards[0].path).names) if shards else ()


def read_table(stage_dir: Path, columns: Sequence[str] | None = None) -> pa.Table:
    """All rows of a complete stage of any kind (its own manifest names the stage and version), verified like
    `open_stage` (for small data: notebooks and tests)."""
    manifest = read_manifest(Path(stage_dir))
    if manifest is None:
        raise StageError(f"{stage_dir} has no _manifest.json: run the command that writes it first")
    stage, version = str(manifest.get("stage")), manifest.get("schema_version")
    view = open_stage(Path(stage_dir), stage, version if isinstance(version, int) else -1, f"the {stage} stage",
                      allow_empty=True)  # fmt: skip
    return view.read_table(columns)
