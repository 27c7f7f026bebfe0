"""The online half of `dtnt pseudo-label`: stage-1 heatmaps over WORK/vectors + WORK/goals -> WORK/heatmaps.

One heatmap shard per vectors shard (same name, same row order, samples without goals left out). The model
is loaded once per worker process; each worker uses `threads_per_worker` torch threads.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io.arrow import rows_to_table
from dtnt_pipeline.io.options import DEFAULTS, RunOptions
from dtnt_pipeline.io.stage import ShardOutput, ShardTask, StageResult, StageRun, run_stage
from dtnt_pipeline.runtime.device import torch_threads
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.workdir import WorkDir

STAGE_DIR = H.STAGE


@dataclass(frozen=True)
class HeatmapConfig:
    """Settings of the heatmap stage (hashed into the manifest; the checkpoint by content hash)."""

    checkpoint: str
    checkpoint_sha256: str
    data_dir: str
    min_prob: float = 1e-5
    batch_size: int = 64
    device: str = "cpu"
    threads_per_worker: int = 1


@functools.lru_cache(maxsize=2)
def _model(checkpoint: str, sha256: str, device: str) -> Any:
    del sha256  # part of the cache key: a replaced checkpoint is loaded again
    from dtnt_pipeline.model.inference import load_stage1

    return load_stage1(checkpoint, device)


def _rows(sample_ids: list[str], heatmaps: list[tuple[np.ndarray, np.ndarray]], min_prob: float,
          lanes_kept: np.ndarray) -> list[dict[str, Any]]:  # fmt: skip
    rows = []
    for i, (sid, (goals, probs)) in enumerate(zip(sample_ids, heatmaps, strict=True)):
        keep = probs >= min_prob
        rows.append({
            H.SAMPLE_ID: sid,
            H.GOALS: goals[keep].astype(np.float32),
            H.PROBS: probs[keep].astype(np.float32),
            H.NUM_CANDIDATES: len(goals),
            H.LANES_KEPT: int(lanes_kept[i]),
        })  # fmt: skip
    return rows


def process_shard(task: ShardTask) -> ShardOutput:
    """Heatmaps of every sample of one (vectors, goals) shard pair."""
    from dtnt_pipeline.dataset.pairs import read_pair
    from dtnt_pipeline.model.batch import collate
    from dtnt_pipeline.model.inference import heatmap_tensors

    config: HeatmapConfig = task.config
    rows: list[dict[str, Any]] = []
    with torch_threads(config.threads_per_worker):
        model = _model(config.checkpoint, config.checkpoint_sha256, config.device)
        for name in task.units:
            work = WorkDir(config.data_dir)
            vectors, goals = read_pair(work.vectors / name, work.goals / name)
            for start in range(0, vectors.num_rows, config.batch_size):
                batch = collate(vectors.slice(start, config.batch_size), goals.slice(start, config.batch_size),
                                model.config.future_steps, model.config.layout).to(config.device)  # fmt: skip
                heat = heatmap_tensors(model, batch)
                probs = heat.probs.cpu().numpy()
                xy = batch.goals.cpu().numpy()
                off = batch.goal_offsets.cpu().numpy()
                per_sample = [(xy[a:b], probs[a:b]) for a, b in itertools.pairwise(off)]
                kept = heat.lane_keep.sum(1).cpu().numpy()
                rows.extend(_rows(batch.sample_ids, per_sample, config.min_prob, kept))
    return ShardOutput(table=rows_to_table(rows, H.ARROW_SCHEMA), num_inputs=len(rows))


def run_heatmaps(
    config: HeatmapConfig,
    options: RunOptions = DEFAULTS,
) -> StageResult:
    """Run stage 1 over `config.data_dir` into `data_dir/heatmaps/`."""
    from dtnt_pipeline.dataset.pairs import check_dataset
    from dtnt_pipeline.model.inference import read_checkpoint

    data_dir = Path(config.data_dir)
    try:
        meta = read_checkpoint(config.checkpoint)
    except Exception as exc:  # torch raises several unpickling error types for a damaged file
        raise StageError(f"cannot use --checkpoint {config.checkpoint}: {exc}") from exc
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
