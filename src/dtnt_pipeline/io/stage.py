"""The generic stage runner: shards, resume, manifest, error log, progress.

A stage supplies a list of input units (file paths, or upstream shard names), a picklable top-level
`process(task) -> ShardOutput` function and its config. The runner groups units into fixed shards (by sorted
order, so the output does not depend on the number of workers), skips shards already written, runs the rest on
an executor, and writes `manifest.json` and `errors.jsonl`.

Layout of a stage directory::

    part-00000.parquet          # committed by rename; its presence marks the shard done
    part-00000.errors.jsonl     # the shard's error records, written before the parquet
    manifest.json               # config, fingerprints, counts, versions; "complete": true at the end
    errors.jsonl                # all shards' records, in shard order
"""

from __future__ import annotations

import functools
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa

from dtnt_pipeline import __version__
from dtnt_pipeline.config import config_dict, stable_hash
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io.atomic import write_json_atomic, write_jsonl_atomic, write_parquet_atomic
from dtnt_pipeline.io.errors_log import ERRORS_FILE, ErrorRecord, read_errors
from dtnt_pipeline.io.executor import LocalExecutor
from dtnt_pipeline.io.manifest import MANIFEST_FILE, read_manifest

SHARD_PATTERN = "part-{index:05d}.parquet"


@dataclass(frozen=True)
class ShardTask:
    """One shard's work: its index, its input units and everything `process` needs (picklable)."""

    index: int
    units: tuple[str, ...]
    config: Any
    out_dir: str


@dataclass
class ShardOutput:
    """What `process` returns: the rows, the error records and how many inputs it consumed."""

    table: pa.Table
    errors: list[ErrorRecord] = field(default_factory=list)
    num_inputs: int = 0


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
    """Counts of a finished run."""

    out_dir: Path
    num_inputs: int
    num_rows: int
    num_skipped: int
    num_warnings: int
    num_shards: int
    num_shards_reused: int
    elapsed_s: float

    @property
    def error_rate(self) -> float:
        """Share of inputs skipped."""
        return self.num_skipped / self.num_inputs if self.num_inputs else 0.0


@dataclass(frozen=True)
class StageRun:
    """How to run one stage.

    units: the inputs, in a stable order; shard_size: units per shard; process: top-level function;
    config: frozen dataclass (hashed into the manifest); upstream: manifests of the stages read;
    input_fingerprint: a hash of the inputs (paths and sizes, or upstream manifest hashes).
    """

    stage: str
    schema_version: int
    out_dir: Path
    units: Sequence[str]
    process: Callable[[ShardTask], ShardOutput]
    config: Any
    schema: pa.Schema
    shard_size: int = 256
    input_fingerprint: str = ""
    upstream: dict[str, str] = field(default_factory=dict)
    shard_index: int | None = None
    num_shards: int | None = None


def shard_path(out_dir: Path, index: int) -> Path:
    """Path of shard `index`."""
    return out_dir / SHARD_PATTERN.format(index=index)


def shard_errors_path(out_dir: Path, index: int) -> Path:
    """Path of shard `index`'s error sidecar."""
    return out_dir / SHARD_PATTERN.format(index=index).replace(".parquet", ".errors.jsonl")


def execute_shard(process: Callable[[ShardTask], ShardOutput], task: ShardTask, schema: pa.Schema) -> ShardSummary:
    """Run `process` on one shard and commit its error sidecar, then its parquet (the commit point)."""
    output = process(task)
    table = output.table.cast(schema) if output.table.schema != schema else output.table
    out_dir = Path(task.out_dir)
    write_jsonl_atomic(shard_errors_path(out_dir, task.index), [e.to_json() for e in output.errors])
    write_parquet_atomic(shard_path(out_dir, task.index), table)
    skipped = [e for e in output.errors if e.skipped]
    first = output.errors[0] if output.errors else None
    return ShardSummary(
        index=task.index,
        rows=table.num_rows,
        num_inputs=output.num_inputs,
        num_skipped=len(skipped),
        num_warnings=len(output.errors) - len(skipped),
        first_error=f"{first.path}: {first.reason}" if first else None,
    )


def _config_payload(run: StageRun) -> dict[str, Any]:
    return {"stage": run.stage, "schema_version": run.schema_version, "config": config_dict(run.config)}


def _prepare_out_dir(run: StageRun, overwrite: bool, config_hash: str) -> None:
    out = run.out_dir
    if overwrite and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    existing = read_manifest(out)
    if existing is None:
        return
    if existing.get("config_hash") != config_hash or existing.get("input_fingerprint") != run.input_fingerprint:
        raise StageError(
            f"{out} already holds '{existing.get('stage')}' output made with a different configuration or "
            f"different inputs (config {existing.get('config_hash')} vs {config_hash}, inputs "
            f"{existing.get('input_fingerprint')} vs {run.input_fingerprint}); pass --overwrite to replace it, "
            "or choose another directory"
        )


