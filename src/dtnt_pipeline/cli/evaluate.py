"""`dtnt evaluate`."""

from __future__ import annotations

import json
from pathlib import Path

import click

from dtnt_pipeline.cli.common import stage_errors
from dtnt_pipeline.cli.params import bounded
from dtnt_pipeline.io.atomic import write_json_atomic
from dtnt_pipeline.workdir import WorkDir, check_output_path


@click.command()
@click.option(
    "--data",
    "data_dir",
    required=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Work directory holding vectors/ (the ground truth).",
)
@click.option("--predictions", required=True, type=click.Path(path_type=Path), help="predictions.parquet.")
@click.option(
    "--truth",
    type=click.Path(path_type=Path),  # checked by read_truth_table: one line, exit 1
    default=None,
    help="truth.parquet from `dtnt synth`: adds expected MR / minFDE over the true future distribution.",
)
@click.option(
    "--out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write the report here as JSON (it is always printed).",
)
@click.option("--miss-threshold-m", type=bounded("miss_threshold_m"), default=2.0, show_default=True,
              help="A sample misses when its minFDE exceeds this (metres; Argoverse: 2.0).")  # fmt: skip
@click.option(
    "--allow-missing",
    is_flag=True,
    help="Evaluate although some samples with a future lack a prediction (exit 1 otherwise); MR_all_samples "
    "counts each as a miss.",
)
@click.option(
    "--map-dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="Argoverse 1: the map files holding <CITY>_<id>_driveable_area_mat_2019_05_28.npy (DAC); default: the "
    "--map-dir preprocess used.",
)
@click.option(
    "--plots",
    "plots_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Write figures here: FDE histograms, best/worst samples, MR against the optimiser's budget.",
)
@click.option(
    "--also",
    "also",
    multiple=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="More predictions files (other selectors) to add to the FDE histogram of --plots.",
)
def evaluate(data_dir: Path, predictions: Path, truth: Path | None, out: Path | None, miss_threshold_m: float,
             allow_missing: bool, map_dir: Path | None, plots_dir: Path | None,
             also: tuple[Path, ...]) -> None:  # fmt: skip
    """minADE, minFDE, MR and brier-minFDE for K=6 and K=1 (Argoverse conventions); for Waymo data the
    Waymo Open Motion metrics (minADE, minFDE, MR, mAP, soft mAP per object type at 3, 5 and 8 s); for
    Argoverse 1 also p-minADE, p-minFDE, p-MR, brier-minADE and DAC (DAC needs the driveable-area rasters).

    Exits 1 when a sample of --data with a future has no prediction, unless --allow-missing (then
    MR_all_samples counts each such sample as a miss, beside MR over the predicted samples).

    \b
    Example:
      dtnt evaluate --data work/ --predictions predictions.parquet --truth synth/truth.parquet --out metrics.json
      dtnt evaluate --data work/ --predictions setpred.parquet --also nms.parquet --plots figures/
    """
    from dtnt_pipeline.evaluation.evaluate import evaluate as run_evaluate

    with stage_errors():
        for path, option in ((out, "--out"), (plots_dir, "--plots")):
            if path is not None:
                check_output_path(path, option)
        report = run_evaluate(
            WorkDir(data_dir).vectors,
            predictions,
            truth,
            miss_threshold_m=miss_threshold_m,
            allow_missing=allow_missing,
            map_dir=map_dir,
        )
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
            write_json_atomic(out, report)
    click.echo(json.dumps(report, indent=2, sort_keys=True))  # Argoverse 1 without rasters: "DAC_note" says why
    if plots_dir is not None:
        from dtnt_pipeline.viz.report import write_report_plots

        with stage_errors():
            for path in write_report_plots(data_dir, [predictions, *also], plots_dir):
                click.echo(f"wrote {path}", err=True)
