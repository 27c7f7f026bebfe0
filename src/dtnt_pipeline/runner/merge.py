"""Merging the job manifests of a stage split into N independent jobs (`dtnt merge-manifests`).

Job I of N (`--shard-index I --num-shards N`) writes the shards whose index % N == I and its own
`_manifest.shard-I-of-N.json`. Merging checks that every job finished with the same configuration, inputs and
code, that every planned shard is present and that no other shard is, then writes `_errors.jsonl` and a
`_manifest.json` identical to the one a single uninterrupted run writes.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.runner.manifest import MANIFEST_FILE, PARTIAL_MANIFEST_PATTERN, read_partial_manifests
from dtnt_pipeline.runner.shards import (
    SHARD_PATTERN,
    StageResult,
    shard_indices_present,
    write_complete_manifest,
    writing,
)

# Keys every job must agree on, and the keys the merged manifest takes from them.
_SAME_KEYS: tuple[str, ...] = ("stage", "schema_version", "code_version", "config_hash", "input_fingerprint")
_SAME_KEYS += ("upstream", "planned_shards", "shard_pattern")
_BASE_KEYS: tuple[str, ...] = ("stage", "schema_version", "code_version", "config", "config_hash")
_BASE_KEYS += ("input_fingerprint", "upstream", "shard_pattern")


def _job_name(index: int, count: int) -> str:
    return PARTIAL_MANIFEST_PATTERN.format(index=index, count=count)


def _choose_split(found: dict[tuple[int, int], dict[str, Any]], stage_dir: Path, num_shards: int | None) -> int:
    """The N of the split to merge: the only one present, or the one asked for."""
    splits = sorted({count for _, count in found})
    if not splits:
        raise StageError(
            f"{stage_dir} holds no job manifest (_manifest.shard-I-of-N.json): run the stage with "
            "--shard-index I --num-shards N first"
        )
    if num_shards is None and len(splits) > 1:
        raise StageError(
            f"{stage_dir} holds job manifests of runs split into {' and '.join(map(str, splits))} jobs: pass "
            "--num-shards to choose which to merge"
        )
    chosen = splits[0] if num_shards is None else num_shards
    if chosen not in splits:
        raise StageError(f"{stage_dir} holds no manifest of a run split into {chosen} jobs (found {splits})")
    return chosen


def select_jobs(stage_dir: Path, num_shards: int | None = None) -> dict[int, dict[str, Any]]:
    """Job index -> manifest of every job of one split; StageError when one is missing or unfinished."""
    found = read_partial_manifests(stage_dir)
    count = _choose_split(found, stage_dir, num_shards)
    jobs = {index: m for (index, n), m in found.items() if n == count}
    odd = sorted(i for i in jobs if i >= count)
    if odd:
        raise StageError(f"{stage_dir}: {_job_name(odd[0], count)} has a shard index outside [0, {count})")
    missing = [i for i in range(count) if i not in jobs]
    if missing:
        raise StageError(
            f"{stage_dir}: job(s) {', '.join(map(str, missing))} of {count} have no manifest (never ran, or still "
            f"starting): run the stage with --shard-index I --num-shards {count} for each, then merge again"
        )
    unfinished = [_job_name(i, count) for i in range(count) if not jobs[i].get("complete")]
    if unfinished:
        raise StageError(
            f"{stage_dir}: {', '.join(unfinished)} did not finish (still running, or interrupted): re-run those "
            "jobs with the same options to resume them, then merge again"
        )
    return jobs


def _describe(groups: dict[str, list[int]]) -> str:
    """'VALUE in job(s) 0, 2; OTHER in job(s) 1' for JSON-encoded values grouped by job."""
    parts = []
    for value, indices in groups.items():
        shown = json.loads(value) if value.startswith('"') else value
        parts.append(f"{shown} in job(s) {', '.join(map(str, indices))}")
    return "; ".join(parts)


def check_consistent(jobs: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """The first job's manifest, once every job agrees with it on config, inputs, code and shard plan."""
    for key in _SAME_KEYS:
        groups: dict[str, list[int]] = {}
        for index, manifest in sorted(jobs.items()):
            groups.setdefault(json.dumps(manifest.get(key), sort_keys=True), []).append(index)
        if len(groups) > 1:
            raise StageError(
                f"the jobs' manifests disagree on {key} ({_describe(groups)}): re-run the odd job(s) with the "
                "same options as the others (and --overwrite), then merge again"
            )
    return jobs[min(jobs)]


