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
from dtnt_pipeline.dataset.pairs import DatasetInfo, Stage1Stream, make_loader, open_dataset, ordered_batches
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.hashing import config_dict
from dtnt_pipeline.model.batch import Stage1Batch
from dtnt_pipeline.model.loss import LOSS_PARTS, stage1_loss_terms
from dtnt_pipeline.model.stage1_net import Stage1Config, Stage1Model
from dtnt_pipeline.runtime.device import resolve_device
from dtnt_pipeline.runtime.distributed import (
    SINGLE,
    DistContext,
    global_sum,
    process_group,
    reduce_max,
)
from dtnt_pipeline.train.checkpoint import load_checkpoint
from dtnt_pipeline.train.configs import Stage1TrainConfig
from dtnt_pipeline.train.loop import LoopState, epoch_bar, new_state, run_epochs, save_model, start_run
from dtnt_pipeline.train.validate import evaluate
from dtnt_pipeline.workdir import GOALS, VECTORS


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
    }


def train_epoch(
    state: LoopState[Stage1Model],
    batches: Iterable[Stage1Batch],
    device: torch.device,
    bar: Any,
    ctx: DistContext = SINGLE,
) -> dict[str, Any]:
    """One pass over `batches`: Adam steps on L_lane + L_goal + L_completion.

    Each part is a mean over the global batch's samples that carry its label (counts summed over the ranks of
    `ctx`). Returns the epoch's loss parts (sums over counts, all ranks), samples and samples/s.
    """
    state.model.train()
    sums, counts = torch.zeros(len(LOSS_PARTS), dtype=torch.float64), torch.zeros(len(LOSS_PARTS), dtype=torch.float64)
    samples, start = 0, time.perf_counter()
    for batch in batches:
        batch = batch.to(device)
        part_sums, part_counts = stage1_loss_terms(state.trainer(batch), batch)
        batch_means = part_sums / global_sum(ctx, part_counts).clamp_min(1)
        state.optimizer.zero_grad(set_to_none=True)
        (batch_means.sum() * ctx.world_size).backward()
        state.optimizer.step()
        sums += part_sums.detach().cpu().double()
        counts += part_counts.cpu().double()
        samples += batch.num_samples
        bar.update(batch.num_samples * ctx.world_size)
        bar.set_postfix(loss=f"{float(batch_means.detach().sum()) * ctx.world_size:.3f}", refresh=False)
    elapsed = reduce_max(ctx, time.perf_counter() - start)
    totals = global_sum(ctx, torch.cat([sums, counts, torch.tensor([float(samples)], dtype=torch.float64)]))
    parts = len(LOSS_PARTS)
    means = dict(zip(LOSS_PARTS, (totals[:parts] / totals[parts : 2 * parts].clamp_min(1)).tolist(), strict=True))
    total = int(totals[-1])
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
    info = open_dataset(data_dir)
    val = open_dataset(val_dir) if val_dir is not None else None
    if info.future_steps == 0:
        raise StageError(f"{data_dir} has no future trajectories to train on (a test split?)")
    if val is not None and val.future_steps not in (0, info.future_steps):
        raise StageError(f"--val-data has {val.future_steps}-step futures, the training data {info.future_steps}")
    model_config = dataclasses.replace(model_config, future_steps=info.future_steps)
    device = resolve_device(config.device, ctx)
    meta = _meta(model_config, config, info, val)
    with process_group(ctx, device):
        state = _new_state(model_config, config, device)
        start_run(state, run_dir, meta, load_checkpoint, device, resume=resume, overwrite=overwrite, ctx=ctx)
        stream = Stage1Stream(info.pairs, config.batch_size, info.future_steps, model_config.layout,
                              seed=config.seed, buffer_rows=config.shuffle_buffer, dist=ctx)  # fmt: skip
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
            loader = make_loader(self.stream, config.loader_workers)
            record: dict[str, Any] = {"train": train_epoch(self.state, loader, self.device, bar, self.ctx)}
        if self.val is not None:
            batches = ordered_batches(self.val, config.batch_size, model.config.layout, model.config.future_steps,
                                      config.loader_workers, self.ctx)  # fmt: skip
            record["val"] = evaluate(model, batches, self.device, self.ctx)
        return record
