"""Streaming stage-1 data: (vectors shard, goals shard) pairs joined by sample_id, shuffled, collated.

Memory is bounded by the shuffle buffer (a few shards), never by the dataset: shards are read one at a time.
Per epoch the shard order is permuted with numpy.random.default_rng((seed, epoch)); rows are permuted within
a buffer of at least `buffer_rows` rows; each loader worker reads a disjoint share of the shards. In a
data-parallel run (runtime/distributed.py) every rank reads the same global batches and collates its own slice.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from dtnt_pipeline.dataset.time_base import check_time_base, data_time_base
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.model.batch import GOAL_COLUMNS, VECTOR_COLUMNS, Stage1Batch, collate
from dtnt_pipeline.model.features import FeatureLayout
from dtnt_pipeline.runner.manifest import manifest_hash
from dtnt_pipeline.runner.stage_reader import StageView, read_shard
from dtnt_pipeline.runtime.distributed import SINGLE, DistContext, rank_slices
from dtnt_pipeline.schemas import goals as gs
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.workdir import GOALS, VECTORS, WorkDir

VECTORS_DIR = VECTORS.name
GOALS_DIR = GOALS.name
# vectors columns read beside the model's: the future length, predict's frames and ids, the time base
READER_COLUMNS = [vs.TARGET_FUTURE, vs.ORIGIN_X_M, vs.ORIGIN_Y_M, vs.THETA_RAD, vs.SCENARIO_ID, vs.TARGET_TRACK_ID,
                  vs.DATASET, vs.NUM_OBSERVED_STEPS, vs.DT_S]  # fmt: skip


@dataclass(frozen=True)
class DatasetInfo:
    """A work directory's stage-1 inputs: shard pairs, manifest hashes, row count and future length."""

    data_dir: Path
    pairs: tuple[tuple[Path, Path], ...]
    hashes: dict[str, str]
    num_rows: int
    future_steps: int
    time_base: dict[str, Any]  # dataset.time_base.data_time_base of the vectors


def _pairs(vectors_view: StageView, goals_view: StageView) -> tuple[tuple[Path, Path], ...]:
    vectors = {s.name: s.path for s in vectors_view.shards}
    goals = {s.name: s.path for s in goals_view.shards}
    if set(vectors) != set(goals):
        raise StageError(
            f"{goals_view.stage_dir} and {vectors_view.stage_dir} hold different shards ({len(goals)} vs "
            f"{len(vectors)}): re-run `{GOALS.command}` with --overwrite on this vectors output"
        )
    return tuple((vectors[name], goals[name]) for name in sorted(vectors))


def open_dataset(data_dir: Path) -> DatasetInfo:
    """Check DATA/vectors and DATA/goals (complete, current schema versions, goals made from these vectors).

    Raises StageError naming what is wrong.
    """
    data_dir = Path(data_dir)
    vectors_dir, goals_dir = WorkDir(data_dir).vectors, WorkDir(data_dir).goals
    vectors_view = VECTORS.open(vectors_dir, [*VECTOR_COLUMNS, *READER_COLUMNS])
    goals_view = GOALS.open(goals_dir, GOAL_COLUMNS)
    vectors, goals = vectors_view.manifest, goals_view.manifest
    hashes = {VECTORS_DIR: manifest_hash(vectors), GOALS_DIR: manifest_hash(goals)}
    upstream = goals.get("upstream", {}).get(vs.STAGE)
    if upstream is not None and upstream != hashes[VECTORS_DIR]:
        raise StageError(
            f"{goals_dir} was sampled from a different vectors output (manifest {upstream}, "
            f"{vectors_dir} is {hashes[VECTORS_DIR]}): re-run 'sample-goals' with --overwrite"
        )
    pairs = _pairs(vectors_view, goals_view)
    rows = int(goals.get("counts", {}).get("rows", 0))
    base = data_time_base(vectors_dir)  # every sample's: a mixture of time bases is refused here
    return DatasetInfo(data_dir, pairs, hashes, rows, int(base["future_steps"]), base)


def check_dataset(meta: dict[str, Any], data_dir: Path, *, same_data: bool = False) -> DatasetInfo:
    """Refuse (StageError) a dataset a checkpoint cannot read; returns the dataset's info.

    meta: a checkpoint payload (see model.inference.read_checkpoint). Schema versions must match the
    checkpoint's; with `same_data` the manifests must be the ones it was trained on (resume, pseudo-labels).
    """
    stored = meta.get("schema_versions", {})
    current = {VECTORS.name: VECTORS.schema_version, GOALS.name: GOALS.schema_version}
    for stage, version in current.items():
        if stored.get(stage) != version:
            raise StageError(
                f"the checkpoint was trained on {stage} schema version {stored.get(stage)}, this code reads "
                f"version {version}: re-run the stages and retrain"
            )
    info = open_dataset(data_dir)
    check_time_base(meta, Path(data_dir), info.time_base)
    future = int(meta["model_config"]["future_steps"])
    if info.future_steps > future:
        raise StageError(
            f"{data_dir} has futures of {info.future_steps} steps, the model predicts {future}: "
            "it was trained on another dataset"
        )
    trained = meta.get("data_hashes", {})
    if same_data and trained != info.hashes:
        raise StageError(
            f"{data_dir} is not the dataset the checkpoint was trained on (manifest hashes {info.hashes} vs {trained})"
        )
    return info


