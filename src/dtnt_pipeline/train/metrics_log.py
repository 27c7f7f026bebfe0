"""RUN_DIR/metrics.jsonl: one JSON record per finished epoch, rewritten atomically after each epoch."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from dtnt_pipeline.io.atomic import write_jsonl_atomic

METRICS_FILE = "metrics.jsonl"


def read_metrics(run_dir: Path) -> list[dict[str, Any]]:
    """The records of RUN_DIR/metrics.jsonl (empty when there is none)."""
    path = Path(run_dir) / METRICS_FILE
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


class MetricsLog:
    """The epoch records of a run; `append` rewrites the file so a crash never leaves half a line."""

    def __init__(self, run_dir: Path, keep_epochs: int = 0) -> None:
        """Open the log of `run_dir`, keeping the records of the first `keep_epochs` epochs (for resume)."""
        self.path = Path(run_dir) / METRICS_FILE
        self.records = [r for r in read_metrics(run_dir) if int(r.get("epoch", 0)) <= keep_epochs]
        write_jsonl_atomic(self.path, self.records)

    def append(self, record: dict[str, Any]) -> None:
        """Add one epoch's record and rewrite the file."""
        self.records.append(record)
        self.rewrite()

    def rewrite(self) -> None:
        """Write `records` to the file (atomically)."""
        write_jsonl_atomic(self.path, self.records)