def _listed_shards(jobs: dict[int, dict[str, Any]], count: int) -> dict[int, int]:
    """Shard index -> input units, from the jobs' manifests; StageError when a job lists another's shard."""
    listed: dict[int, int] = {}
    for job, manifest in jobs.items():
        for entry in manifest.get("shards", []):
            index = int(entry["name"].removeprefix("part-").removesuffix(".parquet"))
            if index % count != job:
                raise StageError(f"{_job_name(job, count)} lists {entry['name']}, which belongs to another job")
            listed[index] = int(entry["inputs"])
    return listed


def check_shards(stage_dir: Path, jobs: dict[int, dict[str, Any]], planned: int) -> list[tuple[int, int]]:
    """(index, input units) of every planned shard; StageError naming missing or stray shards."""
    count = len(jobs)
    listed = _listed_shards(jobs, count)
    present = set(shard_indices_present(stage_dir))
    missing = [i for i in range(planned) if i not in present or i not in listed]
    if missing:
        names = ", ".join(f"{SHARD_PATTERN.format(index=i)} (job {i % count})" for i in missing[:10])
        more = f" and {len(missing) - 10} more" if len(missing) > 10 else ""
        owners = ", ".join(str(job) for job in sorted({i % count for i in missing}))
        raise StageError(
            f"{stage_dir} lacks {len(missing)} of {planned} planned shards: {names}{more}. Re-run job(s) {owners} "
            f"(--shard-index J --num-shards {count}, same options) to write them, then merge again"
        )
    stray = sorted(present - set(range(planned)))
    if stray:
        names = ", ".join(SHARD_PATTERN.format(index=i) for i in stray[:10])
        raise StageError(
            f"{stage_dir} holds {len(stray)} stray shard(s) that no job planned: {names} (left from a run with other "
            "options?). Delete them, or re-run every job with --overwrite, then merge again"
        )
    return [(i, listed[i]) for i in range(planned)]


def merge_stage(stage_dir: Path, num_shards: int | None = None) -> StageResult:
    """Check the jobs of a split stage and write its complete `_manifest.json` and `_errors.jsonl`."""
    start = time.perf_counter()
    stage_dir = Path(stage_dir)
    if not stage_dir.is_dir():
        raise StageError(f"--stage-dir {stage_dir} is not a directory")
    jobs = select_jobs(stage_dir, num_shards)
    reference = check_consistent(jobs)
    shards = check_shards(stage_dir, jobs, int(reference["planned_shards"]))
    base = {key: reference[key] for key in _BASE_KEYS}
    base["partition"] = {"shard_index": None, "num_shards": None}
    with writing(stage_dir):
        counts = write_complete_manifest(stage_dir, base, shards)["counts"]
    return StageResult(
        out_dir=stage_dir,
        num_inputs=counts["inputs"],
        num_rows=counts["rows"],
        num_skipped=counts["skipped"],
        num_warnings=counts["warnings"],
        num_shards=counts["shards"],
        num_shards_reused=counts["shards"],
        elapsed_s=time.perf_counter() - start,
        manifest_path=stage_dir / MANIFEST_FILE,
        complete=True,
    )


def merge_when_complete(stage_dir: Path, num_shards: int) -> bool:
    """Merge when every job of the N-job split has finished (what the last job does); whether it merged.

    Two jobs finishing together both merge: the writes are atomic and identical, so either result stands. A
    merge that finds a problem does nothing here; `dtnt merge-manifests` reports it.
    """
    found = read_partial_manifests(stage_dir)
    jobs = [m for (index, count), m in found.items() if count == num_shards and index < num_shards]
    if len(jobs) < num_shards or not all(m.get("complete") for m in jobs):
        return False
    try:
        merge_stage(stage_dir, num_shards)
    except StageError:
        return False
    return True
