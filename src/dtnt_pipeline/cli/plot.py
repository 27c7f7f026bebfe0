"""`dtnt plot`."""

from __future__ import annotations

from pathlib import Path

import click

from dtnt_pipeline.cli.common import stage_errors
from dtnt_pipeline.cli.params import bounded


def _names(value: str | None) -> tuple[str, ...] | None:
    if value is None:
        return None
    names = tuple(n.strip() for n in value.split(",") if n.strip())
    if not names:
        raise click.BadParameter("give selector names separated by commas, e.g. nms,optimize", param_hint="--compare")
    return names


@click.command()
@click.option(
    "--data",
    "data_dir",
    required=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Work directory holding vectors/ (and goals/, heatmaps/ when they exist).",
)
@click.option("--sample-id", default=None, help="The sample to draw (a sample_id of WORK_DIR/vectors).")
@click.option("--random", "random_count", type=bounded("random"), default=None, help="Draw a grid of N samples.")
@click.option("--seed", type=bounded("seed"), default=0, show_default=True, help="Seed of the --random draw.")
@click.option(
    "--predictions",
    multiple=True,
    type=click.Path(path_type=Path),
    help="predictions.parquet (repeatable); its selector column names the panel.",
)
@click.option(
    "--heatmaps/--no-heatmaps",
    default=None,
    help="Draw WORK_DIR/heatmaps (required with --heatmaps; by default drawn when present).",
)
@click.option("--compare", default=None, help="Selectors side by side, in this order: e.g. nms,optimize,setpred.")
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=Path), help="Figure file (.png).")
def plot(
    data_dir: Path,
    sample_id: str | None,
    random_count: int | None,
    seed: int,
    predictions: tuple[Path, ...],
    heatmaps: bool | None,
    compare: str | None,
    out: Path,
) -> None:
    """Draw a sample (map, agents, goal candidates, heatmap, predictions, ground truth) or a grid of samples.

    \b
    Examples:
      dtnt plot --data work/ --sample-id ID --predictions predictions.parquet --heatmaps --out fig.png
      dtnt plot --data work/ --sample-id ID --predictions nms.parquet --predictions opt.parquet \\
          --compare nms,optimize --out compare.png
      dtnt plot --data work/ --random 16 --seed 0 --out grid.png
    """
    from dtnt_pipeline.viz.run import PlotConfig
    from dtnt_pipeline.viz.run import plot as run_plot

    config = PlotConfig(data_dir=data_dir, out=out, sample_id=sample_id, random_count=random_count, seed=seed,
                        predictions=predictions, compare=_names(compare), heatmaps=heatmaps)  # fmt: skip
    with stage_errors():
        path = run_plot(config)
    click.echo(f"wrote {path}")
