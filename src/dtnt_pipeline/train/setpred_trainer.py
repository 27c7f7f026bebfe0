"""The stage-2 training loop behind `dtnt train-setpred`: the goal set predictor on cached heatmaps.

Per batch: forward all heads; each head's expected cost on its heatmap (numpy); the best head's pseudo-label
(neighbourhood search from its set, or the offline optimum from WORK_DIR/pseudo_labels); Hungarian matching of
the best head's goals to the label; loss L_set + L_head; an Adam step. Stage 1 is frozen and never runs: its
checkpoint is only recorded (path, hash) and embedded in RUN_DIR/model.pt. Epochs, checkpoints, metrics and
resume are the shared machinery of train/loop.py.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dtnt_pipeline import __version__
from dtnt_pipeline.dataset.heatmap_sets import HeatmapBatch, HeatmapDataset, heatmap_batches, open_heatmaps
from dtnt_pipeline.dataset.time_base import KEY, time_base_or_none
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.spacing import same_spacing_m
from dtnt_pipeline.hashing import config_dict, file_sha256
from dtnt_pipeline.model.inference import read_checkpoint
from dtnt_pipeline.model.precision import at_least_fp32, autocast, backward_step, grad_scaler, parse_precision
from dtnt_pipeline.model.setpred_checkpoint import (
    SETPRED_FORMAT,
    SETPRED_FORMAT_VERSION,
    STAGE1_PAYLOAD_KEYS,
    load_payload,
    read_setpred_checkpoint,
)
from dtnt_pipeline.model.setpred_net import (
    GoalSetPredictor,
    SetPredictorConfig,
    encoder_inputs,
    head_loss,
    set_loss,
)
from dtnt_pipeline.runner.lock import exclusive_if
from dtnt_pipeline.runner.manifest import read_manifest
from dtnt_pipeline.runtime.device import resolve_device
from dtnt_pipeline.runtime.distributed import (
    SINGLE,
    DistContext,
    global_sum,
    process_group,
    reduce_max,
    reduce_sums,
)
from dtnt_pipeline.train.configs import SetpredTrainConfig
from dtnt_pipeline.train.finite import check_step
from dtnt_pipeline.train.loop import LoopState, epoch_bar, new_state, run_epochs, save_model, start_run
from dtnt_pipeline.train.setpred_labels import LABEL_SOURCES, build_targets, match_labels
from dtnt_pipeline.train.setpred_validate import evaluate_setpred
from dtnt_pipeline.train.stage1_trainer import TrainResult
from dtnt_pipeline.workdir import HEATMAPS, WorkDir, check_output_path


def _check_config(config: SetpredTrainConfig, model_config: SetPredictorConfig, data: HeatmapDataset) -> None:
    if config.label_source not in LABEL_SOURCES:
        raise StageError(f"--label-source must be one of {LABEL_SOURCES}, got {config.label_source!r}")
    if not config.uses_offline or data.labels is None:
        return
    stored = stored_objective((read_manifest(WorkDir(data.data_dir).pseudo_labels) or {}).get("config", {}))
    objective = config.objective
    if stored.get("k", model_config.k) != model_config.k:
        raise StageError(f"the pseudo-labels hold sets of {stored['k']} goals, --k is {model_config.k}")
    if stored.get("cell_size_m", objective.cell_size_m) != objective.cell_size_m:
        raise StageError(
            f"the pseudo-labels split cells of {stored['cell_size_m']} m, the goals are {objective.cell_size_m} m "
            "apart: re-run 'dtnt pseudo-label'"
        )
    if stored.get("mr_weight", objective.mr_weight) != objective.mr_weight:
        raise StageError(
            f"the pseudo-labels were optimised with mr_weight {stored['mr_weight']}, --mr-weight is "
            f"{objective.mr_weight}: use the same objective (or re-run 'dtnt pseudo-label')"
        )


def stored_objective(recorded: dict[str, Any]) -> dict[str, Any]:
    """The objective fields of a pseudo-labels manifest's config: its "objective" mapping, or (a manifest written
    before the objective was nested) the config itself, whose flat fields have the same names."""
    nested = recorded.get("objective")
    return dict(nested) if isinstance(nested, dict) else dict(recorded)


def _meta(
    model_config: SetPredictorConfig,
    config: SetpredTrainConfig,
    data: HeatmapDataset,
    val: HeatmapDataset | None,
    stage1: dict[str, Any],
) -> dict[str, Any]:
    # "format" overrides the stage-1 tag that train.checkpoint.save_checkpoint puts first.
    return {
        "format": SETPRED_FORMAT,
        "format_version": SETPRED_FORMAT_VERSION,
        "model_config": config_dict(model_config),
        "train_config": config_dict(config),
        "data_hashes": data.hashes,
        "val_data_hashes": val.hashes if val else None,
        "data_dir": str(data.data_dir),
        "stage1": stage1,
        "code_version": __version__,
    }


def stage1_record(path: Path | str, device: torch.device | str = "cpu", *, embed: bool) -> dict[str, Any]:
    """{"path", "sha256"} of a stage-1 checkpoint, plus its inference payload under "payload" with `embed`.

    ValueError when `path` is not a stage-1 checkpoint.
    """
    load_payload(path, device)  # a clear ValueError for a file that is no checkpoint at all
    payload = read_checkpoint(path, device)
    record: dict[str, Any] = {"path": str(Path(path).resolve()), "sha256": file_sha256(Path(path))}
    if embed:
        record["payload"] = {k: payload[k] for k in STAGE1_PAYLOAD_KEYS if k in payload}
    return record


def _check_stage1(record: dict[str, Any], data: HeatmapDataset) -> None:
    """StageError when the heatmaps' manifest names another stage-1 checkpoint (by hash) than `record`."""
    made_with = data.stage1.get("checkpoint_sha256")
    if made_with is not None and made_with != record["sha256"]:
        raise StageError(
            f"{WorkDir(data.data_dir).heatmaps} was made by another stage-1 checkpoint (sha256 {made_with}) than "
            f"{record['path']} ({record['sha256']})"
        )


