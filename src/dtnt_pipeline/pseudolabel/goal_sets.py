"""The offline half of `dtnt pseudo-label`: heatmaps/ -> pseudo_labels/ with the goal-set optimiser.

One pseudo-label shard per heatmap shard, rows in the same order. Each sample's optimiser seed is derived from
(--seed, sample_id), so the output does not depend on the number of workers or on shard boundaries; with
--max-evals and no time budget it is bit-for-bit reproducible.
"""

from __future__ import annotations

import functools
import zlib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from dtnt_pipeline.dataset.heatmap_stage import heatmap_batch, open_heatmap_stage, read_heatmap_shard
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.spacing import goal_spacing_m
from dtnt_pipeline.io.arrow import rows_to_table
from dtnt_pipeline.io.errors_log import ErrorRecord
from dtnt_pipeline.io.manifest import manifest_hash
from dtnt_pipeline.io.options import DEFAULTS, RunOptions
from dtnt_pipeline.io.shards import ShardOutput, ShardTask, StageResult
from dtnt_pipeline.io.stage import StageRun, run_stage
from dtnt_pipeline.optimize.settings import OptimizerSettings
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.schemas import pseudo_labels as PL
from dtnt_pipeline.workdir import VECTORS, WorkDir

STAGE_DIR = PL.STAGE


@dataclass(frozen=True)
class PseudoLabelConfig(OptimizerSettings):
    """The heatmaps to label and the optimiser settings (all hashed into the manifest; the fields of
    OptimizerSettings are keyword-only); time_ms=None with max_evals gives exact reproducibility.

    cell_size_m: the heatmap cell size for the 3 x 3 sub-goal split; None: the goals manifest's spacing_m,
    resolved by `run_pseudo_labels` (the manifest records the value used).
    """

    heatmaps_dir: str
    cell_size_m: float | None = field(default=None, kw_only=True)  # type: ignore[assignment]


def sample_seed(seed: int, sample_id: str) -> int:
    """A per-sample seed from the run seed and the sample id (stable across runs and machines)."""
    return (seed * 1_000_003 + zlib.crc32(sample_id.encode())) % (2**32)


def _optimise_row(config: PseudoLabelConfig, sid: str, goals: np.ndarray, probs: np.ndarray) -> dict[str, Any]:
    from dtnt_pipeline.optimize.api import optimize_goal_set

    if config.cell_size_m is None:
        raise ValueError("cell_size_m is unresolved: run through run_pseudo_labels(), which reads the goals manifest")
    seed = sample_seed(config.seed, sid)
    settings = OptimizerSettings(**{f.name: getattr(config, f.name) for f in fields(OptimizerSettings)})
    result = optimize_goal_set(goals.astype(np.float64), probs.astype(np.float64), settings, seed=seed)
    stored = min(1.0, float(np.asarray(probs, dtype=np.float64).sum()))  # the heatmaps stage's stored share
    miss = (1.0 - stored) + stored * float(result.expected_miss_rate)  # what was never stored counts as missed
    fde = float(result.expected_fde_m)
    return {
        PL.SAMPLE_ID: sid,
        PL.GOALS: np.asarray(result.goals, dtype=np.float32),
        PL.EXPECTED_MISS_RATE: miss,
        PL.EXPECTED_FDE_M: fde,
        PL.EXPECTED_COST: config.mr_weight * miss + (1.0 - config.mr_weight) * fde,
        PL.KEPT_MASS: stored * float(result.kept_mass),
        PL.EVALUATIONS: int(result.evaluations),
        PL.TIME_MS: float(result.elapsed_ms),
        PL.SEED: seed,
        PL.MR_WEIGHT: config.mr_weight,
    }


@functools.lru_cache(maxsize=1)
def warm_up(method: str) -> None:
    """Compile (or load from cache) the optimiser's numba kernels once per process, outside any time budget."""
    from dtnt_pipeline.optimize.api import optimize_goal_set

    grid = np.stack(np.meshgrid(np.arange(5.0), np.arange(5.0)), axis=-1).reshape(-1, 2)
    for mr_weight in (1.0, 0.5, 0.0):
        optimize_goal_set(grid, np.full(len(grid), 1 / len(grid)), k=2, mr_weight=mr_weight, time_ms=None,
                          max_evals=50, method=method)  # fmt: skip


def process_shard(task: ShardTask) -> ShardOutput:
    """Optimise the goal set of every heatmap in one shard."""
    config: PseudoLabelConfig = task.config
    warm_up(config.method)
    rows: list[dict[str, Any]] = []
    errors: list[ErrorRecord] = []
    num_samples = 0
    for name in task.units:
        path = Path(config.heatmaps_dir) / name
        heat = heatmap_batch(read_heatmap_shard(path), source=path)
        num_samples += heat.num_samples
        for i, sid in enumerate(heat.sample_ids):
            goals, probs = heat.heatmap(i)
            if len(goals) == 0:
                errors.append(
                    ErrorRecord(
                        stage=STAGE_DIR,
                        path=str(path),
                        kind="no_goals",
                        sample_id=sid,
                        reason=f"sample {sid} has an empty heatmap; no goal set to optimise",
                    )
                )
                continue
            rows.append(_optimise_row(config, sid, goals, probs))
    return ShardOutput(table=rows_to_table(rows, PL.ARROW_SCHEMA), errors=errors, num_inputs=num_samples)


def run_pseudo_labels(
    config: PseudoLabelConfig,
    data_dir: Path,
    options: RunOptions = DEFAULTS,
) -> StageResult:
    """Run the optimiser over `config.heatmaps_dir` into `data_dir/pseudo_labels/`.

    Heatmap shards carry the names of the vectors shards. A split job (--num-shards) reads only its own heatmap
    shards, which its heatmap step has just written, so it does not wait for the other jobs' heatmaps.
    """
    heatmaps_dir = Path(config.heatmaps_dir)
    if config.cell_size_m is None:
        config = replace(config, cell_size_m=goal_spacing_m(Path(data_dir)))
    if options.num_shards is None:
        view = open_heatmap_stage(heatmaps_dir)  # before --overwrite removes anything
        upstream = view.manifest
        units = [s.name for s in view.shards]
        upstream_hash = manifest_hash(upstream)
        upstream_hashes = {H.STAGE: upstream_hash, **upstream.get("upstream", {})}
    else:
        vectors_view = VECTORS.open(WorkDir(data_dir).vectors, verify_hash=False)  # hashed by its heatmap step
        vectors = vectors_view.manifest
        units = [s.name for s in vectors_view.shards]
        upstream_hash = f"split:{manifest_hash(vectors)}"
        upstream_hashes = {VECTORS.name: manifest_hash(vectors)}
    if not units:
        raise StageError(f"{heatmaps_dir} holds no heatmap shards")
    run = StageRun(
        stage=PL.STAGE,
        schema_version=PL.SCHEMA_VERSION,
        out_dir=WorkDir(data_dir).pseudo_labels,
        units=units,
        process=process_shard,
        config=config,
        schema=PL.ARROW_SCHEMA,
        shard_size=1,
        input_fingerprint=upstream_hash,
        upstream=upstream_hashes,
        shard_index=options.shard_index,
        num_shards=options.num_shards,
    )
    return run_stage(run, options)
