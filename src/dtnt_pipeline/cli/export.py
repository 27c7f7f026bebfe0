"""`dtnt export`."""

from __future__ import annotations

from pathlib import Path

import click

from dtnt_pipeline.cli.common import stage_errors
from dtnt_pipeline.cli.params import bounded
from dtnt_pipeline.export import FORMATS
from dtnt_pipeline.export.checks import SPLITS
from dtnt_pipeline.workdir import WorkDir


@click.command("export")
@click.option("--predictions", required=True, type=click.Path(path_type=Path), help="predictions.parquet.")
@click.option(
    "--data",
    "data_dir",
    required=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Work directory of the split to submit (its vectors/ names every target).",
)
@click.option("--format", "fmt", required=True, type=click.Choice(FORMATS), help="Leaderboard format.")
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=Path), help="Submission file.")
@click.option(
    "--split",
    type=click.Choice(SPLITS),
    default="test",
    show_default=True,
    help="test: the targets must have no future (the leaderboard split); validation: a labelled split.",
)
@click.option("--account-name", default="", help="Waymo: the account (e-mail) registered with the challenge.")
@click.option("--method-name", default="", help="Waymo: unique_method_name shown on the leaderboard.")
@click.option("--author", "authors", multiple=True, help="Waymo: an author (repeat for each).")
@click.option("--affiliation", default="", help="Waymo: affiliation.")
@click.option("--description", default="", help="Waymo: method description.")
@click.option("--method-link", default="", help="Waymo: link to the paper or code.")
@click.option("--num-model-parameters", default="", help="Waymo: model size, e.g. 1.2M.")
@click.option(
    "--scenarios-per-shard",
    type=bounded("scenarios_per_shard"),
    default=10_000,
    show_default=True,
    help="Waymo: scenarios per submission.binproto shard in the .tar.gz.",
)
def export(predictions: Path, data_dir: Path, fmt: str, out: Path, split: str, account_name: str,
           method_name: str, authors: tuple[str, ...], affiliation: str, description: str, method_link: str,
           num_model_parameters: str, scenarios_per_shard: int) -> None:  # fmt: skip
    """Write predictions as a leaderboard submission file (world frame), refusing one it would reject.

    \b
    Formats:
      argoverse2  av2-api ChallengeSubmission parquet (scenario_id, track_id, probability,
                  predicted_trajectory_x/_y; 60 steps, K <= 6)
      waymo       MotionChallengeSubmission shards in a .tar.gz (16 points at 2 Hz per trajectory,
                  K <= 6; --account-name and --method-name required)
      argoverse1  argoverse-api generate_forecasting_h5 file (30 steps; needs h5py)

    \b
    Example:
      dtnt export --predictions predictions.parquet --data work_test/ --format argoverse2 --out av2_sub.parquet
      dtnt export --predictions predictions.parquet --data work_test/ --format waymo --out sub.tar.gz \\
        --account-name me@example.org --method-name dtnt
    """
    from dtnt_pipeline.export import ExportConfig
    from dtnt_pipeline.export import export as run_export
    from dtnt_pipeline.export.waymo import WaymoHeader

    header = WaymoHeader(
        account_name=account_name,
        unique_method_name=method_name,
        authors=authors,
        affiliation=affiliation,
        description=description,
        method_link=method_link,
        num_model_parameters=num_model_parameters,
    )
    config = ExportConfig(WorkDir(data_dir).vectors, predictions, fmt, out, split, header, scenarios_per_shard)
    with stage_errors():
        result = run_export(config)
    for warning in result.warnings:
        click.echo(f"warning: {warning}", err=True)
    click.echo(
        f"{result.out}: {fmt} submission, {result.num_samples} targets in {result.num_scenarios} scenarios; "
        f"checked: {', '.join(result.checks)}"
    )
