"""`dtnt predict`: WORK_DIR/vectors + goals -> predictions.parquet, end to end.

Per batch: stage 1 (one encoder pass) gives the lane-filtered heatmap; a selector (predict/selectors.py)
picks K goals; stage 1's completion head completes a trajectory to each goal from the same encoding; by default
each trajectory's last point is then set to its goal, as the authors' decoder does (`endpoint="goal"`;
`"raw"` keeps the completion's own last point; the file's metadata records which, ENDPOINT_KEY); the
trajectories and goals go to the world frame (vectors.frame.to_world, each sample's origin and theta).
Samples without any goal candidate are left out (`dtnt evaluate` counts them as unpredicted). Each vectors
shard is one task on an executor (runner/executor.py: local processes or a dask cluster; every worker loads the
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
from dtnt_pipeline.model.batch import Stage1Batch, collate
from dtnt_pipeline.model.context import Context
from dtnt_pipeline.model.inference import heatmap_tensors
from dtnt_pipeline.model.precision import autocast, parse_precision
from dtnt_pipeline.model.setpred_checkpoint import LoadedPredictor, load_predictor
from dtnt_pipeline.optimize.settings import cell_cutoff
from dtnt_pipeline.predict.check_predictions import check_values
from dtnt_pipeline.predict.selectors import SELECTORS, Selector, select_goals
from dtnt_pipeline.runner.errors_log import ErrorRecord
from dtnt_pipeline.runner.execution import execution_field
from dtnt_pipeline.runner.executor import LocalExecutor
from dtnt_pipeline.runner.fingerprint import with_fingerprint
from dtnt_pipeline.runner.options import DEFAULTS, RunOptions
from dtnt_pipeline.runner.shards import ShardOutput, ShardTask, StageResult
from dtnt_pipeline.runner.stage import StageRun, run_stage
from dtnt_pipeline.runner.stage_reader import read_shard
from dtnt_pipeline.runtime.device import resolve_device, threads_per_worker, torch_threads
from dtnt_pipeline.schemas import predictions as P
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.vectors.frame import to_world
from dtnt_pipeline.workdir import PREDICTION_SHARDS, VECTORS, WorkDir, check_output_path

META_COLUMNS = [vs.SAMPLE_ID, vs.SCENARIO_ID, vs.TARGET_TRACK_ID, vs.ORIGIN_X_M, vs.ORIGIN_Y_M, vs.THETA_RAD]
MIN_PROB = 1e-5
ENDPOINTS = ("goal", "raw")  # the trajectories' last point: the goal (the authors' decoder) or the completion's
ENDPOINT_KEY = b"dtnt.trajectory_endpoint"  # the predictions file's metadata: which of ENDPOINTS wrote it
SHARDS_SUFFIX = ".shards"  # predictions.parquet.shards/: the shard folder a run resumes from (`shards_dir`)


@dataclass(frozen=True)
class PredictConfig:
    """`dtnt predict` settings: the selector (see predict/selectors.Selector), batch size, device, the
    forward passes' precision (model/precision.py) and the trajectories' last point (one of ENDPOINTS)."""

    selector: Selector = field(default_factory=lambda: Selector("setpred"))
    batch_size: int = 64
    device: str = execution_field("auto")  # not hashed into the shard folder's manifest: a run resumes anywhere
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


def checkpoint_k(checkpoint: Path) -> int:
    """The K a checkpoint predicts by default (the set predictor's, else 6: `dtnt predict`'s --k default), read on
    the CPU; StageError when the file is not a model.pt."""
    return Predictor.load(Path(checkpoint), resolve_device("cpu")).default_k()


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
class PredictStageConfig:
    """What the shards of one `dtnt predict` run are made with (hashed into the shard folder's manifest: the
    checkpoint by content hash; threads_per_worker, like `PredictConfig.device`, is execution-only)."""

    data_dir: str
    checkpoint: str
    checkpoint_sha256: str
    predict: PredictConfig
    threads_per_worker: int = execution_field(0)


@dataclass(frozen=True)
class PredictResult:
    """A finished `dtnt predict`: the predictions file (None while other jobs of a --num-shards split are still
    running), its rows, the samples read, those without goal candidates (left out, each a warning in the shard
    folder's error log), the trajectories' endpoint, the seconds spent and the shard folder's run (`stage`).
    The counts are the file's (every job's); for a job whose siblings are still running, that job's own."""

    path: Path | None
    rows: int
    samples: int
    skipped: int
    endpoint: str
    elapsed_s: float
    stage: StageResult

    @property
    def ms_per_sample(self) -> float:
        """Milliseconds per sample read (stage 1, selection, completion and writing; not loading the model)."""
        return 1000.0 * self.elapsed_s / max(self.samples, 1)

    @property
    def complete(self) -> bool:
        """Whether the predictions file is written (False for a job whose sibling jobs are not all done)."""
        return self.path is not None


