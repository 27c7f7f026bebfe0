"""`dtnt train-stage1`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from dtnt_pipeline.cli.common import plural, stage_errors
from dtnt_pipeline.cli.params import bounded
from dtnt_pipeline.runtime.device_option import DEVICE, DEVICE_HELP, PRECISIONS

_DIR = click.Path(file_okay=False, path_type=Path)


def _describe(record: dict[str, Any]) -> str:
    t = record["train"]
    text = (
        f"epoch {record['epoch']}: loss {t['loss']:.3f} (lane {t['lane']:.3f}, goal {t['goal']:.3f}, "
        f"completion {t['completion']:.3f}), {t['samples_per_s']:.0f} samples/s"
    )
    if "val" in record:
        v = record["val"]
        text += (
            f"; val goal NLL {v['goal_nll']:.3f}, top-1 FDE {v['top1_fde_m']:.2f} m, "
            f"lane-filter recall {v['lane_filter_recall']:.1%}"
        )
    return text


@click.command("train-stage1")
@click.option("--data", "data_dir", required=True, type=_DIR, help="Work directory with vectors/ and goals/.")
@click.option("--out", "run_dir", required=True, type=_DIR, help="Run directory (model.pt, checkpoints/, metrics).")
@click.option("--val-data", "val_dir", type=_DIR, default=None, help="Work directory to validate on each epoch.")
@click.option("--epochs", type=bounded("epochs"), default=16, show_default=True,
              help='Training epochs in total (a resumed run trains the missing ones).')  # fmt: skip
@click.option("--batch-size", type=bounded("batch_size"), default=64, show_default=True,
              help='Samples per optimisation step.')  # fmt: skip
@click.option("--lr", type=bounded("lr"), default=1e-3, show_default=True,
              help='Initial Adam learning rate.')  # fmt: skip
@click.option(
    "--lr-decay",
    type=bounded("lr_decay"),
    default=0.3,
    show_default=True,
    help="Learning-rate factor applied every --lr-step epochs.",
)
@click.option("--lr-step", type=bounded("lr_step"), default=5, show_default=True,
              help='Epochs between learning-rate decays (x --lr-decay).')  # fmt: skip
@click.option("--hidden", type=bounded("hidden"), default=128, show_default=True, help="Hidden width (even).")
@click.option("--device", type=DEVICE, default="auto", show_default=True, help=DEVICE_HELP)
@click.option("--precision", type=click.Choice(PRECISIONS), default="fp32", show_default=True,
              help="Forward passes in fp32, or mixed bf16 / fp16 (opt-in; see docs/scaling.md).")  # fmt: skip
@click.option(
    "--seed", type=bounded("seed"), default=0, show_default=True, help="Seed of initialisation and shuffling."
)
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last epoch checkpoint.")
@click.option("--overwrite", is_flag=True, help="Replace an existing run in --out.")
@click.option(
    "--loader-workers",
    type=bounded("loader_workers"),
    default=0,
    show_default=True,
    help="Data-loading processes (0: load in the training process).",
)
def train_stage1_command(
    data_dir: Path,
    run_dir: Path,
    val_dir: Path | None,
    epochs: int,
    batch_size: int,
    lr: float,
    lr_decay: float,
    lr_step: int,
    hidden: int,
    device: str,
    seed: int,
    resume: bool,
    overwrite: bool,
    loader_workers: int,
    precision: str = "fp32",
) -> None:
    """Train the stage-1 model (encoder, lane scoring, dense goals, completion) on DATA/vectors + DATA/goals.

    \b
    Example:
      dtnt train-stage1 --data work/train --val-data work/val --out runs/stage1

    Under torchrun (e.g. torchrun --nproc-per-node 2 -m dtnt_pipeline train-stage1 ...) the processes train one
    model data-parallel (gloo on CPU, nccl on CUDA); --batch-size stays the global batch.
    """
    from dtnt_pipeline.model.stage1_net import Stage1Config
    from dtnt_pipeline.runtime.distributed import from_environment
    from dtnt_pipeline.train.configs import Stage1TrainConfig
    from dtnt_pipeline.train.stage1_trainer import train_stage1

    config = Stage1TrainConfig(
        epochs=epochs,
        batch_size=batch_size,
        lr=lr,
        lr_decay=lr_decay,
        lr_step=lr_step,
        seed=seed,
        device=device,
        loader_workers=loader_workers,
        precision=precision,
    )
    with stage_errors():
        if hidden % 2:
            raise click.BadParameter("must be even", param_hint="--hidden")
        dist = from_environment()
        result = train_stage1(
            data_dir,
            run_dir,
            config,
            Stage1Config(hidden=hidden),
            val_dir=val_dir,
            resume=resume,
            overwrite=overwrite,
            on_epoch=lambda r: click.echo(_describe(r)),
            dist=dist,
        )
    if not dist.is_main:
        return
    click.echo(
        f"{result.run_dir / 'model.pt'}: stage-1 model after {plural(config.epochs, 'epoch')} "
        f"({result.epochs_run} run now)"
    )
    write_loss_curves(result.run_dir)


def write_loss_curves(run_dir: Path) -> None:
    """RUN_DIR/loss_curves.png from RUN_DIR/metrics.jsonl (every numeric field against the epoch)."""
    from dtnt_pipeline.viz.figures import plot_loss_curves

    metrics = run_dir / "metrics.jsonl"
    if metrics.exists() and metrics.stat().st_size:
        plot_loss_curves(metrics, run_dir / "loss_curves.png")
        click.echo(f"wrote {run_dir / 'loss_curves.png'}")
