"""`dtnt train-setpred`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from dtnt_pipeline.cli.common import plural, stage_errors
from dtnt_pipeline.cli.params import bounded
from dtnt_pipeline.cli.train_stage1 import write_loss_curves
from dtnt_pipeline.model import CONFIDENCES, DECODERS
from dtnt_pipeline.optimize.settings import DEFAULT_OBJECTIVE, Objective
from dtnt_pipeline.runtime.device_option import DEVICE, DEVICE_HELP, PRECISIONS
from dtnt_pipeline.train import DEFAULT_PERTURBATIONS, LABEL_SEARCHES, LABEL_SOURCES

_DIR = click.Path(file_okay=False, path_type=Path)


def describe(record: dict[str, Any]) -> str:
    """One line per epoch: train losses and label search time; validation expected MR / minFDE."""
    t = record["train"]
    text = (
        f"epoch {record['epoch']}: loss {t['loss']:.3f} (set {t['set']:.3f}, head {t['head']:.3f}), "
        f"best-head E[cost] {t['best_head_cost']:.3f}, labels {t['label_ms_per_sample']:.1f} ms/sample, "
        f"{t['samples_per_s']:.0f} samples/s"
    )
    if "val" in record:
        v = record["val"]
        text += f"; val E[MR] {v['expected_MR']:.1%}, E[minFDE] {v['expected_minFDE']:.2f} m"
        if "offline_expected_MR" in v:
            text += f" (offline optimum {v['offline_expected_MR']:.1%}, {v['offline_expected_minFDE']:.2f} m)"
    return text


@click.command("train-setpred")
@click.option("--data", "data_dir", required=True, type=_DIR, help="Work directory with heatmaps/ (+ pseudo_labels/).")
@click.option(
    "--checkpoint",
    "stage1",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="The stage-1 model.pt that made the heatmaps (embedded in the output).",
)
@click.option("--out", "run_dir", required=True, type=_DIR, help="Run directory (model.pt, checkpoints/, metrics).")
@click.option("--val-data", "val_dir", type=_DIR, default=None, help="Work directory with heatmaps/ to validate on.")
@click.option("--epochs", type=bounded("epochs"), default=6, show_default=True,
              help='Training epochs in total (a resumed run trains the missing ones).')  # fmt: skip
@click.option(
    "--label-source",
    type=click.Choice(LABEL_SOURCES),
    default="neighbourhood",
    show_default=True,
    help="neighbourhood: L random perturbations of the best head's set (the paper); offline: pseudo_labels/; "
    "best: per sample the better of the two.",
)
@click.option(
    "--label-search",
    type=click.Choice(LABEL_SEARCHES),
    default="chain",
    show_default=True,
    help="The neighbourhood label: chain, Algorithm 1's steps from the head's set; independent, L independent "
    "perturbations of the head's set (the authors' code).",
)
@click.option("--label-step-m", type=bounded("label_step_m"), default=1.0, show_default=True,
              help="Perturbation step of the label search, metres (a coordinate moves by U(-step, step)).")  # fmt: skip
@click.option("--label-step-decay", type=bounded("label_step_decay"), default=1.0, show_default=True,
              help="Factor on the label search's step after every epoch (the authors' code: 0.9).")  # fmt: skip
@click.option("--set-loss-weight", type=bounded("set_loss_weight"), default=1.0, show_default=True,
              help="Weight of L_set (summed L1 metres of K goals) against L_head (the authors': 1/K).")  # fmt: skip
@click.option(
    "--confidence",
    type=click.Choice(CONFIDENCES),
    default="logit",
    show_default=True,
    help="logit: each head's decoder gives its confidence (the paper); coverage: plus a learned multiple of the "
    "heatmap mass the head's own set covers (no search).",
)
@click.option("--head-temperature", type=bounded("head_temperature"), default=0.0, show_default=True,
              help="0: L_head's target is the best head (the paper); > 0: softmax(-cost / T), all heads.")  # fmt: skip
@click.option("--heads", type=bounded("heads"), default=12, show_default=True,
              help='Prediction heads (each proposes a goal set with a confidence).')  # fmt: skip
@click.option("--k", type=bounded("k"), default=6, show_default=True, help="Goals per set.")
@click.option(
    "--decoder",
    type=click.Choice(DECODERS),
    default="regress",
    show_default=True,
    help="regress: each head regresses K coordinates (the paper); candidates: each goal chooses a heatmap goal "
    "and an offset from it.",
)
@click.option(
    "--mr-weight",
    type=bounded("mr_weight"),
    default=DEFAULT_OBJECTIVE.mr_weight,
    show_default=True,
    help="Objective: mr_weight * E[miss] + (1 - mr_weight) * E[minFDE].",
)
@click.option("--perturbations", type=bounded("num_perturbations"), default=DEFAULT_PERTURBATIONS, show_default=True,
              help="L.")  # fmt: skip
@click.option("--hidden", type=bounded("hidden"), default=128, show_default=True,
              help='Hidden width of the set predictor.')  # fmt: skip
@click.option("--max-goals", type=bounded("max_goals"), default=512, show_default=True,
              help="The most probable heatmap goals the encoder sees.")  # fmt: skip
@click.option("--coord-scale-m", type=bounded("coord_scale_m"), default=10.0, show_default=True,
              help="Metres per unit of the encoder's and the regressed offsets (the authors': 1).")  # fmt: skip
@click.option("--log-prob-scale", type=bounded("log_prob_scale"), default=10.0, show_default=True,
              help="Divisor of the encoder's log-probabilities (the authors': 1).")  # fmt: skip
@click.option("--batch-size", type=bounded("batch_size"), default=64, show_default=True,
              help='Samples per optimisation step.')  # fmt: skip
@click.option("--lr", type=bounded("lr"), default=1e-3, show_default=True,
              help='Initial Adam learning rate.')  # fmt: skip
@click.option("--lr-decay", type=bounded("lr_decay"), default=0.3, show_default=True,
              help="Learning-rate factor applied after every --lr-step epochs.")  # fmt: skip
@click.option("--lr-step", type=bounded("lr_step"), default=1, show_default=True,
              help="Epochs between learning-rate decays (the paper: 1; the authors' code: 2 passes).")  # fmt: skip
@click.option(
    "--seed", type=bounded("seed"), default=0, show_default=True, help="Seed of initialisation and shuffling."
)
@click.option("--device", type=DEVICE, default="auto", show_default=True, help=DEVICE_HELP)
@click.option("--precision", type=click.Choice(PRECISIONS), default="fp32", show_default=True,
              help="Forward passes in fp32, or mixed bf16 / fp16 (opt-in; see docs/scaling.md).")  # fmt: skip
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last epoch checkpoint.")
@click.option("--overwrite", is_flag=True, help="Replace an existing run in --out.")
def train_setpred_command(
    data_dir: Path, stage1: Path, run_dir: Path, val_dir: Path | None, epochs: int, label_source: str,
    label_search: str, label_step_m: float, label_step_decay: float, set_loss_weight: float,
    confidence: str, head_temperature: float, heads: int,
    k: int, decoder: str, mr_weight: float, perturbations: int, hidden: int, max_goals: int, coord_scale_m: float,
    log_prob_scale: float, batch_size: int, lr: float, lr_decay: float, lr_step: int, seed: int, device: str,
    precision: str, resume: bool, overwrite: bool,
) -> None:  # fmt: skip
    """Train the goal set predictor (stage 2) on DATA/heatmaps; stage 1 stays frozen.

    \b
    Example:
      dtnt train-setpred --data work/train --val-data work/val --checkpoint runs/stage1/model.pt --out runs/setpred

    Under torchrun (e.g. torchrun --nproc-per-node 2 -m dtnt_pipeline train-setpred ...) the processes train one
    model data-parallel; --batch-size stays the global batch.
    """
    from dtnt_pipeline.model.setpred_net import SetPredictorConfig
    from dtnt_pipeline.runtime.distributed import from_environment
    from dtnt_pipeline.train.configs import SetpredTrainConfig
    from dtnt_pipeline.train.setpred_trainer import train_setpred

    config = SetpredTrainConfig(
        epochs=epochs, batch_size=batch_size, lr=lr, lr_decay=lr_decay, lr_step=lr_step, seed=seed, device=device,
        precision=precision, label_source=label_source, objective=Objective(mr_weight=mr_weight),
        num_perturbations=perturbations, set_loss_weight=set_loss_weight, label_search=label_search,
        label_step_m=label_step_m, label_step_decay=label_step_decay, head_temperature=head_temperature,
    )  # fmt: skip
    model_config = SetPredictorConfig(heads=heads, k=k, hidden=hidden, max_goals=max_goals, decoder=decoder,
                                      coord_scale_m=coord_scale_m, log_prob_scale=log_prob_scale,
                                      confidence=confidence)  # fmt: skip
    with stage_errors():
        dist = from_environment()
        result = train_setpred(data_dir, stage1, run_dir, config, model_config, val_dir=val_dir, resume=resume,
                               overwrite=overwrite, on_epoch=lambda r: click.echo(describe(r)), dist=dist)  # fmt: skip
    if not dist.is_main:
        return
    click.echo(
        f"{result.run_dir / 'model.pt'}: goal set predictor after {plural(config.epochs, 'epoch')} "
        f"({result.epochs_run} run now)"
    )
    write_loss_curves(result.run_dir)