def shards_dir(out_path: Path) -> Path:
    """The stage folder of `out_path`'s shards (`predictions.parquet.shards/`: manifest, error log, one shard
    per vectors shard), from which a run resumes and the predictions file is assembled."""
    return Path(out_path).with_name(Path(out_path).name + SHARDS_SUFFIX)


@functools.lru_cache(maxsize=2)
def _worker_predictor(checkpoint: str, sha256: str, device: str, min_prob: float, precision: str = "fp32") -> Predictor:
    del sha256  # part of the cache key: a replaced checkpoint is loaded again
    predictor = Predictor.load(Path(checkpoint), resolve_device(device), min_prob)
    predictor.precision = parse_precision(precision)
    return predictor


def _no_goals(path: Path, sample_ids: list[str]) -> list[ErrorRecord]:
    """A warning for each sample left out for want of goal candidates (`dtnt evaluate` counts it unpredicted)."""
    return [ErrorRecord(stage=P.STAGE, path=str(path), kind="no_goals", sample_id=sid, skipped=False,
                        reason=f"sample {sid} has no goal candidates: not predicted (dtnt evaluate counts it as "
                        "unpredicted)") for sid in sample_ids]  # fmt: skip


def predict_shard(task: ShardTask) -> ShardOutput:
    """Predictions of one vectors shard (a top-level function, so executors can ship it to worker processes)."""
    stage: PredictStageConfig = task.config
    config = stage.predict
    work = WorkDir(stage.data_dir)
    with torch_threads(stage.threads_per_worker):
        cutoff = cell_cutoff(config.min_prob, config.selector.objective.cell_size_m)
        predictor = _worker_predictor(stage.checkpoint, stage.checkpoint_sha256, config.device, cutoff,
                                      config.precision)  # fmt: skip
        model_config = predictor.stage1.config
        tables, errors, samples = [], [], 0
        for name in task.units:
            pair = (work.vectors / name, work.goals / name)
            for item in shard_batches(pair, config.batch_size, model_config.future_steps, model_config.layout):
                pred = predictor.predict_batch(item.batch, [config.selector], config.endpoint)[config.selector]
                tables.append(prediction_table(to_world_frame(pred, item.frames), item.ids, config.selector))
                predicted = set(pred.sample_ids)
                errors += _no_goals(pair[0], [s for s in item.batch.sample_ids if s not in predicted])
                samples += item.batch.num_samples
    table = pa.concat_tables(tables) if tables else P.ARROW_SCHEMA.empty_table()
    if table.num_rows:
        check_values(table, Path(task.out_dir))
    return ShardOutput(table=table, errors=errors, num_inputs=samples)


def write_predictions(stage_dir: Path, out_path: Path, schema: pa.Schema) -> int:
    """Assemble the complete shard folder `stage_dir` into the one predictions file `out_path` (atomic, in shard
    order, one shard in memory); its row count."""
    view = PREDICTION_SHARDS.open(stage_dir, P.ARROW_SCHEMA.names)
    rows = 0
    with open_atomic(Path(out_path), "wb") as sink, pq.ParquetWriter(sink, schema, compression="zstd") as writer:
        for shard in view.shards:
            table = shard.read(P.ARROW_SCHEMA.names).cast(P.ARROW_SCHEMA)
            if table.num_rows:
                writer.write_table(table)
            rows += table.num_rows
    return rows


