"""The generic stage runner: shards, resume, manifest, error log, progress.

A stage supplies a list of input units (file paths, or upstream shard names), a picklable top-level
`process(task) -> ShardOutput` function and its config. The runner groups units into fixed shards (by sorted
order, so the output does not depend on the number of workers or jobs), skips shards already written, runs the
rest on an executor, and writes `_manifest.json` and `_errors.jsonl`.

Layout of a stage directory (names owned by io/naming.py; every non-shard name starts with `_` or `.`, so any
Parquet reader opens the directory as one dataset)::

    part-00000.parquet           # committed by rename; its presence marks the shard done
    _errors/part-00000.jsonl     # the shard's error records, written before the parquet
    _manifest.json               # config, fingerprints, counts, versions; "complete": true at the end
    _errors.jsonl                # all shards' records, in shard order
    _manifest.shard-1-of-3.json  # only with --shard-index 1 --num-shards 3: that job's own manifest

A shard's rows may come from `process` as one table or as an iterator of tables (`ShardOutput.batches`),
streamed into the Parquet file one row group at a time (io/shard_writer.py).

A stage split into N independent jobs (`shard_index`/`num_shards`) runs the shards whose index % N equals its
shard index. Each job writes only its shards and its own `_manifest.shard-I-of-N.json`, never `_manifest.json`,
so jobs on a shared filesystem never clobber each other. `runner.merge.merge_stage` (`dtnt merge-manifests`)
checks that every planned shard is there and writes `_manifest.json` + `_errors.jsonl`; the job that finishes
last does the same (an idempotent, atomic write: two jobs merging at once write identical files).
"""

from __future__ import annotations

import functools
import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa

from dtnt_pipeline import __version__
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.hashing import stable_hash
from dtnt_pipeline.io import naming
from dtnt_pipeline.io.atomic import write_json_atomic
from dtnt_pipeline.runner.errors_log import ERRORS_FILE
from dtnt_pipeline.runner.execution import hashed_config
from dtnt_pipeline.runner.executor import LocalExecutor
from dtnt_pipeline.runner.lock import exclusive
from dtnt_pipeline.runner.manifest import MANIFEST_FILE, partial_manifest_path, read_manifest, read_partial_manifests
from dtnt_pipeline.runner.merge import merge_when_complete
from dtnt_pipeline.runner.options import DEFAULTS, RunOptions
from dtnt_pipeline.runner.progress import progress_bar
from dtnt_pipeline.runner.shard_check import ResumeCheck, check_committed
from dtnt_pipeline.runner.shards import (
    SHARD_PATTERN,
    ShardOutput,
    ShardTask,
    StageResult,
    execute_shard,
    os_reason,
    shard_errors_path,
    shard_path,
    shard_record_path,
    summarise_shards,
    write_complete_manifest,
    writing,
)


@dataclass(frozen=True)
class StageRun:
    """How to run one stage.

    units: the inputs, in a stable order; shard_size: units per shard; process: top-level function;
    config: frozen dataclass (hashed into the manifest); upstream: manifests of the stages read;
    input_fingerprint: a hash of the inputs (paths and sizes, or upstream manifest hashes);
    shard_index/num_shards: run only the shards with index % num_shards == shard_index (one job of several).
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


def _config_payload(run: StageRun) -> dict[str, Any]:
    return {"stage": run.stage, "schema_version": run.schema_version, "config": hashed_config(run.config)}


def is_partial(run: StageRun) -> bool:
    """Whether `run` is one job of several (--num-shards given)."""
    return run.num_shards is not None


def run_manifest_path(run: StageRun) -> Path:
    """The manifest this run writes: `_manifest.json`, or its job's `_manifest.shard-I-of-N.json`."""
    if run.num_shards is None or run.shard_index is None:
        return run.out_dir / MANIFEST_FILE
    return partial_manifest_path(run.out_dir, run.shard_index, run.num_shards)


def _remove_previous(run: StageRun) -> None:
    """--overwrite: the whole directory for a full run; only this job's shards and manifests for one job."""
    out = run.out_dir
    if not is_partial(run):
        if out.exists():
            shutil.rmtree(out)
        return
    for task in plan_tasks(run):
        shard_path(out, task.index).unlink(missing_ok=True)
        shard_errors_path(out, task.index).unlink(missing_ok=True)
        shard_record_path(out, task.index).unlink(missing_ok=True)
    for path in (run_manifest_path(run), out / MANIFEST_FILE, out / ERRORS_FILE):
        path.unlink(missing_ok=True)


def _check_existing(run: StageRun, config_hash: str) -> None:
    """StageError when a manifest in the directory (whole-stage or any job's) has another config or inputs."""
    out = run.out_dir
    found = {out / MANIFEST_FILE: read_manifest(out)}
    found.update({partial_manifest_path(out, i, n): m for (i, n), m in read_partial_manifests(out).items()})
    for path, existing in found.items():
        if existing is None:
            continue
        if existing.get("config_hash") != config_hash or existing.get("input_fingerprint") != run.input_fingerprint:
            raise StageError(
                f"{out} already holds '{existing.get('stage')}' output made with a different configuration or "
                f"different inputs ({path.name}: config {existing.get('config_hash')} vs {config_hash}, inputs "
                f"{existing.get('input_fingerprint')} vs {run.input_fingerprint}); pass --overwrite to replace "
                "it, or choose another directory"
            )


def _prepare_out_dir(run: StageRun, overwrite: bool, config_hash: str) -> None:
    out = run.out_dir
    if not (overwrite and not is_partial(run)):
        naming.check_layout(out)  # an old-layout directory is replaced only by a full --overwrite run
    try:
        if overwrite:
            _remove_previous(run)
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StageError(f"cannot create output directory {out}: {os_reason(exc)}") from exc
    if not overwrite:
        _check_existing(run, config_hash)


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


