"""`dtnt preprocess`."""

from __future__ import annotations

import os
from pathlib import Path

import click

from dtnt_pipeline.cli.common import report, run_options, stage_errors
from dtnt_pipeline.cli.params import bounded
from dtnt_pipeline.raw import FORMATS
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.vectors.plan import DEFAULT_SHARD_ROWS
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess


@click.command()
@click.option("--format", "fmt", type=click.Choice(FORMATS), required=True, help="Input dataset format.")
@click.option(
    "--input",
    "inputs",
    multiple=True,
    required=True,
    type=click.Path(exists=True, path_type=Path),
    help="A file or a directory searched recursively; repeatable.",
)
@click.option(
    "--map-dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="Argoverse 1: directory of pruned_argoverse_<CITY>_<n>_vector_map.xml files.",
)
@click.option(
    "--data",
    "data_dir",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Work directory; output goes to DATA/vectors/.",
)
@click.option(
    "--window-m",
    type=bounded("window_half_width_m"),
    default=None,
    help="Half-width of the square map window around the target (argoverse-api's Manhattan range), the same "
    "for every sample. Default: per sample max(50, observed speed x horizon + 20) m, with the format's "
    "horizon (Argoverse 1 3 s, Argoverse 2 6 s, Waymo 8 s); the manifest records the rule.",
)
@click.option(
    "--shard-rows",
    type=bounded("shard_rows"),
    default=DEFAULT_SHARD_ROWS,
    show_default=True,
    help="At most this many samples per output shard (rows are streamed into it; one Waymo file may feed "
    "several shards, assuming at most 8 tracks_to_predict per scenario).",
)
@click.option(
    "--shard-size",
    type=bounded("shard_size"),
    default=None,
    help="Scenarios per output shard, overriding --shard-rows (default: --shard-rows for Argoverse, "
    "--shard-rows / 8 for Waymo).",
)
@run_options
def preprocess(
    fmt: str,
    inputs: tuple[Path, ...],
    map_dir: Path | None,
    data_dir: Path,
    window_m: float | None,
    shard_rows: int,
    shard_size: int | None,
    options: RunOptions,
) -> None:
    """Read raw scenarios, normalise them and write VectorNet vectors to DATA/vectors/.

    \b
    Example:
      dtnt preprocess --format argoverse1 --input train/ --map-dir map_files/ --data work/ --workers 2
    """
    config = PreprocessConfig(
        format=fmt,
        inputs=tuple(os.path.abspath(p) for p in inputs),  # absolute, symlinks kept as given
        map_dir=os.path.abspath(map_dir) if map_dir else None,
        window_half_width_m=window_m,
        shard_size=shard_size,
        shard_rows=shard_rows,
    )
    with stage_errors():
        result = run_preprocess(config, data_dir, options)
    report(result, options.max_error_rate)
