"""`dtnt predict`: WORK_DIR/vectors + goals -> predictions.parquet, end to end.

Per batch: stage 1 (one encoder pass) gives the lane-filtered heatmap; a selector (predict/selectors.py)
picks K goals; stage 1's completion head completes a trajectory to each goal from the same encoding; by default
each trajectory's last point is then set to its goal, as the authors' decoder does (`endpoint="goal"`;
`"raw"` keeps the completion's own last point; the file's metadata records which, ENDPOINT_KEY); the
trajectories and goals go to the world frame (vectors.frame.to_world, each sample's origin and theta).
Samples without any goal candidate are left out (`dtnt evaluate` counts them as unpredicted). Each vectors
shard is one task on an executor (io/executor.py: local processes or a dask cluster; every worker loads the
checkpoint once); the results are written in shard order, atomically, so the output does not depend on the
executor or the number of workers.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch

from dtnt_pipeline.bounds import check_fields
from dtnt_pipeline.dataset.pairs import DatasetInfo, check_dataset, read_pair
from dtnt_pipeline.dataset.stage1_heatmaps import build_heatmaps
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.heatmap import HeatmapBatch
from dtnt_pipeline.goals.spacing import lattice_spacing_m
from dtnt_pipeline.hashing import file_sha256
from dtnt_pipeline.io.atomic import open_atomic
from dtnt_pipeline.io.executor import Executor, LocalExecutor
from dtnt_pipeline.io.fingerprint import with_fingerprint
from dtnt_pipeline.io.progress import progress_bar
from dtnt_pipeline.io.stage_reader import read_shard
from dtnt_pipeline.model.batch import Stage1Batch, collate
from dtnt_pipeline.model.context import Context
from dtnt_pipeline.model.inference import heatmap_tensors
from dtnt_pipeline.model.precision import autocast, parse_precision
from dtnt_pipeline.model.setpred_checkpoint import LoadedPredictor, load_predictor
from dtnt_pipeline.optimize.settings import cell_cutoff
from dtnt_pipeline.predict.check_predictions import check_values
from dtnt_pipeline.predict.selectors import SELECTORS, Selector, select_goals
from dtnt_pipeline.runtime.device import resolve_device, torch_threads
from dtnt_pipeline.schemas import predictions as P
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.vectors.frame import to_world
from dtnt_pipeline.workdir import VECTORS, check_output_path

META_COLUMNS = [vs.SAMPLE_ID, vs.SCENARIO_ID, vs.TARGET_TRACK_ID, vs.ORIGIN_X_M, vs.ORIGIN_Y_M, vs.THETA_RAD]
MIN_PROB = 1e-5
ENDPOINTS = ("goal", "raw")  # the trajectories' last point: the goal (the authors' decoder) or the completion's
ENDPOINT_KEY = b"dtnt.trajectory_endpoint"  # the predictions file's metadata: which of ENDPOINTS wrote it


@dataclass(frozen=True)
class PredictConfig:
    """`dtnt predict` settings: the selector (see predict/selectors.Selector), batch size, device, the
    forward passes' precision (model/precision.py) and the trajectories' last point (one of ENDPOINTS)."""

    selector: Selector = field(default_factory=lambda: Selector("setpred"))
    batch_size: int = 64
    device: str = "auto"
    min_prob: float = MIN_PROB  # per 1 m^2: the heatmap's cells below min_prob * spacing**2 are left out
    precision: str = "fp32"
    endpoint: str = "goal"

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class BatchPrediction:
    """One batch's output: trajectories (B, K, T, 2) and goals (B, K, 2) metres, probs (B, K); select_s: the
    seconds the selector and the completion took for the whole batch."""

    sample_ids: list[str]
    trajectories: np.ndarray
    goals: np.ndarray
    probs: np.ndarray
    select_s: float = 0.0


def end_at_goals(pred: BatchPrediction) -> BatchPrediction:
    """`pred` with each trajectory's last point replaced by its goal (the frame `pred` is in; `dtnt predict`
    does it in the normalised frame, before the world transform, as the authors' decoder does)."""
    paths = pred.trajectories.copy()
    paths[:, :, -1, :] = pred.goals
    return BatchPrediction(pred.sample_ids, paths, pred.goals, pred.probs, pred.select_s)


def with_endpoint(pred: BatchPrediction, endpoint: str) -> BatchPrediction:
    """`pred` ending at its goals ("goal") or as completed ("raw"); ValueError for another endpoint."""
    if endpoint not in ENDPOINTS:
        raise ValueError(f"endpoint must be one of {ENDPOINTS}, got {endpoint!r}")
    return end_at_goals(pred) if endpoint == "goal" else pred


