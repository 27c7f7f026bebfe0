"""A brute-force stand-in for `dtnt sample-goals` in tests: 1 m lattice within 3 m of lane centerlines."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from scipy.spatial import cKDTree

from dtnt_pipeline.goals import schema as gs
from dtnt_pipeline.io.arrow import ragged, rows_to_table
from dtnt_pipeline.io.manifest import manifest_hash, require_stage, shard_files
from dtnt_pipeline.io.stage import ShardOutput, ShardTask, StageRun, run_stage
from dtnt_pipeline.vectors import schema as vs


def _densify(a: np.ndarray, b: np.ndarray, owner: np.ndarray, step_m: float = 0.2) -> tuple[np.ndarray, ...]:
    """Points every `step_m` along segments a->b (S, 2) and the owner of each point."""
    n = np.maximum(np.ceil(np.linalg.norm(b - a, axis=1) / step_m).astype(int), 1) + 1
    seg = np.repeat(np.arange(len(a)), n)
    frac = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n - 1, n)
    return a[seg] + frac[:, None] * (b - a)[seg], owner[seg]


def goals_row(
    sample_id: str, mv: np.ndarray, mpoly: np.ndarray, kind: np.ndarray, future: np.ndarray
) -> dict:
    """A goals row from a vectors row: map vectors (V, 5), their polyline (V,), kinds (M,), future (T, 2)."""
    lane_vec = kind[mpoly] == 0
    a, b, owner = mv[lane_vec, :2], mv[lane_vec, 2:4], mpoly[lane_vec]
    lo, hi = np.floor(np.minimum(a.min(0), b.min(0)) - 3), np.ceil(np.maximum(a.max(0), b.max(0)) + 3)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    grid = grid[(np.abs(grid) <= 50).all(1)]
    dense, dense_owner = _densify(a, b, owner)
    dist, nearest = cKDTree(dense).query(grid, distance_upper_bound=3.0)
    near = dist <= 3.0
    goals, goal_lane = grid[near], dense_owner[nearest[near]]
    label, label_d, lane, lane_d = -1, float("nan"), -1, float("nan")
    if len(future):
        end = future[-1]
        d = np.linalg.norm(goals - end, axis=1)
        label, label_d = int(d.argmin()), float(d.min())
        pts = np.concatenate([a, b])
        pts_owner = np.concatenate([owner, owner])
        pd = np.linalg.norm(pts - end, axis=1)
        lane, lane_d = int(pts_owner[pd.argmin()]), float(pd.min())
    return {
        gs.SAMPLE_ID: sample_id,
        gs.NUM_GOALS: len(goals),
        gs.GOALS: goals.astype(np.float32),
        gs.GOAL_LANE: goal_lane.astype(np.int32),
        gs.GOAL_LABEL: label,
        gs.GOAL_LABEL_DIST_M: label_d,
        gs.LANE_LABEL: lane,
        gs.LANE_LABEL_DIST_M: lane_d,
        gs.ENDPOINT_IN_REGION: bool(label_d <= 3.0),
    }


def process(task: ShardTask) -> ShardOutput:
    """Goals of one vectors shard."""
    table = pq.read_table(task.units[0])
    mo, mv = ragged(table[vs.MAP_VECTORS])
    _, mp = ragged(table[vs.MAP_VECTOR_POLYLINE])
    ko, kind = ragged(table[vs.MAP_POLYLINE_KIND])
    fo, fut = ragged(table[vs.TARGET_FUTURE])
    ids = table[vs.SAMPLE_ID].to_pylist()
    rows = [
        goals_row(
            ids[i],
            mv[mo[i] : mo[i + 1]],
            mp[mo[i] : mo[i + 1]],
            kind[ko[i] : ko[i + 1]],
            fut[fo[i] : fo[i + 1]],
        )
        for i in range(table.num_rows)
    ]
    return ShardOutput(table=rows_to_table(rows, gs.ARROW_SCHEMA), num_inputs=1)


def make_goals(data_dir: Path) -> Path:
    """Write DATA/goals/ for DATA/vectors/ (one goals shard per vectors shard); returns the goals dir."""
    vectors_dir = Path(data_dir) / "vectors"
    manifest = require_stage(vectors_dir, vs.STAGE, vs.SCHEMA_VERSION)
    run = StageRun(
        stage=gs.STAGE,
        schema_version=gs.SCHEMA_VERSION,
        out_dir=Path(data_dir) / "goals",
        units=[str(p) for p in shard_files(vectors_dir)],
        process=process,
        config={"helper": "tests.goal_helper"},
        schema=gs.ARROW_SCHEMA,
        shard_size=1,
        upstream={"vectors": manifest_hash(manifest)},
        input_fingerprint=manifest_hash(manifest),
    )
    run_stage(run, progress=False)
    return Path(data_dir) / "goals"
