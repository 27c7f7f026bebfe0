"""The stage-1 training loop behind `dtnt train-stage1`: epochs, step LR decay, checkpoints, resume."""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dtnt_pipeline import __version__
from dtnt_pipeline.dataset import time_base
from dtnt_pipeline.dataset.pairs import DatasetInfo, Stage1Stream, make_loader, open_dataset, ordered_batches
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.hashing import config_dict
from dtnt_pipeline.model.batch import Stage1Batch
from dtnt_pipeline.model.loss import LOSS_PARTS, stage1_loss_terms
from dtnt_pipeline.model.precision import autocast, backward_step, grad_scaler, parse_precision
from dtnt_pipeline.model.stage1_net import Stage1Config, Stage1Model
from dtnt_pipeline.runner.lock import exclusive_if
from dtnt_pipeline.runtime.device import pin_batches, resolve_device
from dtnt_pipeline.runtime.distributed import (
    SINGLE,
    DistContext,
    global_sum,
    process_group,
    reduce_max,
)
from dtnt_pipeline.train.checkpoint import load_checkpoint
from dtnt_pipeline.train.configs import Stage1TrainConfig
from dtnt_pipeline.train.finite import FiniteGuard
from dtnt_pipeline.train.loop import LoopState, epoch_bar, new_state, run_epochs, save_model, start_run
from dtnt_pipeline.train.progress_line import LossLine
from dtnt_pipeline.train.validate import evaluate
from dtnt_pipeline.workdir import GOALS, VECTORS, check_output_path


@dataclass(frozen=True)
class TrainResult:
    """A finished run: its directory, the epochs run by this call and the last epoch's metrics record."""

    run_dir: Path
    epochs_run: int
    last_record: dict[str, Any]


def _new_state(model_config: Stage1Config, config: Stage1TrainConfig, device: torch.device) -> LoopState[Stage1Model]:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = Stage1Model(model_config).to(device)
    return new_state(model, config.lr, config.lr_step, config.lr_decay)


def _meta(
    model_config: Stage1Config, config: Stage1TrainConfig, info: DatasetInfo, val: DatasetInfo | None
) -> dict[str, Any]:
    return {
        "model_config": config_dict(model_config),
        "train_config": config_dict(config),
        "schema_versions": {VECTORS.name: VECTORS.schema_version, GOALS.name: GOALS.schema_version},
        "data_hashes": info.hashes,
        "val_data_hashes": val.hashes if val else None,
        "data_dir": str(info.data_dir),
        "code_version": __version__,
        time_base.KEY: info.time_base,
    }


def train_epoch(
    state: LoopState[Stage1Model],
    batches: Iterable[Stage1Batch],
    device: torch.device,
    bar: Any,
    ctx: DistContext = SINGLE,
    epoch: int = 0,
    precision: str = "fp32",
) -> dict[str, Any]:
    """One pass over `batches`: Adam steps on L_lane + L_goal + L_completion (forward in `precision`).

    Each part is a mean over the global batch's samples that carry its label (counts summed over the ranks of
    `ctx`). The sums stay on `device` and are read once at the end (the finite checks of train/finite.py are read
    every FLUSH_STEPS steps on a GPU; the bar's loss is read at most once a second, and only when the bar is shown).
    Returns the epoch's loss parts (sums over counts, all ranks), samples and samples/s. `epoch` only names the
    epoch in a non-finite error.
    """
    state.model.train()
    parts = len(LOSS_PARTS)
    totals = torch.zeros(2 * parts, dtype=torch.float64, device=device)
    scaler, line = grad_scaler(device, precision), LossLine(bar)
    samples, start, guard = 0, time.perf_counter(), FiniteGuard(device, epoch)
    for batch in batches:
        batch = batch.to(device, non_blocking=True)
        with autocast(device, precision):
            output = state.trainer(batch)
        part_sums, part_counts = stage1_loss_terms(output, batch)
        batch_means = part_sums / global_sum(ctx, part_counts).clamp_min(1)
        loss = batch_means.sum()
        backward_step(loss * ctx.world_size, state.optimizer, scaler,
                      functools.partial(guard, loss, state.model, batch.sample_ids))  # fmt: skip
        totals += torch.cat([part_sums.detach(), part_counts]).double()
        samples += batch.num_samples
        bar.update(batch.num_samples * ctx.world_size)
        line.update(batch_means.sum(), ctx.world_size)
    guard.flush()
    elapsed = reduce_max(ctx, time.perf_counter() - start)
    read: list[float] = global_sum(ctx, torch.cat([totals, totals.new_tensor([float(samples)])])).tolist()
    means = {k: read[i] / max(read[parts + i], 1.0) for i, k in enumerate(LOSS_PARTS)}
    total = int(read[-1])
    return {"loss": sum(means.values()), **means, "samples": total,
            "samples_per_s": total / elapsed if elapsed > 0 else 0.0}  # fmt: skip


