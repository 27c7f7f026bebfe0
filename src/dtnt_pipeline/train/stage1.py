"""The stage-1 training loop behind `dtnt train-stage1`: epochs, step LR decay, checkpoints, resume."""

from __future__ import annotations

import dataclasses
import sys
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
from dtnt_pipeline.train.checkpoint import (
    CHECKPOINT_DIR,
    MODEL_FILE,
    checkpoint_path,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from dtnt_pipeline.train.data import DatasetInfo, Stage1Stream, make_loader, open_dataset, ordered_batches
from dtnt_pipeline.train.metrics import METRICS_FILE, MetricsLog
from dtnt_pipeline.train.validate import evaluate
from dtnt_pipeline.vectors import schema as vs

# Settings that may change when a run is resumed: they do not change the weights.
_RESUMABLE = ("epochs", "device", "loader_workers")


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


@dataclass
class _State:
    model: Stage1Model
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.StepLR
    epoch: int = 0


def resolve_device(name: str) -> torch.device:
    """`auto` -> cuda when available, else cpu; otherwise the named device (StageError if cuda is missing)."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise StageError("--device cuda was asked for but no CUDA device is available")
    return torch.device(name)


def _new_state(model_config: Stage1Config, config: TrainConfig, device: torch.device) -> _State:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = Stage1Model(model_config).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=config.lr_step, gamma=config.lr_decay)
    return _State(model, optimizer, scheduler)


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


def _prepare_run_dir(run_dir: Path, resume: bool, overwrite: bool) -> None:
    existing = [run_dir / MODEL_FILE, run_dir / METRICS_FILE, run_dir / CHECKPOINT_DIR]
    if resume or not any(p.exists() for p in existing):
        run_dir.mkdir(parents=True, exist_ok=True)
        return
    if not overwrite:
        raise StageError(
            f"{run_dir} already holds a training run: pass --resume to continue it, "
            "--overwrite to start again, or choose another --out"
        )
    for path in existing:
        if path.is_dir():
            for child in path.glob("*"):
                child.unlink()
            path.rmdir()
        elif path.exists():
            path.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)


def _restore(state: _State, run_dir: Path, meta: dict[str, Any], device: torch.device) -> None:
    path = latest_checkpoint(run_dir)
    if path is None:
        return
    saved = load_checkpoint(path, device)
    same = {k: v for k, v in saved["train_config"].items() if k not in _RESUMABLE}
    want = {k: v for k, v in meta["train_config"].items() if k not in _RESUMABLE}
    for name, a, b in [
        ("training settings", same, want),
        ("model settings", saved["model_config"], meta["model_config"]),
        ("training data", saved["data_hashes"], meta["data_hashes"]),
    ]:
        if a != b:
            raise StageError(f"cannot resume {run_dir}: its {name} differ ({a} vs {b})")
    state.model.load_state_dict(saved["state_dict"])
    state.optimizer.load_state_dict(saved["optimizer"])
    state.scheduler.load_state_dict(saved["scheduler"])
    state.epoch = int(saved["epoch"])


def _progress(total: int, epoch: int, epochs: int, enabled: bool | None) -> Any:
    from tqdm.auto import tqdm

    disable = (not sys.stderr.isatty()) if enabled is None else not enabled
    return tqdm(total=total, desc=f"epoch {epoch}/{epochs}", unit="sample", disable=disable, leave=False)


def train_epoch(state: _State, batches: Iterable[Stage1Batch], device: torch.device, bar: Any) -> dict[str, Any]:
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
    _prepare_run_dir(run_dir, resume, overwrite)
    meta = _meta(model_config, config, info, val)
    state = _new_state(model_config, config, device)
    if resume:
        _restore(state, run_dir, meta, device)
    log = MetricsLog(run_dir, keep_epochs=state.epoch)
    stream = Stage1Stream(
        info.pairs,
        config.batch_size,
        info.future_steps,
        model_config.layout,
        seed=config.seed,
        buffer_rows=config.shuffle_buffer,
    )
    start_epoch, record = state.epoch, (log.records[-1] if log.records else {})
    for epoch in range(start_epoch, config.epochs):
        record = _run_epoch(state, stream, epoch, config, device, val, progress, info.num_rows)
        save_checkpoint(
            checkpoint_path(run_dir, epoch + 1),
            {
                **meta,
                "state_dict": state.model.state_dict(),
                "optimizer": state.optimizer.state_dict(),
                "scheduler": state.scheduler.state_dict(),
                "epoch": epoch + 1,
            },
        )
        log.append(record)
        if on_epoch is not None:
            on_epoch(record)
    save_checkpoint(run_dir / MODEL_FILE, {**meta, "state_dict": state.model.state_dict(), "epoch": state.epoch})
    return TrainResult(run_dir, config.epochs - start_epoch, record)


def _run_epoch(
    state: _State,
    stream: Stage1Stream,
    epoch: int,
    config: TrainConfig,
    device: torch.device,
    val: DatasetInfo | None,
    progress: bool | None,
    total_rows: int,
) -> dict[str, Any]:
    stream.set_epoch(epoch)
    lr = state.optimizer.param_groups[0]["lr"]
    with _progress(total_rows, epoch + 1, config.epochs, progress) as bar:
        train = train_epoch(state, make_loader(stream, config.loader_workers), device, bar)
    state.scheduler.step()
    state.epoch = epoch + 1
    record: dict[str, Any] = {"epoch": epoch + 1, "lr": lr, "train": train}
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