def predictions_schema(fingerprint: str, endpoint: str) -> pa.Schema:
    """The predictions file's Arrow schema with the data fingerprint and the trajectories' endpoint recorded."""
    schema = with_fingerprint(P.ARROW_SCHEMA, fingerprint)
    return schema.with_metadata({**(schema.metadata or {}), ENDPOINT_KEY: endpoint.encode()})


def file_endpoint(path: Path) -> str | None:
    """The endpoint a predictions file records (None: not written by `dtnt predict`, or before issue 25)."""
    value = (pq.read_schema(path).metadata or {}).get(ENDPOINT_KEY)
    return value.decode() if value is not None else None


class Predictor:
    """Stage 1 + a goal selector + completion, batched (load with `Predictor.load`)."""

    def __init__(
        self, loaded: LoadedPredictor, device: torch.device, min_prob: float = MIN_PROB, precision: str = "fp32"
    ) -> None:
        self.loaded, self.device, self.min_prob = loaded, device, min_prob
        self.precision = parse_precision(precision)
        self.stage1 = loaded.stage1.to(device).eval()
        self.setpred = loaded.setpred.to(device).eval() if loaded.setpred is not None else None

    @classmethod
    def load(cls, checkpoint: Path, device: torch.device, min_prob: float = MIN_PROB) -> Predictor:
        """From a set-predictor model.pt or a stage-1 checkpoint; StageError when it is neither."""
        try:
            return cls(load_predictor(checkpoint, device), device, min_prob)
        except (OSError, ValueError, RuntimeError, KeyError, TypeError, AttributeError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise StageError(f"--checkpoint {checkpoint}: {first}") from exc

    def default_k(self) -> int:
        """The set predictor's K, else 6."""
        return self.setpred.config.k if self.setpred is not None else 6

    def heatmaps(self, batch: Stage1Batch) -> tuple[Context, HeatmapBatch]:
        """(encoder context, heatmaps) of a batch on this predictor's device: the cells the heatmaps stage stores
        (`dataset.stage1_heatmaps.build_heatmaps`; cut-off `min_prob`, already scaled by the cell area)."""
        with torch.no_grad():
            ctx = self.stage1.encode(batch)
            probs = heatmap_tensors(self.stage1, batch, ctx).probs
        return ctx, build_heatmaps(batch, probs, self.min_prob)

    def complete(self, ctx: Context, goals: torch.Tensor) -> torch.Tensor:
        """(B, K, T, 2) trajectories (metres, normalised frame) to goals (B, K, 2)."""
        with torch.no_grad():
            return self.stage1.complete(ctx, goals)

    def predict_batch(
        self, batch: Stage1Batch, selectors: list[Selector], endpoint: str = "goal"
    ) -> dict[Selector, BatchPrediction]:
        """Normalised-frame predictions of each selector for one batch (one stage-1 pass shared by all), ending at
        their goals or as completed (`endpoint`, see `with_endpoint`).

        Samples without goal candidates are dropped from the outputs.
        """
        batch = batch.to(self.device)
        has = (batch.goal_offsets.diff() > 0).cpu().numpy()
        with autocast(self.device, self.precision):
            ctx, heat = self.heatmaps(batch)
        ids = [s for s, h in zip(batch.sample_ids, has, strict=True) if h]
        out = {}
        for selector in selectors:
            start = time.perf_counter()
            with autocast(self.device, self.precision):
                goals, probs = select_goals(heat, selector, self.setpred)
                paths = self.complete(ctx, goals.float())
            host_paths, host_goals, host_probs = (t.float().cpu().numpy().astype(np.float64)[has]
                                                  for t in (paths, goals, probs))  # fmt: skip
            pred = BatchPrediction(ids, host_paths, host_goals, host_probs, time.perf_counter() - start)
            out[selector] = with_endpoint(pred, endpoint)
        return out


def to_world_frame(pred: BatchPrediction, meta: dict[str, tuple[float, float, float]]) -> BatchPrediction:
    """`pred` with trajectories and goals moved to the world frame of each sample (origin x, y, theta)."""
    paths, goals = np.empty_like(pred.trajectories), np.empty_like(pred.goals)
    for b, sid in enumerate(pred.sample_ids):
        x, y, theta = meta[sid]
        paths[b], goals[b] = to_world(pred.trajectories[b], x, y, theta), to_world(pred.goals[b], x, y, theta)
    return BatchPrediction(pred.sample_ids, paths, goals, pred.probs, pred.select_s)


@dataclass
class ShardBatch:
    """A collated batch and the identity / frame of its samples (sample_id -> values)."""

    batch: Stage1Batch
    frames: dict[str, tuple[float, float, float]]
    ids: dict[str, tuple[str, str]]


def _shard_meta(vectors_shard: Path, sample_ids: pa.ChunkedArray) -> pa.Table:
    meta = read_shard(vectors_shard, META_COLUMNS, command=VECTORS.command)
    return meta.take(pc.index_in(sample_ids, value_set=meta.column(vs.SAMPLE_ID)))


def shard_batches(pair: tuple[Path, Path], batch_size: int, future_steps: int, layout: Any) -> Iterator[ShardBatch]:
    """The samples of one (vectors, goals) shard pair in row order, in batches (memory: one shard)."""
    vectors_shard, goals_shard = pair
    vectors, goals = read_pair(vectors_shard, goals_shard)
    meta = _shard_meta(vectors_shard, vectors.column(vs.SAMPLE_ID)).to_pydict()
    for start in range(0, vectors.num_rows, batch_size):
        part = slice(start, start + batch_size)
        ids = meta[vs.SAMPLE_ID][part]
        frames = dict(zip(ids, zip(meta[vs.ORIGIN_X_M][part], meta[vs.ORIGIN_Y_M][part],
                                   meta[vs.THETA_RAD][part], strict=True), strict=True))  # fmt: skip
        names = dict(zip(ids, zip(meta[vs.SCENARIO_ID][part], meta[vs.TARGET_TRACK_ID][part], strict=True),
                         strict=True))  # fmt: skip
        batch = collate(vectors.slice(start, batch_size), goals.slice(start, batch_size), future_steps, layout)
        yield ShardBatch(batch, frames, names)


def iter_batches(info: DatasetInfo, batch_size: int, future_steps: int, layout: Any) -> Iterator[ShardBatch]:
    """Every sample once, in shard and row order, in batches that never cross a shard (memory: one shard)."""
    for pair in info.pairs:
        yield from shard_batches(pair, batch_size, future_steps, layout)


def prediction_table(pred: BatchPrediction, ids: dict[str, tuple[str, str]], selector: Selector) -> pa.Table:
    """The fixed predictions columns (schemas.predictions) of one world-frame batch; selector column: the plain
    method name (setpred, optimize, nms), which `dtnt plot --compare` uses for its panels."""
    return P.predictions_table(
        pred.sample_ids, [ids[s][0] for s in pred.sample_ids], [ids[s][1] for s in pred.sample_ids],
        list(pred.trajectories), list(pred.probs), list(pred.goals), selector.name,
    )  # fmt: skip


def open_data(predictor: Predictor, data_dir: Path) -> DatasetInfo:
    """The work directory's stage-1 inputs, checked against the stage-1 checkpoint (StageError)."""
    return check_dataset(predictor.loaded.stage1_meta, data_dir)


def check_selector(predictor: Predictor, selector: Selector) -> None:
    """StageError for a selector the checkpoint cannot serve (setpred without a set predictor, another K)."""
    if selector.name not in SELECTORS:
        raise StageError(f"--selector must be one of {SELECTORS}, got {selector.name!r}")
    if selector.name != "setpred":
        return
    if predictor.setpred is None:
        raise StageError("--selector setpred needs a set-predictor checkpoint (train-setpred's model.pt)")
    if selector.k != predictor.setpred.config.k:
        raise StageError(f"the set predictor predicts K={predictor.setpred.config.k} goals, --k is {selector.k}")


@dataclass(frozen=True)
class PredictTask:
    """One shard of `dtnt predict` for an executor: its position, shard pair, checkpoint and settings.

    threads: torch threads in the worker (0: leave the process's setting).
    """

    index: int
    vectors_shard: str
    goals_shard: str
    checkpoint: str
    checkpoint_sha256: str
    config: PredictConfig
    threads: int = 0


@dataclass(frozen=True)
class ShardPredictions:
    """A task's result: its index, its prediction rows (schemas.predictions) and how many samples it read."""

    index: int
    table: pa.Table
    samples: int


@functools.lru_cache(maxsize=2)
def _worker_predictor(checkpoint: str, sha256: str, device: str, min_prob: float, precision: str = "fp32") -> Predictor:
    del sha256  # part of the cache key: a replaced checkpoint is loaded again
    predictor = Predictor.load(Path(checkpoint), resolve_device(device), min_prob)
    predictor.precision = parse_precision(precision)
    return predictor


def predict_shard(task: PredictTask) -> ShardPredictions:
    """Predictions of one shard (a top-level function, so executors can ship it to worker processes)."""
    with torch_threads(task.threads):
        config = task.config
        cutoff = cell_cutoff(config.min_prob, config.selector.objective.cell_size_m)
        predictor = _worker_predictor(task.checkpoint, task.checkpoint_sha256, config.device, cutoff,
                                      config.precision)  # fmt: skip
        model_config = predictor.stage1.config
        tables, samples = [], 0
        pair = (Path(task.vectors_shard), Path(task.goals_shard))
        for item in shard_batches(pair, config.batch_size, model_config.future_steps, model_config.layout):
            pred = predictor.predict_batch(item.batch, [config.selector], config.endpoint)[config.selector]
            tables.append(prediction_table(to_world_frame(pred, item.frames), item.ids, config.selector))
            samples += item.batch.num_samples
    table = pa.concat_tables(tables) if tables else P.ARROW_SCHEMA.empty_table()
    return ShardPredictions(task.index, table, samples)


def in_shard_order(results: Iterator[ShardPredictions]) -> Iterator[ShardPredictions]:
    """`results` (any order, indices 0 .. n-1) re-ordered by index; holds only the ones that came early."""
    waiting: dict[int, ShardPredictions] = {}
    expected = 0
    for result in results:
        waiting[result.index] = result
        while expected in waiting:
            yield waiting.pop(expected)
            expected += 1


def predict(
    data_dir: Path,
    checkpoint: Path,
    out_path: Path,
    config: PredictConfig,
    *,
    executor: Executor | None = None,
    threads_per_worker: int = 0,
    progress: bool | None = None,
) -> dict[str, Any]:
    """Write predictions.parquet for every sample of DATA; returns counts and timings.

    executor: where the shards run (default: in this process); threads_per_worker: torch threads in each
    worker (0: unchanged). On a CUDA device every shard runs in this process, on its one loaded model (one GPU
    process per GPU, as `dtnt pseudo-label` does), whatever `executor`. StageError on an unusable checkpoint, a
    dataset it cannot read, a selector it cannot serve, an unknown endpoint or an unwritable output (or one inside
    a stage folder).
    """
    if config.endpoint not in ENDPOINTS:
        raise StageError(f"--endpoint must be one of {', '.join(ENDPOINTS)}, got {config.endpoint!r}")
    check_output_path(out_path)
    try:
        sha256 = file_sha256(Path(checkpoint))
    except OSError as exc:
        raise StageError(f"--checkpoint {checkpoint}: {exc}") from exc
    # the cached instance the in-process tasks use too: the checkpoint is loaded once
    source = str(Path(checkpoint).resolve())
    spacing = lattice_spacing_m(Path(data_dir))  # the cell: the optimiser's sub-goals and the heatmap's cut-off
    on_lattice = dataclasses.replace(config.selector, objective=config.selector.objective.on_lattice(spacing))
    config = dataclasses.replace(config, selector=on_lattice)
    cutoff = cell_cutoff(config.min_prob, spacing)
    predictor = _worker_predictor(source, sha256, config.device, cutoff, config.precision)
    check_selector(predictor, config.selector)
    info = open_data(predictor, data_dir)
    on_gpu = predictor.device.type == "cuda"
    tasks = [PredictTask(i, str(v), str(g), source, sha256, config, 0 if on_gpu else threads_per_worker)
             for i, (v, g) in enumerate(info.pairs)]  # fmt: skip
    pool = LocalExecutor(1) if on_gpu or executor is None else executor
    rows = samples = 0
    start = time.perf_counter()
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    with (
        open_atomic(Path(out_path), "wb") as sink,
        pq.ParquetWriter(
            sink, predictions_schema(info.hashes[VECTORS.name], config.endpoint), compression="zstd"
        ) as writer,
        progress_bar(info.num_rows, "predict", "sample", progress, leave=False) as bar,
    ):
        for result in in_shard_order(pool.map(predict_shard, tasks)):
            if result.table.num_rows:
                check_values(result.table, Path(out_path))
                writer.write_table(result.table)
            rows, samples = rows + result.table.num_rows, samples + result.samples
            bar.update(result.samples)
    elapsed = time.perf_counter() - start
    return {"path": str(out_path), "rows": rows, "samples": samples, "skipped": samples - rows,
            "endpoint": config.endpoint, "elapsed_s": elapsed,
            "ms_per_sample": 1000.0 * elapsed / max(samples, 1)}  # fmt: skip
