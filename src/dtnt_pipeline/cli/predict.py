"""`dtnt predict` and `dtnt ablation`."""

from __future__ import annotations

import json
from pathlib import Path

import click

from dtnt_pipeline.cli.common import check_error_rate, run_options, stage_errors
from dtnt_pipeline.cli.optimizer_options import budget_options
from dtnt_pipeline.cli.params import bounded, bounded_list
from dtnt_pipeline.model import HEAD_CHOICES
from dtnt_pipeline.optimize.settings import DEFAULT_OBJECTIVE, DEFAULT_SEED, Budget, Objective
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runtime.device_option import DEVICE, DEVICE_HELP, PRECISIONS

_DIR = click.Path(exists=True, file_okay=False, path_type=Path)
_FILE = click.Path(dir_okay=False, path_type=Path)


@click.command()
@click.option("--data", "data_dir", required=True, type=_DIR, help="Work directory with vectors/ and goals/.")
@click.option("--checkpoint", required=True, type=_FILE,
              help="train-setpred's model.pt (or a stage-1 model.pt for --selector optimize|nms).")  # fmt: skip
@click.option("--out", "out_path", required=True, type=_FILE, help="predictions.parquet to write.")
@click.option("--selector", type=click.Choice(["setpred", "optimize", "nms"]), default="setpred", show_default=True,
              help="setpred: the trained goal-set predictor (the paper's online design with --head-choice "
              "confidence); optimize: the offline optimiser on stage-1 heatmaps; nms: greedy non-maximum "
              "suppression of the heatmap.")  # fmt: skip
@click.option("--k", type=bounded("k"), default=None, help="Goals per sample [default: the model's, or 6].")
@budget_options("optimize: ")
@click.option("--mr-weight", type=bounded("mr_weight"), default=DEFAULT_OBJECTIVE.mr_weight, show_default=True,
              help="optimize: objective mr_weight * E[miss] + (1 - mr_weight) * E[minFDE].")  # fmt: skip
@click.option("--nms-threshold-m", type=bounded("nms_threshold_m"), default=2.0, show_default=True,
              help='nms: goals closer than this to a chosen one are suppressed (metres).')  # fmt: skip
@click.option("--head-choice", type=click.Choice(HEAD_CHOICES), default="confidence", show_default=True,
              help="setpred: the most confident head (the paper's design, no search), the one missing least "
              "heatmap mass, or that head's set as the start of the optimiser's local search (optimize/seeded.py, "
              "a 20,000-evaluation cap): `refined` meets the 1.1x target by the optimiser's work, not the set "
              "predictor's (docs/benchmarks.md).")  # fmt: skip
@click.option("--endpoint", type=click.Choice(["goal", "raw"]), default="goal", show_default=True,
              help="Each trajectory's last point: its goal (as the authors' decoder does) or the completion "
              "head's own (recorded in the file's metadata).")  # fmt: skip
@click.option("--batch-size", type=bounded("batch_size"), default=64, show_default=True,
              help='Samples per model forward pass.')  # fmt: skip
@click.option(
    "--seed",
    type=bounded("seed"),
    default=DEFAULT_SEED,
    show_default=True,
    help="optimize: per-sample seeds derive from it.",
)
@click.option("--device", type=DEVICE, default="auto", show_default=True, help=DEVICE_HELP)
@click.option("--precision", type=click.Choice(PRECISIONS), default="fp32", show_default=True,
              help="Stage 1 and the set predictor in fp32, or mixed bf16 / fp16 (opt-in).")  # fmt: skip
