"""`dtnt pseudo-label`."""

from __future__ import annotations

import functools
from pathlib import Path

import click

from dtnt_pipeline.cli.common import report, run_options, stage_errors
from dtnt_pipeline.cli.optimizer_options import budget_options
from dtnt_pipeline.cli.params import bounded
from dtnt_pipeline.optimize.settings import DEFAULT_METHOD, DEFAULT_OBJECTIVE, DEFAULT_SEED, METHODS
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runtime.device_option import DEVICE, DEVICE_HELP
from dtnt_pipeline.workdir import HEATMAPS


@click.command("pseudo-label")
@click.option(
    "--data",
    "data_dir",
    required=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Work directory with vectors/ and goals/.",
)
@click.option(
    "--checkpoint",
    required=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Stage-1 model.pt from `dtnt train-stage1`.",
)
@budget_options("Optimiser ")
@click.option(
    "--mr-weight",
    type=bounded("mr_weight"),
    default=DEFAULT_OBJECTIVE.mr_weight,
    show_default=True,
    help="Objective: mr_weight x E[miss] + (1 - mr_weight) x E[minFDE].",
)
@click.option("--k", type=bounded("k"), default=DEFAULT_OBJECTIVE.k, show_default=True, help="Goals per set.")
@click.option("--method", type=click.Choice(METHODS), default=DEFAULT_METHOD, show_default=True,
              help="Goal-set optimiser: default (this project's: coverage local search, soft-coverage annealing "
              "and exact refinement) or hill-climb (the paper's Algorithm 1, 8 restarts share a budget).")  # fmt: skip
@click.option("--miss-threshold-m", type=bounded("miss_threshold_m"), default=DEFAULT_OBJECTIVE.miss_threshold_m,
              show_default=True,
              help='A goal set misses a future endpoint farther than this from every goal (metres).')  # fmt: skip
@click.option(
    "--seed",
    type=bounded("seed"),
    default=DEFAULT_SEED,
    show_default=True,
    help="Base seed (each sample derives its own).",
)
@click.option(
    "--device",
    type=DEVICE,
    default="auto",
    show_default=True,
    help="Where stage 1 runs: " + DEVICE_HELP + " The optimiser runs on the CPU workers.",
)
@click.option("--batch-size", type=bounded("batch_size"), default=64, show_default=True,
              help='Samples per stage-1 forward pass.')  # fmt: skip
@run_options
def pseudo_label(data_dir: Path, checkpoint: Path, time_ms: float | None, max_evals: int | None, mr_weight: float,
                 k: int, method: str, miss_threshold_m: float, seed: int, device: str, batch_size: int,
                 options: RunOptions) -> None:  # fmt: skip
    """Stage-1 heatmaps (DATA/heatmaps/) and the offline optimiser's goal sets (DATA/pseudo_labels/).

    \b
    Example:
      dtnt pseudo-label --data work/ --checkpoint runs/stage1/model.pt --time-ms 100 --workers 2
      dtnt pseudo-label --data work/ --checkpoint runs/stage1/model.pt --max-evals 20000 --seed 0
    """
    from dtnt_pipeline.optimize.settings import Budget, Objective
    from dtnt_pipeline.pseudolabel.run import run_pseudo_label

    with stage_errors():
        objective = Objective(k=k, miss_threshold_m=miss_threshold_m, mr_weight=mr_weight)
        budget = Budget.from_options(time_ms, max_evals, seed)
        show = functools.partial(report, max_error_rate=options.max_error_rate, noun=HEATMAPS.name)
        result = run_pseudo_label(data_dir, checkpoint, objective, budget, method=method, batch_size=batch_size,
                                  device=device, options=options, on_heatmaps=show)  # fmt: skip
    report(result.pseudo_labels, options.max_error_rate, noun="pseudo-labels")
