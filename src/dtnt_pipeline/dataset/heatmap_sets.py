"""Streaming stage-2 data: WORK_DIR/heatmaps/ shards (+ WORK_DIR/pseudo_labels/), shuffled, padded batches.

Stage 2 trains from the cached heatmaps only (stage 1 never runs). Memory is bounded by the shuffle buffer.
Heatmaps with no goal are dropped (counted); with offline labels, so are samples without a pseudo-label.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import torch

from dtnt_pipeline.dataset.heatmap_stage import heatmap_batch, open_heatmap_stage, read_heatmap_shard
from dtnt_pipeline.dataset.pairs import buffered_batches
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.heatmap import HeatmapBatch, pad_ragged
from dtnt_pipeline.io.arrow import ragged
from dtnt_pipeline.runner.manifest import MANIFEST_FILE, manifest_hash
from dtnt_pipeline.runner.stage_reader import read_shard as read_stage_shard
from dtnt_pipeline.runtime.distributed import SINGLE, DistContext, rank_slices
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.schemas import pseudo_labels as PL
from dtnt_pipeline.workdir import HEATMAPS, PSEUDO_LABELS, WorkDir

HEATMAPS_DIR = HEATMAPS.name
PSEUDO_LABELS_DIR = PSEUDO_LABELS.name
LABEL_COLUMNS = [PL.SAMPLE_ID, PL.GOALS]


@dataclass(frozen=True)
class HeatmapDataset:
    """A work directory's heatmap shards, their manifest hashes and, when complete, its pseudo-label shards."""

    data_dir: Path
    shards: tuple[Path, ...]
    labels: dict[str, Path] | None
    hashes: dict[str, str]
    num_rows: int
    stage1: dict[str, object]


def open_heatmaps(data_dir: Path, *, need_labels: bool = False) -> HeatmapDataset:
    """Check DATA/heatmaps (complete, current schema) and find DATA/pseudo_labels when it is complete.

    need_labels: StageError unless DATA/pseudo_labels is there, complete and made from these heatmaps.
    """
    data_dir = Path(data_dir)
    heat_dir, label_dir = WorkDir(data_dir).heatmaps, WorkDir(data_dir).pseudo_labels
    view = open_heatmap_stage(heat_dir, WorkDir(data_dir).vectors)  # refuses one of another work directory
    manifest = view.manifest
    hashes = {HEATMAPS_DIR: manifest_hash(manifest)}
    shards = view.paths
    labels = None
    if need_labels or (label_dir / MANIFEST_FILE).exists():
        found = _label_shards(label_dir, hashes[HEATMAPS_DIR], required=need_labels)
        if found is not None:
            labels, hashes[PSEUDO_LABELS_DIR] = found
    rows = int(manifest.get("counts", {}).get("rows", 0))
    return HeatmapDataset(data_dir, shards, labels, hashes, rows, dict(manifest.get("config", {})))


def _label_shards(label_dir: Path, heatmaps_hash: str, *, required: bool) -> tuple[dict[str, Path], str] | None:
    """(name -> pseudo-label shard, manifest hash); None (or StageError when required) if unusable."""
    try:
        view = PSEUDO_LABELS.open(label_dir, LABEL_COLUMNS)
        manifest = view.manifest
    except StageError:
        if required:
            raise
        return None
    upstream = manifest.get("upstream", {}).get(H.STAGE)
    if upstream is not None and upstream != heatmaps_hash:
        if not required:
            return None
        raise StageError(
            f"{label_dir} was made from other heatmaps (manifest {upstream}, heatmaps {heatmaps_hash}): "
            "re-run 'dtnt pseudo-label' with --overwrite"
        )
    return {s.name: s.path for s in view.shards}, manifest_hash(manifest)


def read_shard(dataset: HeatmapDataset, shard: Path, *, need_labels: bool) -> tuple[pa.Table, pa.Table]:
    """(heatmaps, labels) row-aligned tables of one shard, heatmaps without goals dropped.

    labels holds sample_id and, when the dataset has pseudo-labels, their goals (K, 2) metres; with
    need_labels only samples that have a pseudo-label are kept.
    """
    heat = read_heatmap_shard(shard)
    heat = heat.filter(pc.greater(pc.list_value_length(heat.column(H.GOALS)), 0))
    path = dataset.labels.get(shard.name) if dataset.labels is not None else None
    if path is None:
        if need_labels:
            raise StageError(f"{shard.name} has no pseudo-label shard in {WorkDir(dataset.data_dir).pseudo_labels}")
        return heat, heat.select([H.SAMPLE_ID])
    labels = read_stage_shard(path, LABEL_COLUMNS, command=PSEUDO_LABELS.command)
    where = pc.index_in(heat.column(H.SAMPLE_ID), value_set=labels.column(PL.SAMPLE_ID))
    if need_labels:
        heat = heat.filter(pc.is_valid(where))
        return heat, labels.take(pc.drop_null(where))
    return heat, labels.take(where)  # null rows where a sample has no pseudo-label


def collate_heatmaps(heat: pa.Table, labels: pa.Table | None) -> HeatmapBatch:
    """A HeatmapBatch from heatmap rows and row-aligned pseudo-label rows (goals column, null allowed)."""
    label_tensor = None
    if labels is not None and PL.GOALS in labels.column_names:
        label_tensor = torch.from_numpy(_label_array(labels.column(PL.GOALS)))
    return heatmap_batch(heat, label_tensor)


def _label_array(column: pa.ChunkedArray) -> np.ndarray:
    """(B, K, 2) float32 from a pseudo-label goals column; NaN rows where the label is null or short."""
    array = column.combine_chunks()
    valid = np.asarray(array.is_valid().to_numpy(zero_copy_only=False), dtype=bool)
    offsets, values = ragged(array.fill_null(pa.scalar([], array.type)) if array.null_count else array)
    counts = np.diff(offsets)
    k = int(counts.max(initial=0))
    padded, _ = pad_ragged(offsets, values.astype(np.float32).reshape(-1, 2), fill=np.nan)
    padded[~(valid & (counts == k))] = np.nan
    return padded.reshape(len(counts), k, 2)


def heatmap_batches(
    dataset: HeatmapDataset,
    batch_size: int,
    *,
    need_labels: bool = False,
    rng: np.random.Generator | None = None,
    buffer_rows: int = 1024,
    dist: DistContext = SINGLE,
) -> Iterator[HeatmapBatch]:
    """Every usable sample once, in batches: shards in a random order and rows shuffled within a buffer when
    `rng` is given (training), in shard and row order otherwise.

    With several ranks in `dist`, this rank's slice of each global batch of `batch_size` rows; in training a
    global batch smaller than the number of ranks is dropped (every rank takes the same number of steps).
    """
    order = rng.permutation(len(dataset.shards)) if rng is not None else np.arange(len(dataset.shards))
    tables = (read_shard(dataset, dataset.shards[i], need_labels=need_labels) for i in order)
    batches = buffered_batches(tables, batch_size, buffer_rows, rng)
    for heat, labels in rank_slices(batches, dist, training=rng is not None):
        yield collate_heatmaps(heat, labels)
