"""Helpers shared by the tests (no fixtures here; see conftest.py): stage tables and the CLI, real Argoverse 1
work directories for the stage-1 tests, and the heatmap / pseudo-label stages for the stage-2 tests
(synthetic heatmaps with known modes, or stage-1 ones)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dtnt_pipeline.goals.run import GoalConfig, run_sample_goals
from dtnt_pipeline.io.arrow import rows_to_table
from dtnt_pipeline.io.manifest import read_table
from dtnt_pipeline.io.options import RunOptions
from dtnt_pipeline.io.stage import ShardOutput, ShardTask, StageRun, run_stage
from dtnt_pipeline.pseudolabel.goal_sets import PseudoLabelConfig, run_pseudo_labels
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir


def stage_rows(stage_dir: Path) -> pa.Table:
    """All rows of a stage, sorted by sample_id (order-independent comparisons)."""
    table = read_table(stage_dir)
    return table.sort_by("sample_id")


def invoke(args: list[str]) -> tuple[int, str]:
    """Run the `dtnt` CLI in-process; return (exit code, combined output)."""
    from click.testing import CliRunner

    from dtnt_pipeline.cli import main

    result = CliRunner().invoke(main, args, catch_exceptions=False)
    return result.exit_code, result.output


def same_table(a: pa.Table, b: pa.Table) -> bool:
    """Exact equality, NaN included (compares the Arrow IPC serialisation)."""

    def to_bytes(table: pa.Table) -> bytes:
        sink = pa.BufferOutputStream()
        with pa.ipc.new_stream(sink, table.schema) as writer:
            writer.write_table(table.combine_chunks())
        return sink.getvalue().to_pybytes()

    return a.schema == b.schema and to_bytes(a) == to_bytes(b)


def av1_work_dir(base: Path, av1_dir: Path, name: str, limit: int | None = None, shard_size: int = 8) -> Path:
    """BASE/NAME with vectors/ and goals/ of the first `limit` Argoverse 1 CSVs (all when None).

    Reused when it already exists (the session's tmp base is shared by the test modules).
    """
    work = base / name
    if (WorkDir(work).goals / "_manifest.json").exists():
        return work
    csvs = sorted(av1_dir.rglob("*.csv"))[:limit]
    config = PreprocessConfig(
        format="argoverse1",
        inputs=tuple(str(p) for p in csvs),
        map_dir=str(av1_dir / "map_files"),
        shard_size=shard_size,
    )
    run_preprocess(config, work, RunOptions(progress=False))
    run_sample_goals(GoalConfig(), work, RunOptions(progress=False))
    return work


MIN_PROB = 1e-5


def _blobs(centres: np.ndarray, widths: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A heatmap of Gaussian blobs (M, 2) metres, widths (M,) metres, weights (M,) on a 1 m lattice."""
    gx, gy = np.meshgrid(np.arange(-25.0, 26.0), np.arange(-5.0, 51.0), indexing="ij")
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    d2 = ((grid[:, None, :] - centres[None]) ** 2).sum(-1)
    density = (weights * np.exp(-0.5 * d2 / widths**2) / widths**2).sum(1)
    probs = density / density.sum()
    keep = probs >= MIN_PROB
    return grid[keep].astype(np.float32), probs[keep].astype(np.float32)


def synthetic_heatmap(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """goals (N, 2) float32 on a 1 m lattice and probs (N,) (>= MIN_PROB, sum <= 1): 1 to 4 Gaussian blobs
    ahead of the origin, each 1 to 3 m wide, a few metres to 30 m apart."""
    modes = int(rng.integers(1, 5))
    centres = np.column_stack([rng.uniform(-15, 15, modes), rng.uniform(5, 40, modes)])
    return _blobs(centres, rng.uniform(1.0, 3.0, modes), rng.dirichlet(np.full(modes, 2.0)))


def forked_heatmap(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A fork: a main blob 20 m ahead and two branches 10 m further, 8 m left and right (jittered by 1 m),
    weights about 0.4 / 0.3 / 0.3. A set that stays at the argmax misses about 60 % of the mass."""
    centres = np.array([[0.0, 20.0], [-8.0, 30.0], [8.0, 30.0]]) + rng.uniform(-1, 1, (3, 2))
    weights = np.array([0.4, 0.3, 0.3]) + rng.uniform(-0.05, 0.05, 3)
    return _blobs(centres, np.full(3, 1.2), weights / weights.sum())


def _process(task: ShardTask) -> ShardOutput:
    table = pq.read_table(task.units[0])
    return ShardOutput(table=table, num_inputs=table.num_rows)


def write_heatmaps(work: Path, heatmaps: list[tuple[str, np.ndarray, np.ndarray]], shard_size: int = 16) -> Path:
    """WORK/heatmaps/ holding (sample_id, goals (N, 2) metres, probs (N,)) rows, `shard_size` per shard."""
    staging = Path(work) / "heatmap-rows"
    staging.mkdir(parents=True, exist_ok=True)
    units = []
    for i in range(0, len(heatmaps), shard_size):
        rows = [{H.SAMPLE_ID: sid, H.GOALS: g, H.PROBS: p, H.NUM_CANDIDATES: len(p), H.LANES_KEPT: 0}
                for sid, g, p in heatmaps[i : i + shard_size]]  # fmt: skip
        units.append(str(staging / f"{i:06d}.parquet"))
        pq.write_table(rows_to_table(rows, H.ARROW_SCHEMA), units[-1])
    run = StageRun(
        stage=H.STAGE,
        schema_version=H.SCHEMA_VERSION,
        out_dir=WorkDir(work).heatmaps,
        units=units,
        process=_process,
        config={"helper": "tests.setpred_helper"},
        schema=H.ARROW_SCHEMA,
        shard_size=1,
        input_fingerprint=f"test-{len(heatmaps)}",
    )
    run_stage(run, RunOptions(progress=False))
    return WorkDir(work).heatmaps


def synthetic_work(work: Path, count: int, seed: int = 0, *, prefix: str = "s", forked: bool = False) -> Path:
    """WORK with `count` synthetic heatmaps (sample ids PREFIX-0000, ...), random blobs or forks."""
    rng = np.random.default_rng(seed)
    make = forked_heatmap if forked else synthetic_heatmap
    write_heatmaps(work, [(f"{prefix}-{i:04d}", *make(rng)) for i in range(count)])
    return Path(work)


def write_pseudo_labels(work: Path, *, k: int = 6, mr_weight: float = 1.0, max_evals: int = 3000) -> Path:
    """WORK/pseudo_labels/ by the offline optimiser (evaluation budget, so reproducible)."""
    config = PseudoLabelConfig(heatmaps_dir=str(WorkDir(work).heatmaps), k=k, mr_weight=mr_weight,
                               time_ms=None, max_evals=max_evals)  # fmt: skip
    run_pseudo_labels(config, Path(work), RunOptions(progress=False))
    return WorkDir(work).pseudo_labels


def stage1_heatmaps(work: Path, checkpoint: Path) -> Path:
    """WORK/heatmaps/ by the heatmaps stage of `dtnt pseudo-label` (stage 1 over WORK/vectors + goals)."""
    from dtnt_pipeline.hashing import file_sha256
    from dtnt_pipeline.pseudolabel.heatmaps import HeatmapConfig, run_heatmaps

    config = HeatmapConfig(checkpoint=str(checkpoint), checkpoint_sha256=file_sha256(Path(checkpoint)),
                           data_dir=str(work), min_prob=MIN_PROB, batch_size=16, device="cpu")  # fmt: skip
    run_heatmaps(config, RunOptions(progress=False))
    return WorkDir(work).heatmaps
