"""The epoch machinery shared by `dtnt train-stage1` and `dtnt train-setpred`.

A run directory holds model.pt, checkpoints/epoch-NNN.pt (atomic, after every epoch) and metrics.jsonl
(train/checkpoint.py, train/metrics_log.py). `run_epochs` runs the remaining epochs of a `LoopState` (fresh, or
restored from the last checkpoint by `restore`), saving a metrics record and then a checkpoint (which holds the
record too, so resume rebuilds a record a crash kept out of metrics.jsonl) after each one.
In a data-parallel run (runtime/distributed.py) `start_run` prepares and restores on rank 0 and shares the state;
only rank 0 writes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import torch

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.model.inference import checkpoint_problem
from dtnt_pipeline.runner.progress import progress_bar
from dtnt_pipeline.runtime.device import payload_to_cpu
from dtnt_pipeline.runtime.distributed import SINGLE, DistContext, barrier, broadcast, on_main, wrap
from dtnt_pipeline.train.checkpoint import (
    CHECKPOINT_DIR,
    MODEL_FILE,
    checkpoint_path,
    latest_checkpoint,
    save_checkpoint,
)
from dtnt_pipeline.train.metrics_log import METRICS_FILE, MetricsLog

# Payload sections compared on resume; a training-config key listed in `resumable` may differ.
RESUME_CHECKS = (("training settings", "train_config"), ("model settings", "model_config"),
                 ("training data", "data_hashes"))  # fmt: skip
# Settings that may change when a run is resumed. The batch order depends on the seed, the epoch and the
# number of loader workers, so the workers must stay; another device or precision changes only float rounding.
RESUMABLE_SETTINGS = ("epochs", "device", "precision")
METRICS_RECORD = "metrics_record"  # the epoch's metrics.jsonl record, kept in its checkpoint
LOG = logging.getLogger("dtnt.train")  # under the CLI's "dtnt" logger (runner/progress_log.configure_logging)


ModelT = TypeVar("ModelT", bound=torch.nn.Module)


@dataclass
class LoopState(Generic[ModelT]):
    """What a checkpoint restores: the model, Adam, its step schedule and the number of finished epochs.

    `replica` is the module training steps call (the model in DistributedDataParallel when several ranks
    train, else the model itself); evaluation and checkpoints use `model`.
    """

    model: ModelT
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.StepLR
    epoch: int = 0
    replica: torch.nn.Module | None = None

    @property
    def trainer(self) -> torch.nn.Module:
        """The module to run training forwards through."""
        return self.model if self.replica is None else self.replica

    def load(self, payload: dict[str, Any]) -> None:
        """Take the weights, Adam state, schedule and epoch of a `payload()` (or an epoch checkpoint)."""
        self.model.load_state_dict(payload["state_dict"])
        self.optimizer.load_state_dict(payload["optimizer"])
        self.scheduler.load_state_dict(payload["scheduler"])
        self.epoch = int(payload["epoch"])

    def payload(self) -> dict[str, Any]:
        """The resumable part of an epoch checkpoint."""
        return {
            "state_dict": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "epoch": self.epoch,
        }


def state_part(payload: dict[str, Any]) -> dict[str, Any]:
    """The `LoopState.payload()` keys of a checkpoint payload (what other ranks need to resume)."""
    return {k: payload[k] for k in ("state_dict", "optimizer", "scheduler", "epoch")}


def new_state(model: ModelT, lr: float, lr_step: int, lr_decay: float) -> LoopState[ModelT]:
    """Adam (fused kernel) at `lr`, multiplied by `lr_decay` every `lr_step` epochs."""
    optimizer = torch.optim.Adam(model.parameters(), lr=lr, fused=True)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=lr_step, gamma=lr_decay)
    return LoopState(model, optimizer, scheduler)


def prepare_run_dir(run_dir: Path, resume: bool, overwrite: bool) -> None:
    """Create RUN_DIR; StageError when it holds a run and neither `resume` nor `overwrite` is set."""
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


def restore(
    state: LoopState[Any],
    run_dir: Path,
    meta: dict[str, Any],
    read: Callable[[Path, torch.device], dict[str, Any]],
    device: torch.device,
    resumable: Sequence[str],
) -> dict[str, Any] | None:
    """Load the last epoch checkpoint of `run_dir` into `state` (nothing when there is none); returns its payload,
    read onto the CPU (load_state_dict moves it to the model's and Adam's device), or None.

    StageError when its settings or data (RESUME_CHECKS sections of `meta`) differ, except the training
    settings named in `resumable`. `device` is not used for reading: a payload on the CPU can be shared with other
    ranks, whose GPUs differ.
    """
    del device
    path = latest_checkpoint(run_dir)
    if path is None:
        return None
    try:
        saved = read(path, torch.device("cpu"))
    except Exception as exc:  # load_payload's ValueError says what is wrong; anything else by its type
        unreadable = exc.__cause__ is not None or not isinstance(exc, ValueError)  # torch could not load it
        what = (checkpoint_problem(path) if path.is_file() else "is not a file") if unreadable else f"({exc})"
        raise StageError(
            f"cannot resume {run_dir}: {path} {what}; delete it to resume from the epoch before, or pass "
            "--overwrite to start again"
        ) from exc
    for name, key in RESUME_CHECKS:
        a, b = saved.get(key), meta.get(key)
        if key == "train_config":
            a = {k: v for k, v in (a or {}).items() if k not in resumable}
            b = {k: v for k, v in (b or {}).items() if k not in resumable}
        if a != b:
            raise StageError(f"cannot resume {run_dir}: its {name} differ ({a} vs {b})")
    state.load(saved)
    return saved


def start_run(
    state: LoopState[Any],
    run_dir: Path,
    meta: dict[str, Any],
    read: Callable[[Path, torch.device], dict[str, Any]],
    device: torch.device,
    *,
    resume: bool,
    overwrite: bool,
    ctx: DistContext = SINGLE,
) -> None:
    """Prepare RUN_DIR and, with `resume`, restore its last checkpoint into `state` (rank 0 does both and every
    rank raises its StageError); after a restore every rank takes rank 0's state. Then wrap the model for data
    parallelism (a fresh model needs no broadcast: DistributedDataParallel starts every rank from rank 0's weights
    and a fresh Adam state is the same everywhere)."""

    def prepare_and_restore() -> dict[str, Any] | None:
        prepare_run_dir(run_dir, resume, overwrite)
        if not resume:
            return None
        saved = restore(state, run_dir, meta, read, device, RESUMABLE_SETTINGS)
        return None if saved is None else payload_to_cpu(state_part(saved))

    restored = on_main(ctx, prepare_and_restore)
    if ctx.enabled and resume:
        # a CPU payload: every rank unpickles it on the CPU and load_state_dict moves it to its own device
        payload = broadcast(ctx, restored if ctx.is_main else None)
        if payload is not None and not ctx.is_main:
            state.load(payload)
    replica = wrap(state.model, ctx, device)
    state.replica = None if replica is state.model else replica


def save_model(
    state: LoopState[Any], run_dir: Path, final_meta: Callable[[], dict[str, Any]], ctx: DistContext = SINGLE
) -> None:
    """RUN_DIR/model.pt: final_meta() + the weights and epoch, written by rank 0 (the only rank that builds the
    metadata); every rank waits until it is there."""
    if ctx.is_main:
        save_checkpoint(run_dir / MODEL_FILE,
                        {**final_meta(), "state_dict": state.model.state_dict(), "epoch": state.epoch})  # fmt: skip
    barrier(ctx)


def epoch_bar(total: int, epoch: int, epochs: int, enabled: bool | None) -> Any:
    """A bar over the samples of one epoch (shown on a terminal only when `enabled` is None)."""
    return progress_bar(total, f"epoch {epoch}/{epochs}", "sample", enabled, leave=False)


def run_epochs(
    state: LoopState[Any],
    run_dir: Path,
    meta: dict[str, Any],
    epochs: int,
    one_epoch: Callable[[int], dict[str, Any]],
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
    ctx: DistContext = SINGLE,
) -> dict[str, Any]:
    """Run epochs state.epoch .. epochs - 1 (`one_epoch(epoch)` trains one and returns its record, reduced over
    the ranks, without stepping the scheduler); after each: scheduler step and, on rank 0, checkpoint
    {meta + state}, metrics record and `on_epoch(record)`.

    Returns the last record (the last logged one when nothing is left to run; {} on other ranks then).
    """
    log = MetricsLog(run_dir, keep_epochs=state.epoch) if ctx.is_main else None
    if log is not None:
        rebuild_records(log, run_dir, state.epoch)
    record = log.records[-1] if log is not None and log.records else {}
    for epoch in range(state.epoch, epochs):
        lr = state.optimizer.param_groups[0]["lr"]
        record = {"epoch": epoch + 1, "lr": lr, **one_epoch(epoch)}
        state.scheduler.step()
        state.epoch = epoch + 1
        if log is None:
            continue
        # the record first, and inside the checkpoint too: a crash after the checkpoint's rename never loses it
        # (a crash between the two leaves a record that resume drops with its epoch, which then runs again)
        log.append(record)
        save_checkpoint(checkpoint_path(run_dir, epoch + 1), {**meta, **state.payload(), METRICS_RECORD: record})
        if on_epoch is not None:
            on_epoch(record)
    return record


def rebuild_records(log: MetricsLog, run_dir: Path, epochs_done: int) -> list[int]:
    """Put back into `log` the records of finished epochs (1 .. epochs_done) that metrics.jsonl lacks, from their
    epoch checkpoints (each holds its record); returns the epochs rebuilt (a checkpoint without a record, as
    older runs wrote, is left out; a damaged one too, with a warning: resume does not need its weights)."""
    have = {int(r.get("epoch", 0)) for r in log.records}
    rebuilt = []
    for epoch in range(1, epochs_done + 1):
        path = checkpoint_path(run_dir, epoch)
        if epoch in have or not path.exists():
            continue
        try:
            saved = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises several error types for a damaged file; the weights are not needed
            LOG.warning("metrics.jsonl lacks epoch %d and %s is damaged (%s): its record cannot be rebuilt",
                        epoch, path, type(exc).__name__)  # fmt: skip
            continue
        record = saved.get(METRICS_RECORD) if isinstance(saved, dict) else None
        if isinstance(record, dict):
            log.records.append(record)
            rebuilt.append(epoch)
    if rebuilt:
        log.records.sort(key=lambda r: int(r.get("epoch", 0)))
        log.rewrite()
    return rebuilt
