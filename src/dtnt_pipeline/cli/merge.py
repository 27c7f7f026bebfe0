"""`dtnt merge-manifests`: finish a stage that ran as N independent jobs (--shard-index/--num-shards)."""

from __future__ import annotations

from pathlib import Path

import click

from dtnt_pipeline.cli.common import stage_errors
from dtnt_pipeline.cli.params import bounded
from dtnt_pipeline.runner.merge import merge_stage


@click.command("merge-manifests")
@click.option(
    "--stage-dir",
    required=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="The stage's output directory (e.g. DATA/vectors) that the jobs wrote into.",
)
@click.option(
    "--num-shards",
    type=bounded("num_shards"),
    default=None,
    help="Which split to merge, when job manifests of runs split differently are present.",
)
def merge_manifests(stage_dir: Path, num_shards: int | None) -> None:
    """Check the jobs of a stage split with --shard-index/--num-shards and write its complete manifest.

    Refuses (exit 1) when a job is missing or unfinished, a planned shard is missing, a stray shard is present
    or the jobs ran with different configurations; otherwise writes STAGE_DIR/_manifest.json and _errors.jsonl,
    the same files one uninterrupted run writes. Safe to run again.

    \b
    Example, after `dtnt preprocess ... --shard-index I --num-shards 8` for I = 0..7:
      dtnt merge-manifests --stage-dir work/vectors
    """
    with stage_errors():
        result = merge_stage(stage_dir, num_shards)
    warnings = f", {result.num_warnings} warnings" if result.num_warnings else ""
    click.echo(
        f"{result.manifest_path}: complete, {result.num_rows} rows from {result.num_inputs} inputs in "
        f"{result.num_shards} shards, {result.num_skipped} skipped{warnings}"
    )
