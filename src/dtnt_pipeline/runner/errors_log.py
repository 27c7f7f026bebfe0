"""Error records: one JSON object per skipped input (or dropped part of an input)."""

from __future__ import annotations

import json
import traceback
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.io.naming import ERRORS_FILE
from dtnt_pipeline.runner.error_kinds import error_kind, error_reason

__all__ = [
    "ERRORS_FILE", "ErrorRecord", "SkippedTargets", "iter_errors", "read_errors", "record_from_exception",
    "skipped_targets",
]  # fmt: skip


@dataclass(frozen=True)
class ErrorRecord:
    """One problem with one input.

    path: the input file; scenario_id: where known; kind: a stable tag (see InputError);
    reason: a sentence for a person; skipped: True when the whole input/sample was dropped,
    False when only a part (one lane, say) was dropped and the rest kept.
    """

    stage: str
    path: str
    kind: str
    reason: str
    scenario_id: str | None = None
    sample_id: str | None = None
    skipped: bool = True

    def to_json(self) -> dict[str, Any]:
        """The record as a JSON-ready dict."""
        return asdict(self)


def record_from_exception(stage: str, path: str, exc: BaseException, **ids: str | None) -> ErrorRecord:
    """Turn an exception raised while processing `path` into a record a person can act on."""
    if isinstance(exc, InputError):
        return ErrorRecord(
            stage=stage,
            path=path,
            kind=exc.kind,
            reason=exc.message,
            scenario_id=exc.scenario_id or ids.get("scenario_id"),
            sample_id=ids.get("sample_id"),
        )
    kind = error_kind(exc)
    if kind is not None:
        return ErrorRecord(
            stage=stage,
            path=path,
            kind=kind,
            reason=f"{path}: {error_reason(exc)}",
            scenario_id=ids.get("scenario_id"),
            sample_id=ids.get("sample_id"),
        )
    frame = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
    where = f" (at {Path(frame.filename).name}:{frame.lineno})" if frame else ""
    return ErrorRecord(
        stage=stage,
        path=path,
        kind="unexpected",
        reason=f"unexpected {type(exc).__name__}: {exc}{where}",
        scenario_id=ids.get("scenario_id"),
        sample_id=ids.get("sample_id"),
    )


def iter_errors(path: Path) -> Iterator[dict[str, Any]]:
    """The records of an _errors.jsonl file one at a time (none when missing); memory bounded by one line."""
    if not Path(path).exists():
        return
    with open(path) as handle:
        for line in handle:
            if line.strip():
                yield json.loads(line)


def read_errors(path: Path) -> list[dict[str, Any]]:
    """All records of an _errors.jsonl file (empty when missing)."""
    return list(iter_errors(path))


@dataclass(frozen=True)
class SkippedTargets:
    """Targets `dtnt preprocess` skipped (records with ``"skipped": true`` in ``vectors/_errors.jsonl``).

    A record names one target (its ``sample_id``) or one whole input (a scenario or file without a sample id:
    counted as one target, which is exact for Argoverse 1 / 2 and a lower bound for a Waymo scenario whose
    targets could not be read). examples: a few ids (sample, scenario or file), for the messages.
    """

    count: int
    examples: tuple[str, ...]


def _example(record: dict[str, Any]) -> str:
    """'sample X (kind)' for a skipped target, 'file.csv scenario S (kind)' for a skipped input."""
    if record.get("sample_id"):
        return f"sample {record['sample_id']} ({record.get('kind')})"
    scenario = f" scenario {record['scenario_id']}" if record.get("scenario_id") else ""
    return f"{Path(str(record.get('path'))).name}{scenario} ({record.get('kind')})"


def skipped_targets(vectors_dir: Path, known_sample_ids: set[str] | frozenset[str] = frozenset()) -> SkippedTargets:
    """The targets preprocess skipped (`vectors_dir`'s error records), each counted once; warnings
    (``"skipped": false``) and sample ids in `known_sample_ids` (already in the data) are not counted."""
    seen: set[tuple[str, ...]] = set()
    examples: list[str] = []
    for record in iter_errors(Path(vectors_dir) / ERRORS_FILE):
        if not record.get("skipped", True):
            continue
        sample = record.get("sample_id")
        if sample is not None and sample in known_sample_ids:
            continue
        key = ("sample", str(sample)) if sample else ("input", str(record.get("path")), str(record.get("scenario_id")))
        if key not in seen:
            seen.add(key)
            if len(examples) < 3:
                examples.append(_example(record))
    return SkippedTargets(count=len(seen), examples=tuple(examples))
