"""Duplicate sample ids in `dtnt preprocess`.

- An identical input file given twice (same bytes under two names): read once, the copy recorded as a
  "duplicate" warning (`identical_inputs`, found by size first and then SHA-256 among files of equal size).
- A target listed twice in one scenario (a repeated `tracks_to_predict` entry): one sample, one warning.
- Two different scenarios with one sample id (two Argoverse 1 folders both holding `1.csv`, one Waymo scenario
  id in two different files): `find_id_clashes` after the run; preprocess then marks the output unusable and
  raises StageError naming both paths.
"""

from __future__ import annotations

import hashlib
from collections import defaultdict
from pathlib import Path

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io.atomic import write_json_atomic
from dtnt_pipeline.raw.scenario import Scenario
from dtnt_pipeline.runner.errors_log import ErrorRecord
from dtnt_pipeline.runner.manifest import MANIFEST_FILE, read_manifest
from dtnt_pipeline.runner.stage_reader import read_shard
from dtnt_pipeline.schemas import vectors as S

DUPLICATE = "duplicate"
_CHUNK = 1 << 20


def unique_targets(scenario: Scenario) -> tuple[list[int], list[int]]:
    """(targets in order without repeats, the track rows that were listed more than once)."""
    seen: dict[int, int] = {}
    for target in scenario.target_indices.tolist():
        seen[int(target)] = seen.get(int(target), 0) + 1
    return list(seen), [t for t, n in seen.items() if n > 1]


def repeated_target_records(scenario: Scenario, repeated: list[int], stage: str) -> list[ErrorRecord]:
    """One warning per target listed more than once (its sample is written once)."""
    return [
        ErrorRecord(
            stage=stage,
            path=scenario.source_path,
            kind=DUPLICATE,
            scenario_id=scenario.scenario_id,
            reason=f"target track {scenario.tracks.track_ids[t]} is listed more than once in the scenario's "
            "targets; its sample is written once",
            skipped=False,
        )
        for t in repeated
    ]


def _sha256(path: str) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def _input_files(unit: str) -> list[Path]:
    path = Path(unit)
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]


def _content_key(unit: str) -> tuple[tuple[str, int], ...]:
    return tuple((p.name if Path(unit).is_dir() else "", p.stat().st_size) for p in _input_files(unit))


def identical_inputs(units: list[str]) -> dict[str, str]:
    """unit -> the earlier unit (in `units` order) with the same bytes (a directory: the same files' bytes)."""
    by_size: dict[tuple[tuple[str, int], ...], list[str]] = defaultdict(list)
    for unit in units:
        by_size[_content_key(unit)].append(unit)
    copies: dict[str, str] = {}
    for group in by_size.values():
        if len(group) < 2:
            continue
        first_of: dict[tuple[str, ...], str] = {}
        for unit in group:
            digest = tuple(_sha256(str(p)) for p in _input_files(unit))
            if digest in first_of:
                copies[unit] = first_of[digest]
            else:
                first_of[digest] = unit
    return copies


def duplicate_input_record(unit: str, original: str, stage: str) -> ErrorRecord:
    """The warning for an input that is a byte-for-byte copy of an earlier one."""
    return ErrorRecord(
        stage=stage,
        path=unit,
        kind=DUPLICATE,
        skipped=False,
        reason=f"{unit} is identical to {original}; its scenarios are written once, from {original}",
    )


def find_id_clashes(vectors_dir: Path, limit: int = 10) -> list[tuple[str, str, str]]:
    """(id, first source path, second source path) of up to `limit` clashes: a sample id written twice, or
    one scenario id read from two different files."""
    first_sample: dict[str, str] = {}
    first_scenario: dict[str, str] = {}
    clashes: list[tuple[str, str, str]] = []
    manifest = read_manifest(vectors_dir) or {}
    for entry in manifest.get("shards", []):  # the shards this run just listed (the manifest is complete)
        shard = Path(vectors_dir) / str(entry["name"])
        table = read_shard(shard, [S.SAMPLE_ID, S.SCENARIO_ID, S.SOURCE_PATH]).to_pydict()
        for sid, scenario, path in zip(table[S.SAMPLE_ID], table[S.SCENARIO_ID], table[S.SOURCE_PATH], strict=True):
            if sid in first_sample:
                clashes.append((f"sample id {sid}", first_sample[sid], path))
            elif first_scenario.setdefault(scenario, path) != path:
                clashes.append((f"scenario id {scenario}", first_scenario[scenario], path))
            first_sample[sid] = path
            if len(clashes) >= limit:
                return clashes
    return clashes


def refuse_id_clashes(vectors_dir: Path) -> None:
    """StageError naming both paths when two different scenarios gave one sample id; the manifest is then
    marked with the error, so that the later stages refuse the output too (`runner.manifest.require_stage`)."""
    clashes = find_id_clashes(vectors_dir)
    if not clashes:
        return
    what, first, second = clashes[0]
    where = f"twice in {first}" if first == second else f"from two different scenarios, {first} and {second}"
    message = (
        f"{what} comes {where} "
        f"({len(clashes)}{'+' if len(clashes) == 10 else ''} clashing id(s)): give each scenario its own file name "
        "or preprocess the two sets into separate work directories, then re-run with --overwrite"
    )
    manifest = read_manifest(vectors_dir) or {}
    write_json_atomic(Path(vectors_dir) / MANIFEST_FILE, {**manifest, "complete": False, "error": message})
    raise StageError(message)
