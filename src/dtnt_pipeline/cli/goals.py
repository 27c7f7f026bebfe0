"""`dtnt sample-goals`."""

from __future__ import annotations

from pathlib import Path

import click

from dtnt_pipeline.bounds import MAX_CANDIDATES
from dtnt_pipeline.cli.common import report, run_options, stage_errors
from dtnt_pipeline.cli.params import bounded
from dtnt_pipeline.goals.lattice import REGIONS
from dtnt_pipeline.goals.run import GoalConfig, run_sample_goals
from dtnt_pipeline.goals.spacing import DEFAULT_SPACING_M
from dtnt_pipeline.runner.options import RunOptions


@click.command("sample-goals")
@click.option(
    "--data",
    "data_dir",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Work directory; reads DATA/vectors/, writes DATA/goals/.",
)
@click.option(
    "--spacing-m",
    type=bounded("spacing_m"),
    default=DEFAULT_SPACING_M,
    show_default=True,
    help="Spacing of the goal lattice (aligned with the target's last observed position).",
)
@click.option(
    "--radius-m",
    type=bounded("radius_m"),
    default=3.0,
    show_default=True,
    help="Keep lattice points within this distance of a lane centerline (ties kept).",
)
@click.option(
    "--region",
    type=click.Choice(REGIONS),
    default="centerline",
    show_default=True,
    help="centerline: within --radius-m of a centerline (the paper); polygon: inside the lane polygon "
    "(left boundary + reversed right boundary), centerline rule for lanes without boundaries; "
    "both: the union.",
)
@click.option(
    "--max-candidates",
    type=bounded("max_candidates"),
    default=MAX_CANDIDATES,
    show_default=True,
    help="Refuse (before any work) a lattice that could give a sample more goal candidates than this: from "
    "--spacing-m, --radius-m and the map window (docs/bounds.md).",
)
@run_options
def sample_goals(
    data_dir: Path,
    spacing_m: float,
    radius_m: float,
    region: str,
    max_candidates: int,
    options: RunOptions,
) -> None:
    """Dense goal candidates near the lanes of every sample, with goal and lane labels, to DATA/goals/.

    \b
    Example:
      dtnt sample-goals --data work/ --workers 2
    """
    with stage_errors():
        config = GoalConfig(spacing_m=spacing_m, radius_m=radius_m, region=region, max_candidates=max_candidates)
        result = run_sample_goals(
            config,
            data_dir,
            options,
        )
    report(result, options.max_error_rate)
