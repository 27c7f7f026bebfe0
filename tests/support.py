"""Helpers shared by the tests (no fixtures here; see conftest.py): stage tables and the CLI, real Argoverse 1
work directories for the stage-1 tests, and the heatmap / pseudo-label stages for the stage-2 tests
(synthetic heatmaps with known modes, or stage-1 ones)."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dtnt_pipeline.evaluation.evaluate import load_ground_truth
from dtnt_pipeline.goals.heatmap import HeatmapBatch
from dtnt_pipeline.goals.run import GoalConfig, run_sample_goals
from dtnt_pipeline.io.arrow import rows_to_table
from dtnt_pipeline.io.atomic import write_json_atomic
from dtnt_pipeline.io.integrity import RUN_STAMP_KEYS, ShardRecord, file_content_hash, schema_fingerprint
from dtnt_pipeline.io.naming import shard_record_path
from dtnt_pipeline.io.shard_writer import ShardWriter
from dtnt_pipeline.optimize.settings import Budget, Objective
from dtnt_pipeline.pseudolabel.goal_sets import PseudoLabelConfig, run_pseudo_labels
from dtnt_pipeline.raw.tfrecord import iter_tfrecord
from dtnt_pipeline.raw.waymo_proto import decode_scenario
from dtnt_pipeline.runner.manifest import MANIFEST_FILE, manifest_hash, read_manifest
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.shards import ShardOutput, ShardTask
from dtnt_pipeline.runner.stage import StageRun, run_stage
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.schemas import vectors as VS
from dtnt_pipeline.schemas.predictions import predictions_table
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import Stage, WorkDir


def stage_rows(stage_dir: Path) -> pa.Table:
    """All rows of a stage, sorted by sample_id (order-independent comparisons), without the run stamp (config
    hash, input fingerprint: it names the run's folders) in the schema's metadata."""
    table = read_table(stage_dir)
    metadata = {k: v for k, v in (table.schema.metadata or {}).items() if k not in RUN_STAMP_KEYS}
    return table.sort_by("sample_id").replace_schema_metadata(metadata)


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
    """BASE/NAME-<source> with vectors/ and goals/ of the first `limit` Argoverse 1 CSVs under `av1_dir` (all when
    None); <source> names the samples folder (generated or real), so the two never share a directory.

    Reused when it already exists (the session's tmp base is shared by the test modules).
    """
    work = base / f"{name}-{hashlib.sha256(str(av1_dir.resolve()).encode()).hexdigest()[:8]}"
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


def write_heatmaps(
    work: Path, heatmaps: list[tuple[str, np.ndarray, np.ndarray]], shard_size: int = 16, *, cell_size_m: float = 1.0
) -> Path:
    """WORK/heatmaps/ holding (sample_id, goals (N, 2) metres, probs (N,)) rows, `shard_size` per shard, on a
    lattice of spacing `cell_size_m` (recorded in the manifest's config, as the heatmaps stage does)."""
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
        config={"helper": "tests.setpred_helper", "cell_size_m": cell_size_m},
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
    config = PseudoLabelConfig(heatmaps_dir=str(WorkDir(work).heatmaps), objective=Objective(k=k, mr_weight=mr_weight),
                               budget=Budget(time_ms=None, max_evals=max_evals))  # fmt: skip
    run_pseudo_labels(config, Path(work), RunOptions(progress=False))
    return WorkDir(work).pseudo_labels


def stage1_heatmaps(work: Path, checkpoint: Path) -> Path:
    """WORK/heatmaps/ by the heatmaps stage of `dtnt pseudo-label` (stage 1 over WORK/vectors + goals)."""
    from dtnt_pipeline.pseudolabel.heatmaps import HeatmapConfig, run_heatmaps

    config = HeatmapConfig(
        checkpoint=str(checkpoint), data_dir=str(work), min_prob=MIN_PROB, batch_size=16, device="cpu"
    )
    run_heatmaps(config, RunOptions(progress=False))
    return WorkDir(work).heatmaps


# --------------------------------------------------------------------------- Waymo miss-rate references
# The challenge rule (motion_metrics.cc) worked out by hand: at a measurement step the error is rotated into the
# GT heading AT THAT STEP; a hit needs |lateral| <= lat * scale and |longitudinal| <= lon * scale, scale = 0.5
# below 1.4 m/s, 1.0 above 11 m/s, linear between.

WAYMO_HORIZONS = {"3s": (1.0, 2.0), "5s": (1.8, 3.6), "8s": (3.0, 6.0)}  # (lateral, longitudinal) thresholds, m

# per target of the real record: (lateral share, longitudinal share) of the thresholds at 3 s, 5 s, 8 s
WAYMO_DESIGN = [
    {"3s": (0.9, 0.9), "5s": (-0.9, 0.5), "8s": (0.3, -0.9)},  # hit, hit, hit
    {"3s": (1.1, 0.0), "5s": (0.9, -0.9), "8s": (0.0, 1.1)},  # miss, hit, miss
    {"3s": (0.0, -1.1), "5s": (-1.2, 0.0), "8s": (0.5, 0.5)},  # miss, miss, hit
]


def waymo_scale(speed: float) -> float:
    """The threshold scale at a current speed, by hand."""
    return min(1.0, max(0.5, 0.5 + 0.5 * (speed - 1.4) / (11.0 - 1.4)))


def heading_offset(heading: float, lateral: float, longitudinal: float) -> np.ndarray:
    """A world offset given in the frame of `heading` (x along it, y to its left)."""
    return longitudinal * np.array([math.cos(heading), math.sin(heading)]) + lateral * np.array(
        [-math.sin(heading), math.cos(heading)]
    )


def designed_waymo_predictions(waymo_file: Path, vectors_dir: Path, out: Path) -> tuple[dict[str, float], list[float]]:
    """Writes to `out` world-frame predictions built from the raw proto (GT + `WAYMO_DESIGN` offsets at the 3 / 5 /
    8 s steps, future indices 29 / 49 / 79) and returns the hand-computed Waymo MRs (per object type, then the
    mean over the types present, as the leaderboard) and each target's final displacement (metres)."""
    proto = decode_scenario(next(iter(iter_tfrecord(waymo_file))).data)
    now = proto.current_time_index
    gt = load_ground_truth(vectors_dir)
    ids, scen, trajectories, goals = [], [], [], []
    misses: dict[int, dict[str, list[float]]] = {}
    final = []
    for request, design in zip(proto.tracks_to_predict, WAYMO_DESIGN, strict=True):
        track = proto.tracks[request.track_index]
        states = track.states[now + 1 :]
        scale = waymo_scale(math.hypot(track.states[now].velocity_x, track.states[now].velocity_y))
        world = np.array([(s.center_x, s.center_y) for s in states])
        pred = world.copy()
        per_type = misses.setdefault(int(track.object_type), {key: [] for key in WAYMO_HORIZONS})
        for key, (lat_share, lon_share) in design.items():
            j = int(key[0]) * 10 - 1
            lat, lon = WAYMO_HORIZONS[key]
            pred[j] = world[j] + heading_offset(states[j].heading, lat_share * lat * scale, lon_share * lon * scale)
            if states[j].valid:
                per_type[key].append(float(abs(lat_share) > 1 or abs(lon_share) > 1))
        last = max(i for i, s in enumerate(states) if s.valid)
        final.append(float(np.hypot(*(pred[last] - world[last]))))
        ids.append(next(s for s in gt.sample_ids if s.endswith(f"/{track.id}")))
        scen.append(proto.scenario_id)
        trajectories.append(pred[None])
        goals.append(pred[None, -1])
    table = predictions_table(ids, scen, ["t"] * len(ids), trajectories, [np.ones(1)] * len(ids), goals, "test")
    pq.write_table(table, out)
    rates = {
        f"MR_{key}": float(np.mean([np.mean(t[key]) for t in misses.values() if t[key]])) for key in WAYMO_HORIZONS
    }
    rates["MR_mean"] = float(np.mean(list(rates.values())))
    return rates, final


# --------------------------------------------------------------------------- small heatmap batches


def blob_heatmap(rng: np.random.Generator, n_blobs: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A small lattice heatmap (1 m cells) of Gaussian blobs with a light tail below 1e-3."""
    gx, gy = np.meshgrid(np.arange(-6.0, 7.0), np.arange(0.0, 14.0), indexing="ij")
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    centres = np.column_stack([rng.uniform(-4, 4, n_blobs), rng.uniform(2, 12, n_blobs)])
    density = np.exp(-0.5 * ((grid[:, None] - centres[None]) ** 2).sum(-1) / 1.5**2).sum(1)
    probs = density / density.sum()
    keep = probs > 1e-5
    return grid[keep], probs[keep]


def heatmap_batch(heatmaps: list[tuple[np.ndarray, np.ndarray]]) -> HeatmapBatch:
    """The HeatmapBatch of (goals, probs) heatmaps with sample ids s0, s1, ..."""
    return HeatmapBatch.from_heatmaps([f"s{b}" for b in range(len(heatmaps))], heatmaps)


def rewrite_shard(path: Path, table: pa.Table) -> None:
    """Replace the committed shard `path` by `table` as a writer would have (run stamp kept, its record and
    manifest entry updated): data its stage vouches for, whatever it holds (what an older version could write)."""
    stamp = {k: v for k, v in (pq.ParquetFile(path).metadata.metadata or {}).items() if k != b"ARROW:schema"}
    pq.write_table(table.replace_schema_metadata({**stamp, **(table.schema.metadata or {})}), path)
    record = ShardRecord(path.name, pq.ParquetFile(path).metadata.num_rows, path.stat().st_size,
                         schema_fingerprint(pq.read_schema(path)), file_content_hash(path))  # fmt: skip
    write_json_atomic(shard_record_path(path.parent, path.name), record.to_json())
    manifest = read_manifest(path.parent)
    if manifest is not None and isinstance(manifest.get("shards"), list):
        old = dict(manifest)
        manifest["shards"] = [
            {**e, **record.to_json()} if e.get("name") == path.name else e for e in manifest["shards"]
        ]
        _replace_manifest(path.parent, old, manifest)


def _replace_manifest(stage_dir: Path, old: dict, new: dict) -> None:
    """Write `new` over `old` and make the stages made from it (siblings naming its hash upstream) follow."""
    write_json_atomic(stage_dir / MANIFEST_FILE, new)
    before, after = manifest_hash(old), manifest_hash(new)
    for sibling in stage_dir.parent.iterdir():
        found = read_manifest(sibling) if (sibling / MANIFEST_FILE).exists() else None
        if found is not None and (found.get("upstream") or {}).get(old.get("stage")) == before:
            _replace_manifest(sibling, found, {**found, "upstream": {**found["upstream"], old["stage"]: after}})


def write_stage(stage_dir: Path, stage: Stage, tables: list[pa.Table], **manifest: object) -> None:
    """A complete stage folder of `tables` (one shard each) with records and a manifest that vouch for them;
    an existing stage's shards are replaced and its manifest kept (its counts and shard list updated)."""
    stage_dir.mkdir(parents=True, exist_ok=True)
    for path in stage_dir.glob("part-*.parquet"):
        path.unlink()
    entries = []
    for index, table in enumerate(tables):
        path = stage_dir / f"part-{index:05d}.parquet"
        with ShardWriter(path, table.schema) as writer:
            writer.write(table)
            record = writer.commit(None, shard_record_path(stage_dir, path.name))
        entries.append({**record.to_json(), "inputs": table.num_rows})
    old = read_manifest(stage_dir) if (stage_dir / MANIFEST_FILE).exists() else None
    base = old or {"stage": stage.name, "schema_version": stage.schema_version, "complete": True}
    counts = {**(base.get("counts") or {}), "rows": sum(t.num_rows for t in tables), "shards": len(tables)}
    new = {**base, **manifest, "shards": entries, "counts": counts}
    _replace_manifest(stage_dir, old or new, new)


def poison_first_shard(work: Path) -> str:
    """Put inf into the agent vectors of the first sample of the first vectors shard (data an older version
    could write); returns that sample's id."""
    shard = sorted(WorkDir(work).vectors.glob("part-*.parquet"))[0]
    table = pq.read_table(shard)
    vectors = table.column(VS.AGENT_VECTORS).to_pylist()
    vectors[0][0][0] = float("inf")
    column = pa.array(vectors, type=VS.ARROW_SCHEMA.field(VS.AGENT_VECTORS).type)
    index = table.schema.get_field_index(VS.AGENT_VECTORS)
    rewrite_shard(shard, table.set_column(index, VS.AGENT_VECTORS, column))
    return str(table.column(VS.SAMPLE_ID)[0].as_py())