def train_step(
    state: LoopState[GoalSetPredictor],
    batch: HeatmapBatch,
    config: SetpredTrainConfig,
    epoch: int,
    ctx: DistContext = SINGLE,
    scaler: torch.amp.GradScaler | None = None,
) -> dict[str, float]:
    """One Adam step on one batch (set_loss_weight x L_set + L_head, means over the global batch of every rank
    of `ctx`).

    Returns this rank's sums over the batch: loss parts, best-head cost, label cost (and how many are known),
    samples, and the label search time in seconds. scaler: fp16's loss scaler (made here when None).
    """
    scaler = scaler or grad_scaler(batch.goals.device, config.precision)
    inputs = encoder_inputs(batch.goals, batch.probs, batch.mask, state.model.config)
    with autocast(batch.goals.device, config.precision):
        raw = state.trainer(inputs)
    prediction = raw.map(at_least_fp32)
    sets = prediction.goals.detach().cpu().numpy()
    start = time.perf_counter()
    targets = build_targets(sets, batch, config.objective, config.label_source,
                            perturbations=config.num_perturbations, search=config.label_search,
                            step_m=config.label_step_at(epoch), seed=config.seed, epoch=epoch)  # fmt: skip
    label_s = time.perf_counter() - start
    best = torch.from_numpy(targets.best_head).to(batch.goals.device)
    matched = match_labels(sets[np.arange(len(best)), targets.best_head], targets.labels)
    l_set = set_loss(prediction, best, torch.from_numpy(matched).to(batch.goals.device)).sum()
    costs = torch.from_numpy(targets.costs).to(batch.goals.device) if targets.costs is not None else None
    l_head = head_loss(prediction, best, costs, config.head_temperature).sum()
    rows = global_sum(ctx, torch.tensor(float(batch.num_samples), device=l_set.device))
    loss = config.set_loss_weight * l_set + l_head
    backward_step(loss * (ctx.world_size / rows), state.optimizer, scaler,
                  functools.partial(check_step, loss, state.model, batch.sample_ids, epoch))  # fmt: skip
    parts = torch.stack([loss, l_set, l_head]).detach().cpu().tolist()
    known = np.isfinite(targets.label_cost)
    return {"loss": parts[0], "set": parts[1], "head": parts[2], "best_head_cost": float(targets.head_cost.sum()),
            "label_cost": float(targets.label_cost[known].sum()), "label_count": float(known.sum()),
            "samples": float(batch.num_samples), "label_s": label_s}  # fmt: skip


def train_epoch(
    state: LoopState[GoalSetPredictor],
    batches: Iterable[HeatmapBatch],
    config: SetpredTrainConfig,
    epoch: int,
    device: torch.device,
    bar: Any,
    ctx: DistContext = SINGLE,
) -> dict[str, Any]:
    """One pass over `batches`; returns per-sample means of the step sums over every rank (label_cost over the
    samples that have one), samples, samples/s and the label search's milliseconds per sample."""
    state.model.train()
    sums = dict.fromkeys(("loss", "set", "head", "best_head_cost", "label_cost", "label_count", "samples",
                          "label_s"), 0.0)  # fmt: skip
    start = time.perf_counter()
    scaler = grad_scaler(device, config.precision)
    for batch in batches:
        step = train_step(state, batch.to(device), config, epoch, ctx, scaler)
        for key, value in step.items():
            sums[key] += value
        bar.update(batch.num_samples * ctx.world_size)
        bar.set_postfix(loss=f"{step['loss'] / max(step['samples'], 1):.3f}", refresh=False)
    elapsed = reduce_max(ctx, time.perf_counter() - start)
    sums = reduce_sums(ctx, sums)
    samples = int(sums["samples"])
    n = max(samples, 1)
    record: dict[str, Any] = {k: sums[k] / n for k in ("loss", "set", "head", "best_head_cost")}
    record.update(label_cost=sums["label_cost"] / sums["label_count"] if sums["label_count"] else float("nan"),
                  samples=samples, samples_per_s=samples / elapsed if elapsed > 0 else 0.0,
                  label_ms_per_sample=1000.0 * sums["label_s"] / n)  # fmt: skip
    return record


