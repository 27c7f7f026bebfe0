"""How a stage runs, apart from what it computes: one frozen `RunOptions`, built once by the CLI.

Every stage entry point (`run_preprocess`, `run_sample_goals`, `run_heatmaps`, `run_pseudo_labels`) and the
generic runner `runner.stage.run_stage` take it; `max_error_rate` is read by the CLI's report.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dtnt_pipeline.bounds import check_fields


@dataclass(frozen=True)
class RunOptions:
    """executor: an `runner.executor.Executor` (None: one local process); overwrite: replace an existing output
    instead of resuming it; fail_fast: stop at the first skipped input; progress: None shows a bar only on a
    terminal; shard_index/num_shards: run only the shards with index % num_shards == shard_index (one job of
    several); workers: the executor's worker processes (for per-worker torch threads); max_error_rate: the
    share of skipped inputs above which the command exits 1."""

    executor: Any = None
    overwrite: bool = False
    fail_fast: bool = False
    progress: bool | None = None
    shard_index: int | None = None
    num_shards: int | None = None
    workers: int = 1
    max_error_rate: float = 0.05

    def __post_init__(self) -> None:
        check_fields(self)


DEFAULTS = RunOptions()  # one local process, resume, no progress bar off a terminal