def _stage_options(options: RunOptions, on_gpu: bool) -> tuple[RunOptions, int]:
    """(options, torch threads per worker): on a CUDA device every shard in this process, on its one loaded model
    (one GPU process per GPU, as `dtnt pseudo-label` does); local CPU workers share the cores."""
    if on_gpu:
        return dataclasses.replace(options, executor=LocalExecutor(1)), 0
    local = options.executor is None or isinstance(options.executor, LocalExecutor)
    return options, threads_per_worker(options.workers) if local and options.workers > 1 else 0


def predict(
    data_dir: Path, checkpoint: Path, out_path: Path, config: PredictConfig, options: RunOptions = DEFAULTS
) -> PredictResult:
    """Write predictions.parquet for every sample of DATA through the stage runner (runner/stage.py): one shard per
    vectors shard in `shards_dir(out_path)` (manifest, error log, resume, `options.overwrite`, workers,
    progress, --shard-index / --num-shards jobs), then the one file assembled from them.

    `options.executor`: where the shards run (default: in this process), `options.workers` local processes each
    with their share of torch threads; on a CUDA device every shard runs in this process. StageError on an
    unusable checkpoint, a dataset it cannot read, a selector it cannot serve, an unknown endpoint, an existing
    shard folder of other settings (without `options.overwrite`) or an unwritable output (or one inside a stage
    folder).
    """
    if config.endpoint not in ENDPOINTS:
        raise StageError(f"--endpoint must be one of {', '.join(ENDPOINTS)}, got {config.endpoint!r}")
    check_output_path(out_path)
    try:
        sha256 = file_sha256(Path(checkpoint))
    except OSError as exc:
        raise StageError(f"--checkpoint {checkpoint}: {exc}") from exc
    source = str(Path(checkpoint).resolve())
    spacing = lattice_spacing_m(Path(data_dir))  # the cell: the optimiser's sub-goals and the heatmap's cut-off
    on_lattice = dataclasses.replace(config.selector, objective=config.selector.objective.on_lattice(spacing))
    config = dataclasses.replace(config, selector=on_lattice)
    # the cached instance the in-process tasks use too: the checkpoint is loaded once
    predictor = _worker_predictor(source, sha256, config.device, cell_cutoff(config.min_prob, spacing),
                                  config.precision)  # fmt: skip
    check_selector(predictor, config.selector)
    info = open_data(predictor, data_dir)
    options, threads = _stage_options(options, predictor.device.type == "cuda")
    stage_config = PredictStageConfig(str(Path(data_dir).resolve()), source, sha256, config, threads)
    run = StageRun(stage=P.STAGE, schema_version=P.SCHEMA_VERSION, out_dir=shards_dir(out_path),
                   units=[vectors.name for vectors, _ in info.pairs], process=predict_shard, config=stage_config,
                   schema=P.ARROW_SCHEMA, shard_size=1, input_fingerprint=f"{info.hashes}|{sha256}",
                   upstream=dict(info.hashes), shard_index=options.shard_index,
                   num_shards=options.num_shards)  # fmt: skip
    start = time.perf_counter()  # as before the runner: the shards and the file, not the checks and the loading
    stage = run_stage(run, options)
    if not stage.complete:  # this job's counts; the last job of the split writes the file
        return PredictResult(None, stage.num_rows, stage.num_inputs, stage.num_inputs - stage.num_rows,
                             config.endpoint, time.perf_counter() - start, stage)  # fmt: skip
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    schema = predictions_schema(info.hashes[VECTORS.name], config.endpoint)
    rows = write_predictions(run.out_dir, Path(out_path), schema)
    samples = int(PREDICTION_SHARDS.require(run.out_dir)["counts"]["inputs"])  # every job's, for a split run
    return PredictResult(Path(out_path), rows, samples, samples - rows, config.endpoint,
                         time.perf_counter() - start, stage)  # fmt: skip
