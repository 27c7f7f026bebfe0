"""The stage-1 training loop behind `dtnt train-stage1`: epochs, step LR decay, checkpoints, resume."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dtnt_pipeline import __version__
from dtnt_pipeline.config import config_dict
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals import schema as gs
from dtnt_pipeline.model.batch import Stage1Batch
from dtnt_pipeline.model.loss import stage1_loss
from dtnt_pipeline.model.stage1 import Stage1Config, Stage1Model
from dtnt_pipeline.train.checkpoint import MODEL_FILE, load_checkpoint, save_checkpoint
from dtnt_pipeline.train.data import DatasetInfo, Stage1Stream, make_loader, open_dataset, ordered_batches
from dtnt_pipeline.train.loop import (
    RESUMABLE_SETTINGS,
    LoopState,
    new_state,
    prepare_run_dir,
    progress_bar,
    resolve_device,
    restore,
    run_epochs,
)
from dtnt_pipeline.train.validate import evaluate
from dtnt_pipeline.vectors import schema as vs


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (paper: batch 64, 16 epochs, lr 1e-3 decayed x0.3 every 5 epochs)."""

    epochs: int = 16
    batch_size: int = 64
    lr: float = 1e-3
    lr_decay: float = 0.3
    lr_step: int = 5
    seed: int = 0
    device: str = "auto"
    loader_workers: int = 0
    shuffle_buffer: int = 1024


@dataclass(frozen=True)
class TrainResult:
    """A finished run: its directory, the epochs run by this call and the last epoch's metrics record."""

    run_dir: Path
    epochs_run: int
    last_record: dict[str, Any]


def _new_state(model_config: Stage1Config, config: TrainConfig, device: torch.device) -> LoopState[Stage1Model]:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = Stage1Model(model_config).to(device)
    return new_state(model, config.lr, config.lr_step, config.lr_decay)


def _meta(
    model_config: Stage1Config, config: TrainConfig, info: DatasetInfo, val: DatasetInfo | None
) -> dict[str, Any]:
    return {
        "model_config": config_dict(model_config),
        "train_config": config_dict(config),
        "schema_versions": {"vectors": vs.SCHEMA_VERSION, "goals": gs.SCHEMA_VERSION},
        "data_hashes": info.hashes,
        "val_data_hashes": val.hashes if val else None,
        "data_dir": str(info.data_dir),
        "code_version": __version__,
    }


def train_epoch(
    state: LoopState[Stage1Model], batches: Iterable[Stage1Batch], device: torch.device, bar: Any
) -> dict[str, Any]:
    """One pass over `batches`: Adam steps on L_lane + L_goal + L_completion; returns the mean loss parts."""
    state.model.train()
    sums: dict[str, float] = {}
    samples, start = 0, time.perf_counter()
    for batch in batches:
        batch = batch.to(device)
        parts = stage1_loss(state.model(batch), batch)
        state.optimizer.zero_grad(set_to_none=True)
        parts.total.backward()
        state.optimizer.step()
        values = parts.as_floats()
        for key, value in values.items():
            sums[key] = sums.get(key, 0.0) + value * batch.num_samples
        samples += batch.num_samples
        bar.update(batch.num_samples)
        bar.set_postfix(loss=f"{values['loss']:.3f}", refresh=False)
    elapsed = time.perf_counter() - start
    means = {k: v / max(samples, 1) for k, v in sums.items()}
    return {**means, "samples": samples, "samples_per_s": samples / elapsed if elapsed > 0 else 0.0}


def train_stage1(
    data_dir: Path,
    run_dir: Path,
    config: TrainConfig | None = None,
    model_config: Stage1Config | None = None,
    *,
    val_dir: Path | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool | None = None,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
) -> TrainResult:
    """Train stage 1 on DATA (vectors + goals) into RUN_DIR; resume from its last checkpoint with `resume`.

    model_config.future_steps is replaced by the data's future length. Raises StageError on unusable data
    or a run directory that does not match.
    """
    config = config or TrainConfig()
    model_config = model_config or Stage1Config()
    run_dir = Path(run_dir)
    info = open_dataset(data_dir)
    val = open_dataset(val_dir) if val_dir is not None else None
    if info.future_steps == 0:
        raise StageError(f"{data_dir} has no future trajectories to train on (a test split?)")
    if val is not None and val.future_steps not in (0, info.future_steps):
        raise StageError(f"--val-data has {val.future_steps}-step futures, the training data {info.future_steps}")
    model_config = dataclasses.replace(model_config, future_steps=info.future_steps)
    device = resolve_device(config.device)
    prepare_run_dir(run_dir, resume, overwrite)
    meta = _meta(model_config, config, info, val)
    state = _new_state(model_config, config, device)
    if resume:
        restore(state, run_dir, meta, load_checkpoint, device, RESUMABLE_SETTINGS)
    stream = Stage1Stream(
        info.pairs,
        config.batch_size,
        info.future_steps,
        model_config.layout,
        seed=config.seed,
        buffer_rows=config.shuffle_buffer,
    )
    start_epoch = state.epoch
    record = run_epochs(
        state,
        run_dir,
        meta,
        config.epochs,
        lambda epoch: _run_epoch(state, stream, epoch, config, device, val, progress, info.num_rows),
        on_epoch,
    )
    save_checkpoint(run_dir / MODEL_FILE, {**meta, "state_dict": state.model.state_dict(), "epoch": state.epoch})
    return TrainResult(run_dir, max(0, config.epochs - start_epoch), record)


def _run_epoch(
    state: LoopState[Stage1Model],
    stream: Stage1Stream,
    epoch: int,
    config: TrainConfig,
    device: torch.device,
    val: DatasetInfo | None,
    progress: bool | None,
    total_rows: int,
) -> dict[str, Any]:
    stream.set_epoch(epoch)
    with progress_bar(total_rows, epoch + 1, config.epochs, progress) as bar:
        train = train_epoch(state, make_loader(stream, config.loader_workers), device, bar)
    record: dict[str, Any] = {"train": train}
    if val is not None:
        batches = ordered_batches(
            val,
            config.batch_size,
            state.model.config.layout,
            state.model.config.future_steps,
            config.loader_workers,
        )
        record["val"] = evaluate(state.model, batches, device)
    return record