def read_pair(vectors_shard: Path, goals_shard: Path) -> tuple[pa.Table, pa.Table]:
    """The rows of a shard pair present in both, in the vectors shard's order (goals joined by sample_id)."""
    vectors = read_shard(vectors_shard, VECTOR_COLUMNS, command=VECTORS.command)
    goals = read_shard(goals_shard, GOAL_COLUMNS, command=GOALS.command)
    where = pc.index_in(vectors.column(vs.SAMPLE_ID), value_set=goals.column(gs.SAMPLE_ID))
    present = pc.is_valid(where)
    vectors = vectors.filter(present)
    return vectors, goals.take(pc.drop_null(where))


class Stage1Stream(IterableDataset):
    """Yields Stage1Batch objects; call `set_epoch` before iterating for a new shuffle."""

    def __init__(
        self,
        pairs: tuple[tuple[Path, Path], ...],
        batch_size: int,
        future_steps: int,
        layout: FeatureLayout,
        *,
        seed: int = 0,
        shuffle: bool = True,
        buffer_rows: int = 1024,
        dist: DistContext = SINGLE,
        goal_chunks: tuple[int, int] | None = None,
    ) -> None:
        """Batches of `batch_size` rows (global batches; this rank's slice of each when `dist` has several ranks).

        With `shuffle` (training) a global batch smaller than the number of ranks is dropped so every rank takes
        the same number of steps; without it (evaluation) every sample is yielded once over all ranks.
        goal_chunks: the model's (goal_chunk, goal_key_buckets), to collate each batch with its goal layout.
        """
        super().__init__()
        self.pairs, self.batch_size, self.future_steps = pairs, batch_size, future_steps
        self.layout, self.seed, self.shuffle, self.buffer_rows = layout, seed, shuffle, buffer_rows
        self.dist, self.goal_chunks = dist, goal_chunks
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Select the shuffle of epoch `epoch` (0-based)."""
        self.epoch = epoch

    def _my_pairs(self, rng: np.random.Generator) -> list[tuple[Path, Path]]:
        order = rng.permutation(len(self.pairs)) if self.shuffle else np.arange(len(self.pairs))
        info = get_worker_info()
        share = order if info is None else order[info.id :: info.num_workers]
        return [self.pairs[i] for i in share]

    def __iter__(self) -> Iterator[Stage1Batch]:
        info = get_worker_info()
        worker = 0 if info is None else info.id
        shard_rng = np.random.default_rng((self.seed, self.epoch))
        row_rng = np.random.default_rng((self.seed, self.epoch, worker + 1))
        tables = (read_pair(v, g) for v, g in self._my_pairs(shard_rng))
        batches = buffered_batches(tables, self.batch_size, self.buffer_rows, row_rng if self.shuffle else None)
        for vectors, goals in rank_slices(batches, self.dist, training=self.shuffle):
            yield collate(vectors, goals, self.future_steps, self.layout, self.goal_chunks)


def _merge(held: list[tuple[pa.Table, pa.Table]]) -> tuple[pa.Table, pa.Table]:
    return pa.concat_tables([v for v, _ in held]), pa.concat_tables([g for _, g in held])


def buffered_batches(
    tables: Iterator[tuple[pa.Table, pa.Table]],
    batch_size: int,
    buffer_rows: int,
    rng: np.random.Generator | None,
) -> Iterator[tuple[pa.Table, pa.Table]]:
    """Batches of row-aligned (vectors, goals) tables, rows permuted within buffers (in order if rng is None).

    Leftover rows of a buffer (fewer than batch_size) join the next one; the last batch may be short.
    """
    held: list[tuple[pa.Table, pa.Table]] = []
    rows = 0
    for pair in tables:
        held.append(pair)
        rows += pair[0].num_rows
        if rows < max(buffer_rows, batch_size):
            continue
        vectors, goals = _merge(held)
        order = rng.permutation(rows) if rng is not None else np.arange(rows)
        full = rows - rows % batch_size
        for start in range(0, full, batch_size):
            yield (
                vectors.take(order[start : start + batch_size]),
                goals.take(order[start : start + batch_size]),
            )
        held, rows = [(vectors.take(order[full:]), goals.take(order[full:]))], rows - full
    if rows:
        vectors, goals = _merge(held)
        order = rng.permutation(rows) if rng is not None else np.arange(rows)
        for start in range(0, rows, batch_size):
            yield (
                vectors.take(order[start : start + batch_size]),
                goals.take(order[start : start + batch_size]),
            )


def _identity(batch: Any) -> Any:
    return batch


def make_loader(stream: Stage1Stream, workers: int = 0, pin_memory: bool = False) -> DataLoader:
    """A DataLoader over `stream` with `workers` processes (0: in the calling process); pin_memory: batches in
    page-locked memory (for non-blocking copies to a GPU)."""
    return DataLoader(
        stream,
        batch_size=None,
        num_workers=workers,
        collate_fn=_identity,
        persistent_workers=False,
        prefetch_factor=2 if workers else None,
        pin_memory=pin_memory,
    )


def ordered_batches(
    info: DatasetInfo,
    batch_size: int,
    layout: FeatureLayout,
    future_steps: int,
    workers: int = 0,
    dist: DistContext = SINGLE,
    goal_chunks: tuple[int, int] | None = None,
    pin_memory: bool = False,
) -> DataLoader:
    """Every sample once (for validation, pseudo-labels and prediction; over all ranks of `dist`).

    In shard and row order with 0 workers; batches of different workers interleave otherwise (use the batches'
    sample_ids). goal_chunks, pin_memory: see Stage1Stream and make_loader.
    """
    stream = Stage1Stream(
        info.pairs, batch_size, future_steps, layout, shuffle=False, buffer_rows=batch_size, dist=dist,
        goal_chunks=goal_chunks,
    )  # fmt: skip
    return make_loader(stream, workers, pin_memory)
