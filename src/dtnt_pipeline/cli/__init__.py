"""The `dtnt` command: a thin click layer over the stage functions."""

from __future__ import annotations

import click

from dtnt_pipeline import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 110})
@click.version_option(__version__, prog_name="dtnt")
def main() -> None:
    """DenseTNT pipeline: preprocess -> sample-goals -> train-stage1 -> pseudo-label -> train-setpred -> predict."""


def _register() -> None:
    from dtnt_pipeline.cli import evaluate, goals, merge, preprocess, synth
    from dtnt_pipeline.cli import export as export_cli
    from dtnt_pipeline.cli import plot as plot_cli
    from dtnt_pipeline.cli import predict as predict_cli
    from dtnt_pipeline.cli import pseudo_label as pseudo_label_cli
    from dtnt_pipeline.cli import train_setpred as setpred_cli
    from dtnt_pipeline.cli import train_stage1 as train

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


_register()
