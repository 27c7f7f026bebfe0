"""`dtnt pseudo-label` from Python: stage-1 heatmaps (WORK/heatmaps), then the optimiser's goal sets over them
(WORK/pseudo_labels), in one typed call.

The two halves run on different machinery: stage 1 on `device` (on a GPU in this one process, the model loaded
once; on the CPU in the `options` workers, each with its share of the cores' torch threads), the optimiser on the
`options` CPU workers. The heatmap half never stops at the first skipped sample (`fail_fast` applies to the
optimiser half only): a sample stage 1 cannot read is recorded in heatmaps/_errors.jsonl, and the run stops
before the optimiser when their share exceeds `options.max_error_rate`.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io.naming import ERRORS_FILE
from dtnt_pipeline.optimize.settings import DEFAULT_BUDGET, DEFAULT_METHOD, DEFAULT_OBJECTIVE, Budget, Objective
from dtnt_pipeline.pseudolabel.goal_sets import PseudoLabelConfig, run_pseudo_labels
from dtnt_pipeline.pseudolabel.heatmaps import HeatmapConfig, run_heatmaps
from dtnt_pipeline.runner.executor import LocalExecutor
from dtnt_pipeline.runner.options import DEFAULTS, RunOptions
from dtnt_pipeline.runner.shards import StageResult
from dtnt_pipeline.runtime.device import resolve_device, threads_per_worker
from dtnt_pipeline.workdir import WorkDir


@dataclass(frozen=True)
class PseudoLabelResult:
    """The counts of both halves: `heatmaps` (WORK/heatmaps) and `pseudo_labels` (WORK/pseudo_labels)."""

    heatmaps: StageResult
    pseudo_labels: StageResult


def labels_config(heatmaps_dir: Path, objective: Objective, budget: Budget, method: str) -> PseudoLabelConfig:
    """The optimiser half's config over `heatmaps_dir` (`run_pseudo_labels` sets the objective's cell size to the
    heatmaps' lattice spacing)."""
    return PseudoLabelConfig(str(heatmaps_dir), objective, budget, method)


def heatmap_run(
    data_dir: Path, checkpoint: Path, batch_size: int, device: str, options: RunOptions
) -> tuple[HeatmapConfig, RunOptions]:
    """The heatmap half's config and options: `device` resolved (StageError when CUDA is asked for but absent);
    on a GPU one process (the model loaded once), else the `options` workers with a share of the cores each;
    never --fail-fast (a skipped sample is recorded, and the error rate is checked afterwards)."""
    resolved = str(resolve_device(device))
    on_gpu = resolved.startswith("cuda")
    config = HeatmapConfig(checkpoint=os.path.abspath(checkpoint), data_dir=os.path.abspath(data_dir),
                           batch_size=batch_size, device=resolved,
                           threads_per_worker=0 if on_gpu else threads_per_worker(options.workers))  # fmt: skip
    executor = LocalExecutor(1) if on_gpu else options.executor
    return config, dataclasses.replace(options, executor=executor, fail_fast=False)


def check_error_rate(result: StageResult, max_error_rate: float) -> None:
    """StageError when `result` skipped more than `max_error_rate` of its inputs (or read none of them)."""
    if result.num_inputs == 0 and (result.num_skipped or result.num_shards):
        raise StageError(f"{result.out_dir}: no input could be read ({result.num_skipped} skipped)")
    if result.error_rate > max_error_rate:
        raise StageError(
            f"{result.out_dir}: {result.error_rate:.1%} of inputs were skipped, above --max-error-rate "
            f"{max_error_rate:.1%}; see {result.out_dir / ERRORS_FILE} for the reasons"
        )


def run_pseudo_label(
    data_dir: Path,
    checkpoint: Path,
    objective: Objective = DEFAULT_OBJECTIVE,
    budget: Budget = DEFAULT_BUDGET,
    *,
    method: str = DEFAULT_METHOD,
    batch_size: int = 64,
    device: str = "auto",
    options: RunOptions = DEFAULTS,
    on_heatmaps: Callable[[StageResult], None] | None = None,
) -> PseudoLabelResult:
    """Stage-1 heatmaps of DATA (vectors + goals) by `checkpoint`, then the optimiser's goal sets over them:
    `objective` under `budget` by `method` (what `dtnt pseudo-label` runs; `Budget.from_options` is the
    command line's rule for --time-ms / --max-evals). Each half resumes, or is replaced with `options.overwrite`.

    on_heatmaps: called with the heatmap half's counts before the optimiser starts (the command line prints
    them). StageError on unusable inputs, a device that is absent, or more skipped heatmap samples than
    `options.max_error_rate` allows (the optimiser half is then not run).
    """
    labels_cfg = labels_config(WorkDir(data_dir).heatmaps, objective, budget, method)  # checked before any work
    heat_config, heat_options = heatmap_run(Path(data_dir), Path(checkpoint), batch_size, device, options)
    heat = run_heatmaps(heat_config, heat_options)
    if on_heatmaps is not None:
        on_heatmaps(heat)
    check_error_rate(heat, options.max_error_rate)
    labels_cfg = dataclasses.replace(labels_cfg, heatmaps_dir=str(heat.out_dir))
    labels = run_pseudo_labels(labels_cfg, Path(data_dir), options)
    return PseudoLabelResult(heat, labels)