def _run_epoch(
    state: LoopState[GoalSetPredictor],
    data: HeatmapDataset,
    val: HeatmapDataset | None,
    config: SetpredTrainConfig,
    device: torch.device,
    progress: bool | None,
    ctx: DistContext,
    epoch: int,
) -> dict[str, Any]:
    """Train epoch `epoch` (shuffled with (seed, epoch)) and validate; the record's train and val parts."""
    rng = np.random.default_rng((config.seed, epoch))
    offline = config.uses_offline
    batches = heatmap_batches(data, config.batch_size, need_labels=offline, rng=rng,
                              buffer_rows=config.shuffle_buffer, dist=ctx)  # fmt: skip
    with epoch_bar(data.num_rows, epoch + 1, config.epochs, progress) as bar:
        record: dict[str, Any] = {"train": train_epoch(state, batches, config, epoch, device, bar, ctx)}
    if val is not None:
        record["val"] = evaluate_setpred(state.model, val, config, device, ctx)
    return record


def _new_model(model_config: SetPredictorConfig, seed: int, device: torch.device) -> GoalSetPredictor:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return GoalSetPredictor(model_config).to(device)


def train_setpred(
    data_dir: Path,
    stage1_checkpoint: Path,
    run_dir: Path,
    config: SetpredTrainConfig | None = None,
    model_config: SetPredictorConfig | None = None,
    *,
    val_dir: Path | None = None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool | None = None,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
    dist: DistContext | None = None,
) -> TrainResult:
    """Train the goal set predictor on DATA/heatmaps (+ DATA/pseudo_labels) into RUN_DIR.

    `dist`: this process's rank in a data-parallel run (runtime/distributed.py), joined here; config.batch_size
    is the global batch.

    Writes RUN_DIR/model.pt (weights, configs, data hashes, the embedded stage-1 checkpoint), an atomic
    checkpoint per epoch and metrics.jsonl; `resume` continues from the last checkpoint. Raises StageError on
    unusable data, a stage-1 checkpoint that is not one, or a run directory that does not match.
    """
    config, model_config, run_dir = config or SetpredTrainConfig(), model_config or SetPredictorConfig(), Path(run_dir)
    check_output_path(run_dir)
    ctx = dist or SINGLE
    parse_precision(config.precision)
    device = resolve_device(config.device, ctx)
    data = open_heatmaps(data_dir, need_labels=config.uses_offline)
    val = open_heatmaps(val_dir) if val_dir is not None else None
    spacing = same_spacing_m([Path(data_dir)] + ([Path(val_dir)] if val_dir is not None else []), HEATMAPS)
    config = dataclasses.replace(config, objective=config.objective.on_lattice(spacing))
    _check_config(config, model_config, data)
    try:
        stage1 = stage1_record(stage1_checkpoint, embed=False)
    except (OSError, ValueError) as exc:
        raise StageError(f"--checkpoint: {exc}") from exc
    _check_stage1(stage1, data)
    meta = {**_meta(model_config, config, data, val, stage1), KEY: time_base_or_none(WorkDir(data_dir).vectors)}
    with exclusive_if(ctx.is_main, run_dir, "train"), process_group(ctx, device):
        state = new_state(_new_model(model_config, config.seed, device), config.lr, config.lr_step, config.lr_decay)
        start_run(state, run_dir, meta, read_setpred_checkpoint, device, resume=resume, overwrite=overwrite, ctx=ctx)
        start_epoch = state.epoch
        shown = progress if ctx.is_main else False
        one_epoch = functools.partial(_run_epoch, state, data, val, config, device, shown, ctx)
        record = run_epochs(state, run_dir, meta, config.epochs, one_epoch, on_epoch, ctx)
        save_model(state, run_dir, lambda: {**meta, "stage1": stage1_record(stage1_checkpoint, embed=True)}, ctx)
    return TrainResult(run_dir, config.epochs - start_epoch, record)
