"""The online half of `dtnt pseudo-label`: stage-1 heatmaps over WORK/vectors + WORK/goals -> WORK/heatmaps.

One heatmap shard per vectors shard (same name, same row order, samples without goals left out). The model
is loaded once per worker process; each worker uses `threads_per_worker` torch threads. A sample stores its
candidates at or above `min_prob` (1e-5 for a 1 m cell, scaled by the cell area) and always its most probable
ones until they hold 99.9% of the probability; the stored `probs` are not renormalised, so their sum is the
stored share of the mass. The cells are chosen by `dataset.stage1_heatmaps.build_heatmaps`, the builder
`dtnt predict` uses too.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dtnt_pipeline.bounds import check_fields
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.heatmap import HeatmapBatch
from dtnt_pipeline.hashing import file_sha256
from dtnt_pipeline.io.arrow import rows_to_table
from dtnt_pipeline.optimize.settings import cell_cutoff
from dtnt_pipeline.runner.execution import execution_field
from dtnt_pipeline.runner.options import DEFAULTS, RunOptions
from dtnt_pipeline.runner.shards import ShardOutput, ShardTask, StageResult
from dtnt_pipeline.runner.stage import StageRun, run_stage
from dtnt_pipeline.runtime.device import torch_threads
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.workdir import WorkDir

STAGE_DIR = H.STAGE


@dataclass(frozen=True)
class HeatmapConfig:
    """Settings of the heatmap stage (hashed into the manifest; the checkpoint by content hash; device and
    threads_per_worker are execution-only: not hashed, so a run can resume on another device).

    checkpoint_sha256: the checkpoint's content hash, computed from the file by `run_heatmaps` (as `dtnt predict`
    computes its own): the caller never supplies it, and a value given is replaced by the file's.
    """

    checkpoint: str
    data_dir: str
    min_prob: float = 1e-5  # per 1 m^2 cell: scaled by the cell area (optimize.objective.kept_cells)
    batch_size: int = 64
    device: str = execution_field("cpu")
    threads_per_worker: int = execution_field(1)
    cell_size_m: float | None = None  # the lattice spacing; None: the goals manifest's (resolved by run_heatmaps)
    checkpoint_sha256: str | None = field(default=None, kw_only=True)  # resolved by run_heatmaps, from the file

    def __post_init__(self) -> None:
        check_fields(self)


@functools.lru_cache(maxsize=2)
def _model(checkpoint: str, sha256: str | None, device: str) -> Any:
    del sha256  # part of the cache key: a replaced checkpoint is loaded again
    from dtnt_pipeline.model.inference import load_stage1

    return load_stage1(checkpoint, device)


def _rows(heat: HeatmapBatch, num_candidates: np.ndarray, lanes_kept: np.ndarray) -> list[dict[str, Any]]:
    rows = []
    for b, sid in enumerate(heat.sample_ids):
        lo, hi = heat.offsets[b], heat.offsets[b + 1]
        rows.append({
            H.SAMPLE_ID: sid,
            H.GOALS: heat.flat_goals[lo:hi],
            H.PROBS: heat.flat_probs[lo:hi],
            H.NUM_CANDIDATES: int(num_candidates[b]),
            H.LANES_KEPT: int(lanes_kept[b]),
        })  # fmt: skip
    return rows


def process_shard(task: ShardTask) -> ShardOutput:
    """Heatmaps of every sample of one (vectors, goals) shard pair."""
    from dtnt_pipeline.dataset.pairs import read_pair
    from dtnt_pipeline.dataset.stage1_heatmaps import build_heatmaps
    from dtnt_pipeline.model.batch import collate
    from dtnt_pipeline.model.inference import heatmap_tensors

    config: HeatmapConfig = task.config
    cutoff = cell_cutoff(config.min_prob, _cell_size_m(config))
    rows: list[dict[str, Any]] = []
    with torch_threads(config.threads_per_worker):
        model = _model(config.checkpoint, config.checkpoint_sha256, config.device)
        for name in task.units:
            work = WorkDir(config.data_dir)
            vectors, goals = read_pair(work.vectors / name, work.goals / name)
            for start in range(0, vectors.num_rows, config.batch_size):
                batch = collate(vectors.slice(start, config.batch_size), goals.slice(start, config.batch_size),
                                model.config.future_steps, model.config.layout).to(config.device)  # fmt: skip
                out = heatmap_tensors(model, batch)
                heat = build_heatmaps(batch, out.probs, cutoff)
                counts = batch.goal_offsets.diff().cpu().numpy()
                rows.extend(_rows(heat, counts, out.lane_keep.sum(1).cpu().numpy()))
    return ShardOutput(table=rows_to_table(rows, H.ARROW_SCHEMA), num_inputs=len(rows))


def _cell_size_m(config: HeatmapConfig) -> float:
    if config.cell_size_m is None:
        raise ValueError("HeatmapConfig.cell_size_m is unset: run the stage through run_heatmaps(), which reads it")
    return config.cell_size_m


def run_heatmaps(
    config: HeatmapConfig,
    options: RunOptions = DEFAULTS,
) -> StageResult:
    """Run stage 1 over `config.data_dir` into `data_dir/heatmaps/` (the checkpoint's hash taken from its file)."""
    from dtnt_pipeline.dataset.pairs import check_dataset
    from dtnt_pipeline.model.inference import read_checkpoint
    from dtnt_pipeline.model.verify import verify_stage1_payload

    data_dir = Path(config.data_dir)
    if config.cell_size_m is None:
        from dtnt_pipeline.goals.spacing import lattice_spacing_m

        config = dataclasses.replace(config, cell_size_m=lattice_spacing_m(data_dir))
    try:
        config = dataclasses.replace(config, checkpoint_sha256=file_sha256(Path(config.checkpoint)))
        meta = read_checkpoint(config.checkpoint)
    except Exception as exc:  # torch raises several unpickling error types for a damaged file
        raise StageError(f"cannot use --checkpoint {config.checkpoint}: {exc}") from exc
    verify_stage1_payload(meta, config.checkpoint)
    info = check_dataset(meta, data_dir)
    run = StageRun(
        stage=H.STAGE,
        schema_version=H.SCHEMA_VERSION,
        out_dir=WorkDir(data_dir).heatmaps,
        units=[vectors.name for vectors, _ in info.pairs],
        process=process_shard,
        config=config,
        schema=H.ARROW_SCHEMA,
        shard_size=1,
        input_fingerprint=f"{info.hashes}|{config.checkpoint_sha256}",
        upstream=dict(info.hashes),
        shard_index=options.shard_index,
        num_shards=options.num_shards,
    )
    return run_stage(run, options)
