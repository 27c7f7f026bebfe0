"""The `dtnt` command: a thin click layer over the stage functions."""

from __future__ import annotations

import click

from dtnt_pipeline import __version__
from dtnt_pipeline.cli.params import bounded


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 110})
@click.version_option(__version__, prog_name="dtnt")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars or progress lines; warnings and errors only.")
@click.option(
    "-v", "--verbose", count=True, help="Log level DEBUG (default INFO: progress lines when stderr is not a terminal)."
)
@click.option(
    "--progress-interval",
    type=bounded("progress_interval"),
    default=30.0,
    show_default=True,
    help="Seconds between progress lines when stderr is not a terminal (batch jobs, nohup).",
)
def main(quiet: bool, verbose: int, progress_interval: float) -> None:
    """DenseTNT pipeline: preprocess -> sample-goals -> train-stage1 -> pseudo-label -> train-setpred -> predict.

    Options before the command apply to every command, e.g. `dtnt -q preprocess ...` or
    `dtnt --progress-interval 60 train-stage1 ...`.
    """
    from dtnt_pipeline.runner.progress_log import configure_logging

    configure_logging(verbose=verbose, quiet=quiet, interval_s=progress_interval)


def _register() -> None:
    from dtnt_pipeline.cli import evaluate, goals, merge, preprocess, synth
    from dtnt_pipeline.cli import export as export_cli
    from dtnt_pipeline.cli import plot as plot_cli
    from dtnt_pipeline.cli import predict as predict_cli
    from dtnt_pipeline.cli import pseudo_label as pseudo_label_cli
    from dtnt_pipeline.cli import train_setpred as setpred_cli
    from dtnt_pipeline.cli import train_stage1 as train
    from dtnt_pipeline.cli.config_file import add_config_option

    main.add_command(synth.synth)
    main.add_command(preprocess.preprocess)
    main.add_command(goals.sample_goals)
    main.add_command(train.train_stage1_command)
    main.add_command(pseudo_label_cli.pseudo_label)
    main.add_command(evaluate.evaluate)
    main.add_command(export_cli.export)
    main.add_command(plot_cli.plot)
    main.add_command(merge.merge_manifests)
    main.add_command(setpred_cli.train_setpred_command)
    main.add_command(predict_cli.predict)
    main.add_command(predict_cli.ablation)
    for command in main.commands.values():
        add_config_option(command)  # --config FILE everywhere; the stages and trainers write _config.yaml


_register()