def train_stage1(
    data_dir: Path,
    run_dir: Path,
    config: Stage1TrainConfig | None = None,
    model_config: Stage1Config | None = None,
    *,
    val_dir: Path | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool | None = None,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
    dist: DistContext | None = None,
) -> TrainResult:
    """Train stage 1 on DATA (vectors + goals) into RUN_DIR; resume from its last checkpoint with `resume`.

    model_config.future_steps is replaced by the data's future length. `dist`: this process's rank in a
    data-parallel run (runtime/distributed.py; torchrun's environment via `from_environment`), joined here; the
    global batch is config.batch_size whatever the number of ranks. Raises StageError on unusable data or a
    run directory that does not match.
    """
    config = config or Stage1TrainConfig()
    model_config = model_config or Stage1Config()
    ctx = dist or SINGLE
    run_dir = Path(run_dir)
    check_output_path(run_dir)
    parse_precision(config.precision)
    device = resolve_device(config.device, ctx)
    info = open_dataset(data_dir)
    val = open_dataset(val_dir) if val_dir is not None else None
    if info.future_steps == 0:
        raise StageError(f"{data_dir} has no future trajectories to train on (a test split?)")
    if val is not None and val.future_steps not in (0, info.future_steps):
        raise StageError(f"--val-data has {val.future_steps}-step futures, the training data {info.future_steps}")
    model_config = dataclasses.replace(model_config, future_steps=info.future_steps)
    meta = _meta(model_config, config, info, val)
    with exclusive_if(ctx.is_main, run_dir, "train"), process_group(ctx, device):
        state = _new_state(model_config, config, device)
        start_run(state, run_dir, meta, load_checkpoint, device, resume=resume, overwrite=overwrite, ctx=ctx)
        stream = Stage1Stream(info.pairs, config.batch_size, info.future_steps, model_config.layout,
                              seed=config.seed, buffer_rows=config.shuffle_buffer, dist=ctx,
                              goal_chunks=model_config.goal_chunks)  # fmt: skip
        start_epoch = state.epoch
        epoch_run = _EpochRun(state, stream, config, device, val, progress if ctx.is_main else False,
                              info.num_rows, ctx)  # fmt: skip
        record = run_epochs(state, run_dir, meta, config.epochs, epoch_run, on_epoch, ctx)
        save_model(state, run_dir, lambda: meta, ctx)
    return TrainResult(run_dir, max(0, config.epochs - start_epoch), record)


@dataclass
class _EpochRun:
    """One training epoch and its validation, as `run_epochs` calls it."""

    state: LoopState[Stage1Model]
    stream: Stage1Stream
    config: Stage1TrainConfig
    device: torch.device
    val: DatasetInfo | None
    progress: bool | None
    total_rows: int
    ctx: DistContext

    def __call__(self, epoch: int) -> dict[str, Any]:
        """The record of epoch `epoch` (0-based): train and, with validation data, val."""
        self.stream.set_epoch(epoch)
        config, model = self.config, self.state.model
        with epoch_bar(self.total_rows, epoch + 1, config.epochs, self.progress) as bar:
            loader = make_loader(self.stream, config.loader_workers, pin_batches(self.device))
            record: dict[str, Any] = {
                "train": train_epoch(self.state, loader, self.device, bar, self.ctx, epoch, config.precision)
            }
        if self.val is not None:
            batches = ordered_batches(self.val, config.batch_size, model.config.layout, model.config.future_steps,
                                      config.loader_workers, self.ctx, model.config.goal_chunks,
                                      pin_batches(self.device))  # fmt: skip
            record["val"] = evaluate(model, batches, self.device, self.ctx, config.precision)
        return record