@run_options
def predict(
    data_dir: Path, checkpoint: Path, out_path: Path, selector: str, k: int | None, time_ms: float | None,
    max_evals: int | None, mr_weight: float, nms_threshold_m: float, head_choice: str, endpoint: str,
    batch_size: int, seed: int, device: str, precision: str, options: RunOptions,
) -> None:  # fmt: skip
    """Predict K trajectories per sample (world frame) with their probabilities: stage 1 -> goal set -> completion.

    One shard per vectors shard goes to OUT.shards/ (manifest, error log: a run resumes from it, --overwrite
    replaces it), then OUT is written from them; on a GPU every shard runs in one process.

    \b
    Example:
      dtnt predict --data work/val --checkpoint runs/setpred/model.pt --out predictions.parquet --workers 2
    """
    from dtnt_pipeline.predict.run import PredictConfig, checkpoint_k
    from dtnt_pipeline.predict.run import predict as run_predict
    from dtnt_pipeline.predict.selectors import Selector
    from dtnt_pipeline.runtime.device import resolve_device

    with stage_errors():
        resolve_device(device)  # a clear error before any work when CUDA is asked for but absent
        k = checkpoint_k(checkpoint) if k is None else k
        budget = Budget.from_options(time_ms, max_evals, seed) if selector == "optimize" else None
        choice = Selector(selector, Objective(k=k, mr_weight=mr_weight), budget, nms_threshold_m=nms_threshold_m,
                          head_choice=head_choice)  # fmt: skip
        config = PredictConfig(choice, batch_size, device, precision=precision, endpoint=endpoint)
        result = run_predict(data_dir, checkpoint, out_path, config, options)
    if not result.complete:
        click.echo(f"job {result.stage.manifest_path}: {result.rows} predictions written to {result.stage.out_dir}; "
                   f"when every job has finished, run the same command without --shard-index / --num-shards to "
                   f"write {out_path} (it reuses every shard)")  # fmt: skip
        return
    click.echo(
        f"{out_path}: {result.rows} predictions ({choice.label}) for {result.samples} samples, "
        f"{result.skipped} without goal candidates, {result.ms_per_sample:.1f} ms/sample, "
        + ("trajectories end at their goals" if endpoint == "goal" else "raw completion endpoints")
    )
    check_error_rate(result.stage, options.max_error_rate)


@click.command()
@click.option("--data", "data_dir", required=True, type=_DIR, help="Work directory with vectors/ and goals/.")
@click.option("--checkpoint", required=True, type=_FILE, help="train-setpred's model.pt (or a stage-1 model.pt).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Directory for ablation.md, ablation.json and predictions/.")  # fmt: skip
@click.option("--truth", type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="truth.parquet from `dtnt synth`: expected MR / minFDE over the true distribution.")  # fmt: skip
@budget_options("Optimiser ")
@click.option("--nms-thresholds-m", type=bounded_list("nms_thresholds_m"), default="1.0,1.5,2.0,2.5,3.0,3.5,4.0",
              show_default=True, help="Comma-separated NMS thresholds of the sweep (metres).")  # fmt: skip
@click.option("--batch-size", type=bounded("batch_size"), default=64, show_default=True,
              help='Samples per model forward pass.')  # fmt: skip
@click.option("--seed", type=bounded("seed"), default=DEFAULT_SEED, show_default=True,
              help='Seed of the optimiser (each sample derives its own).')  # fmt: skip
@click.option("--device", type=DEVICE, default="auto", show_default=True, help=DEVICE_HELP)
@click.option("--allow-missing", is_flag=True,
              help="Run although preprocess skipped targets (exit 1 otherwise, before any work); MR_all_samples "
              "counts each as a miss.")  # fmt: skip
def ablation(
    data_dir: Path, checkpoint: Path, out_dir: Path, truth: Path | None, time_ms: float | None,
    max_evals: int | None, nms_thresholds_m: tuple[float, ...], batch_size: int, seed: int, device: str,
    allow_missing: bool,
) -> None:  # fmt: skip
    """Goal selection compared on the same heatmaps (the paper's Table 5): NMS sweep, optimisation, set predictor.

    \b
    Example:
      dtnt ablation --data work/val --checkpoint runs/setpred/model.pt --out reports/ablation --truth truth.parquet
    """
    from dtnt_pipeline.evaluation.ablation import AblationConfig, run_ablation

    with stage_errors():
        config = AblationConfig(nms_thresholds_m=nms_thresholds_m, budget=Budget.from_options(time_ms, max_evals, seed),
                                batch_size=batch_size, device=device)  # fmt: skip
        payload = run_ablation(data_dir, checkpoint, out_dir, config, truth, allow_missing=allow_missing)
    click.echo((out_dir / "ablation.md").read_text())
    click.echo(json.dumps({"rows": len(payload["rows"]), "out": str(out_dir)}))
