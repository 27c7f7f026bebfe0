"""The offline half of `dtnt pseudo-label`: heatmaps/ -> pseudo_labels/ with the goal-set optimiser.

One pseudo-label shard per heatmap shard, rows in the same order. Each sample's optimiser seed is derived from
(--seed, sample_id), so the output does not depend on the number of workers or on shard boundaries; with
--max-evals and no time budget it is bit-for-bit reproducible.
"""

from __future__ import annotations

import functools
import zlib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from dtnt_pipeline.dataset.heatmap_stage import heatmap_batch, open_heatmap_stage, read_heatmap_shard
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.spacing import lattice_spacing_m
from dtnt_pipeline.io.arrow import rows_to_table
from dtnt_pipeline.optimize.settings import (
    DEFAULT_BUDGET,
    DEFAULT_METHOD,
    DEFAULT_OBJECTIVE,
    METHODS,
    Budget,
    Objective,
)
from dtnt_pipeline.runner.errors_log import ErrorRecord
from dtnt_pipeline.runner.manifest import manifest_hash
from dtnt_pipeline.runner.options import DEFAULTS, RunOptions
from dtnt_pipeline.runner.shards import ShardOutput, ShardTask, StageResult
from dtnt_pipeline.runner.stage import StageRun, run_stage
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.schemas import pseudo_labels as PL
from dtnt_pipeline.workdir import GOALS, HEATMAPS, VECTORS, WorkDir

STAGE_DIR = PL.STAGE


@dataclass(frozen=True)
class PseudoLabelConfig:
    """The heatmaps to label, the optimiser's objective, its per-sample budget (time_ms=None with max_evals:
    exactly reproducible; the seed is mixed with each sample's id) and its method (all hashed into the
    manifest).

    The objective's cell_size_m is set by `run_pseudo_labels` to the heatmaps' lattice spacing (the heatmaps
    manifest's cell_size_m), and the manifest records the value used.
    """

    heatmaps_dir: str
    objective: Objective = DEFAULT_OBJECTIVE
    budget: Budget = DEFAULT_BUDGET
    method: str = DEFAULT_METHOD

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise StageError(f"--method must be one of {', '.join(METHODS)}, got {self.method!r}")


def sample_seed(seed: int, sample_id: str) -> int:
    """A per-sample seed from the run seed and the sample id (stable across runs and machines)."""
    return (seed * 1_000_003 + zlib.crc32(sample_id.encode())) % (2**32)


def _optimise_row(config: PseudoLabelConfig, sid: str, goals: np.ndarray, probs: np.ndarray) -> dict[str, Any]:
    from dtnt_pipeline.optimize.api import optimize_goal_set

    seed = sample_seed(config.budget.seed, sid)
    result = optimize_goal_set(goals.astype(np.float64), probs.astype(np.float64), config.objective,
                               config.budget.with_seed(seed), method=config.method)  # fmt: skip
    mr_weight = config.objective.mr_weight
    stored = min(1.0, float(np.asarray(probs, dtype=np.float64).sum()))  # the heatmaps stage's stored share
    miss = (1.0 - stored) + stored * float(result.expected_miss_rate)  # what was never stored counts as missed
    fde = float(result.expected_fde_m)
    return {
        PL.SAMPLE_ID: sid,
        PL.GOALS: np.asarray(result.goals, dtype=np.float32),
        PL.EXPECTED_MISS_RATE: miss,
        PL.EXPECTED_FDE_M: fde,
        PL.EXPECTED_COST: mr_weight * miss + (1.0 - mr_weight) * fde,
        PL.KEPT_MASS: stored * float(result.kept_mass),
        PL.EVALUATIONS: int(result.evaluations),
        PL.TIME_MS: float(result.elapsed_ms),
        PL.SEED: seed,
        PL.MR_WEIGHT: mr_weight,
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
    The sub-goal cell is the heatmaps' lattice spacing (their manifest's; a split job's: the goals manifest's,
    which its heatmap step used): StageError when it is not recorded.
    """
    heatmaps_dir = Path(config.heatmaps_dir)
    if options.num_shards is None:
        spacing = lattice_spacing_m(data_dir, HEATMAPS, stage_dir=heatmaps_dir)
    else:  # a split job's heatmaps have no whole manifest yet: its heatmap step used the goals'
        spacing = lattice_spacing_m(data_dir, GOALS)
    config = replace(config, objective=config.objective.on_lattice(spacing))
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