def _manifest(run: StageRun, config_hash: str, complete: bool, counts: dict[str, Any]) -> dict[str, Any]:
    payload = _config_payload(run)
    return {
        "stage": run.stage,
        "schema_version": run.schema_version,
        "code_version": __version__,
        "config": payload["config"],
        "config_hash": config_hash,
        "input_fingerprint": run.input_fingerprint,
        "upstream": run.upstream,
        "complete": complete,
        "counts": counts,
        "shard_pattern": SHARD_PATTERN,
        "partition": {"shard_index": run.shard_index, "num_shards": run.num_shards},
    }


def plan_tasks(run: StageRun) -> list[ShardTask]:
    """All shard tasks of this run (before skipping finished ones), honouring --shard-index/--num-shards."""
    units = list(run.units)
    size = max(1, run.shard_size)
    tasks = [
        ShardTask(index=i, units=tuple(units[start : start + size]), config=run.config, out_dir=str(run.out_dir))
        for i, start in enumerate(range(0, len(units), size))
    ]
    if run.num_shards is not None:
        if run.shard_index is None or not 0 <= run.shard_index < run.num_shards:
            raise StageError(f"--shard-index must be in [0, {run.num_shards}), got {run.shard_index}")
        tasks = [t for t in tasks if t.index % run.num_shards == run.shard_index]
    return tasks


def run_stage(
    run: StageRun,
    *,
    executor: Any = None,
    overwrite: bool = False,
    fail_fast: bool = False,
    progress: bool | None = None,
) -> StageResult:
    """Run (or resume) a stage; return its counts. Raises StageError on a mismatched existing output.

    With fail_fast, the first skipped input raises StageError (shards already written stay valid).
    progress: None shows a bar only on a terminal.
    """
    from tqdm.auto import tqdm

    start = time.perf_counter()
    executor = executor or LocalExecutor(1)
    config_hash = stable_hash(_config_payload(run))
    _prepare_out_dir(run, overwrite, config_hash)
    all_tasks = plan_tasks(run)
    write_json_atomic(run.out_dir / MANIFEST_FILE, _manifest(run, config_hash, False, {}))
    todo = [t for t in all_tasks if not shard_path(run.out_dir, t.index).exists()]
    reused = len(all_tasks) - len(todo)
    job = functools.partial(execute_shard, run.process, schema=run.schema)
    disable = (not sys.stderr.isatty()) if progress is None else not progress
    bar = tqdm(total=len(all_tasks), initial=reused, desc=run.stage, unit="shard", disable=disable)
    rows_done = 0
    try:
        for summary in executor.map(job, todo):
            rows_done += summary.rows
            bar.update(1)
            bar.set_postfix(rows=rows_done, refresh=False)
            if fail_fast and summary.num_skipped:
                raise StageError(f"--fail-fast: {summary.first_error}")
    finally:
        bar.close()
    return finalize_stage(run, all_tasks, config_hash, reused, time.perf_counter() - start)


def finalize_stage(
    run: StageRun, tasks: list[ShardTask], config_hash: str, reused: int, elapsed_s: float
) -> StageResult:
    """Gather shard sidecars into errors.jsonl and write the complete manifest."""
    import pyarrow.parquet as pq

    records: list[dict[str, Any]] = []
    shards = []
    num_rows = 0
    for task in tasks:
        path = shard_path(run.out_dir, task.index)
        rows = pq.ParquetFile(path).metadata.num_rows
        num_rows += rows
        shard_records = read_errors(shard_errors_path(run.out_dir, task.index))
        records.extend(shard_records)
        shards.append({"name": path.name, "rows": rows, "inputs": len(task.units)})
    num_inputs = sum(len(t.units) for t in tasks)
    skipped = sum(1 for r in records if r.get("skipped", True))
    counts = {
        "inputs": num_inputs,
        "rows": num_rows,
        "skipped": skipped,
        "warnings": len(records) - skipped,
        "shards": len(tasks),
    }
    write_jsonl_atomic(run.out_dir / ERRORS_FILE, records)
    manifest = _manifest(run, config_hash, True, counts)
    manifest["shards"] = shards
    write_json_atomic(run.out_dir / MANIFEST_FILE, manifest)
    return StageResult(
        out_dir=run.out_dir,
        num_inputs=num_inputs,
        num_rows=num_rows,
        num_skipped=skipped,
        num_warnings=len(records) - skipped,
        num_shards=len(tasks),
        num_shards_reused=reused,
        elapsed_s=elapsed_s,
    )
