"""`dtnt synth`."""

from __future__ import annotations

from pathlib import Path

import click

from dtnt_pipeline.cli.common import stage_errors
from dtnt_pipeline.cli.params import bounded
from dtnt_pipeline.synth.naming import FORMATS


@click.command()
@click.option("--format", "fmt", type=click.Choice(FORMATS), required=True, help="Raw format to write.")
@click.option("--scenarios", type=bounded("num_scenarios"), required=True, help="Number of scenarios N.")
@click.option(
    "--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path), help="Output directory DIR."
)
@click.option("--seed", type=bounded("seed"), default=0, show_default=True, help="Seed of the whole set.")
@click.option(
    "--futures",
    type=bounded("num_futures"),
    default=256,
    show_default=True,
    help="Truth draws of the target's future per scenario (DIR/truth.parquet future_endpoints).",
)
@click.option(
    "--scenarios-per-file",
    type=bounded("chunk_size"),
    default=500,
    show_default=True,
    help="Waymo: scenarios per TFRecord file (the real files hold about 500).",
)
@click.option(
    "--max-targets",
    type=bounded("max_targets"),
    default=8,
    show_default=True,
    help="Waymo: tracks_to_predict per scenario, at most (the target, then other vehicles tracked at every step).",
)
@click.option("--workers", type=bounded("workers"), default=1, show_default=True, help="Worker processes.")
@click.option("--stats", "show_stats", is_flag=True, help="Print statistics and write DIR/stats.json.")
@click.option("--overwrite", is_flag=True, help="Replace a previous dtnt synth output in DIR.")
@click.option(
    "--map-dir",
    type=click.Path(file_okay=False, exists=True, path_type=Path),
    default=None,
    help="argoverse1: simulate on the real city maps pruned_argoverse_*_vector_map.xml here (none are written; "
    "preprocess with --map-dir MAPS).",
)
@click.option(
    "--map-file",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    default=None,
    help="argoverse2: simulate on this real map archive log_map_archive_*.json (each scenario gets its window).",
)
def synth(
    fmt: str,
    scenarios: int,
    out_dir: Path,
    seed: int,
    futures: int,
    scenarios_per_file: int,
    max_targets: int,
    workers: int,
    show_stats: bool,
    overwrite: bool,
    map_dir: Path | None,
    map_file: Path | None,
) -> None:
    """Generate synthetic driving scenarios with a known future distribution, in a real raw format.

    Road networks (straight roads, curves, T-junctions, 4-way intersections with turn pockets, merges,
    roundabouts) are lane graphs; vehicles follow routes drawn from stated branch probabilities with a
    stochastic speed process, lateral jitter, sensor noise and car following. The target's future is drawn
    FUTURES times given its observed past; one draw is written as the ground truth and all endpoints go to
    DIR/truth.parquet (scenario_id as `dtnt preprocess` reports it). The same --seed gives byte-identical
    files for any --workers.

    \b
    Layout of DIR:
      argoverse1  data/<id>.csv, map_files/pruned_argoverse_SYN<c>_<90000+c>_vector_map.xml
      argoverse2  <scenario_id>/scenario_<id>.parquet + log_map_archive_<id>.json
      waymo       synthetic.tfrecord-<k>-of-<n> (--scenarios-per-file each, up to --max-targets targets)
      all         truth.parquet, synth.json, stats.json (--stats)

    \b
    Example:
      dtnt synth --format argoverse1 --scenarios 1000 --out synth_av1/ --seed 0 --workers 2 --stats
      dtnt preprocess --format argoverse1 --input synth_av1/data --map-dir synth_av1/map_files --data work/
      dtnt synth --format argoverse1 --map-dir MAPS --scenarios 1000 --out real_av1/  # real city maps
      dtnt synth --format argoverse2 --map-file log_map_archive_X.json --scenarios 100 --out real_av2/
    """
    from dtnt_pipeline.synth.run import SynthConfig, format_stats, run_synth

    config = SynthConfig(
        format=fmt,
        num_scenarios=scenarios,
        out_dir=str(out_dir),
        seed=seed,
        num_futures=futures,
        workers=workers,
        stats=show_stats,
        overwrite=overwrite,
        map_dir=str(map_dir) if map_dir is not None else "",
        map_file=str(map_file) if map_file is not None else "",
        **({"chunk_size": scenarios_per_file, "max_targets": max_targets} if fmt == "waymo" else {}),
    )
    with stage_errors():
        summary = run_synth(config)
    if show_stats:
        click.echo(format_stats(summary.stats))
        click.echo(f"statistics: {summary.out_dir / 'stats.json'}")
    share = summary.stats["multimodal_endpoints"]["share"]
    click.echo(
        f"{summary.out_dir}: {summary.num_scenarios} {fmt} scenarios in {len(summary.files)} files "
        f"({share:.0%} of targets multimodal: >= 2 likely endpoints > 25 degrees apart) in {summary.elapsed_s:.1f} s"
    )