def planned_shard_count(num_units: int, shard_size: int) -> int:
    """How many shards `num_units` units make at `shard_size` units per shard."""
    size = max(1, shard_size)
    return (num_units + size - 1) // size


def plan_tasks(run: StageRun) -> list[ShardTask]:
    """All shard tasks of this run (before skipping finished ones), honouring --shard-index/--num-shards."""
    if run.shard_index is not None and run.num_shards is None:
        raise StageError("--shard-index needs --num-shards (the number of jobs the stage is split into)")
    units = list(run.units)
    size = max(1, run.shard_size)
    out_dir = os.path.abspath(run.out_dir)  # workers on other hosts resolve it the same way
    stamp = {"config_hash": stable_hash(_config_payload(run)), "input_fingerprint": run.input_fingerprint}
    tasks = [
        ShardTask(index=i, units=tuple(units[start : start + size]), config=run.config, out_dir=out_dir, **stamp)
        for i, start in enumerate(range(0, len(units), size))
    ]
    if run.num_shards is not None:
        if run.shard_index is None or not 0 <= run.shard_index < run.num_shards:
            raise StageError(f"--shard-index must be in [0, {run.num_shards}), got {run.shard_index}")
        tasks = [t for t in tasks if t.index % run.num_shards == run.shard_index]
    return tasks


def run_stage(run: StageRun, options: RunOptions = DEFAULTS) -> StageResult:
    """Run (or resume) a stage, or one job of it; return its counts.

    Raises StageError on a mismatched existing output, an unwritable directory or a lost worker. With
    options.fail_fast, the first skipped input raises StageError (shards already written stay valid).
    options.progress: None shows a bar only on a terminal. (The job split is `run.shard_index/num_shards`.)
    """
    start = time.perf_counter()
    executor = options.executor or LocalExecutor(1)
    overwrite, fail_fast, progress = options.overwrite, options.fail_fast, options.progress
    config_hash = stable_hash(_config_payload(run))
    all_tasks = plan_tasks(run)
    job = f"shard-{run.shard_index}-of-{run.num_shards}" if is_partial(run) else ""
    with exclusive(run.out_dir, job):
        _prepare_out_dir(run, overwrite, config_hash)
        todo = [t for t in all_tasks if not shard_path(run.out_dir, t.index).exists()]
        reused = len(all_tasks) - len(todo)
        pending = {t.index for t in todo}
        check = ResumeCheck(run.stage, run.schema, config_hash, run.input_fingerprint)
        check_committed([t for t in all_tasks if t.index not in pending], check)  # before the manifest changes
        with writing(run.out_dir):
            write_json_atomic(run_manifest_path(run), _manifest(run, config_hash, False, {}))
        _run_tasks(run, executor, todo, (reused, len(all_tasks)), fail_fast, progress)
        return finalize_stage(run, all_tasks, config_hash, reused, time.perf_counter() - start)


def _run_tasks(
    run: StageRun,
    executor: Any,
    todo: list[ShardTask],
    done_total: tuple[int, int],
    fail_fast: bool,
    progress: bool | None,
) -> None:
    """Run `todo` on the executor with a progress bar; --fail-fast stops at the first skipped input."""
    job = functools.partial(execute_shard, run.process, schema=run.schema)
    bar = progress_bar(done_total[1], run.stage, "shard", progress, initial=done_total[0])
    results = executor.map(job, todo)
    rows_done = 0
    try:
        for summary in results:
            rows_done += summary.rows
            bar.set_postfix(rows=rows_done, refresh=False)
            bar.update(1)
            if fail_fast and summary.num_skipped:
                raise StageError(f"--fail-fast: {summary.first_error}")
    finally:
        close = getattr(results, "close", None)
        if close is not None:
            close()  # stop the executor's remaining work at once
        bar.close()


def finalize_stage(
    run: StageRun, tasks: list[ShardTask], config_hash: str, reused: int, elapsed_s: float
) -> StageResult:
    """Write the complete manifest and _errors.jsonl (for one job: its own manifest, then merge if it is last)."""
    shards = [(t.index, len(t.units)) for t in tasks]
    complete = True
    with writing(run.out_dir):
        if is_partial(run):
            manifest = _partial_manifest(run, config_hash, shards)
            complete = _merge_if_last(run)
        else:
            manifest = write_complete_manifest(run.out_dir, _manifest(run, config_hash, True, {}), shards)
    counts = manifest["counts"]
    return StageResult(
        out_dir=run.out_dir,
        num_inputs=counts["inputs"],
        num_rows=counts["rows"],
        num_skipped=counts["skipped"],
        num_warnings=counts["warnings"],
        num_shards=counts["shards"],
        num_shards_reused=reused,
        elapsed_s=elapsed_s,
        manifest_path=run_manifest_path(run),
        complete=complete,
    )


def _partial_manifest(run: StageRun, config_hash: str, shards: Sequence[tuple[int, int]]) -> dict[str, Any]:
    """Write this job's complete `_manifest.shard-I-of-N.json` (its shards, counts and the planned total)."""
    entries, counts = summarise_shards(run.out_dir, shards)
    manifest = _manifest(run, config_hash, True, counts)
    manifest["shards"] = entries
    manifest["planned_shards"] = planned_shard_count(len(run.units), run.shard_size)
    write_json_atomic(run_manifest_path(run), manifest)
    return manifest


def _merge_if_last(run: StageRun) -> bool:
    """Merge the jobs' manifests when every job of this split is complete; whether _manifest.json now is."""
    assert run.num_shards is not None
    return merge_when_complete(run.out_dir, run.num_shards)
