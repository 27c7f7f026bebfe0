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

__all__ = ["ERRORS_FILE", "ErrorRecord", "iter_errors", "read_errors", "record_from_exception"]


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
