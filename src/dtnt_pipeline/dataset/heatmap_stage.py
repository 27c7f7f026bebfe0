"""The one reader of WORK/heatmaps: the stage opened and verified, its shards read, its rows as a HeatmapBatch.

train-setpred (`dataset/heatmap_sets.py`), pseudo-label's optimiser (`pseudolabel/goal_sets.py`) and the figures
(`viz/load.py`) read the heatmaps stage through these functions. No torch here (a figure reads heatmaps without
it): the batch's padded tensors are made when first used (`goals.heatmap.HeatmapBatch`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.heatmap import HeatmapBatch
from dtnt_pipeline.io.arrow import ragged
from dtnt_pipeline.runner.stage_reader import StageView, check_made_from, read_shard
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.workdir import HEATMAPS

if TYPE_CHECKING:
    import torch

HEATMAP_COLUMNS = [H.SAMPLE_ID, H.GOALS, H.PROBS]


def open_heatmap_stage(heat_dir: Path, vectors_dir: Path | None = None, *, verify_hash: bool = True) -> StageView:
    """The verified heatmaps stage in `heat_dir` (StageError when absent, incomplete or damaged); with
    `vectors_dir`, StageError too when it was made from other vectors (a folder copied in from elsewhere)."""
    view = HEATMAPS.open(Path(heat_dir), HEATMAP_COLUMNS, verify_hash=verify_hash)
    if vectors_dir is not None:
        check_made_from(view, Path(vectors_dir))
    return view


def read_heatmap_shard(path: Path) -> pa.Table:
    """The heatmap columns (sample_id, goals, probs) of one shard of a stage opened by `open_heatmap_stage`;
    StageError naming the shard when a row's goals and probs differ in length."""
    table = read_shard(path, HEATMAP_COLUMNS, command=HEATMAPS.command)
    _ragged_cells(table, path)
    return table


def _ragged_cells(table: pa.Table, source: Path | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(offsets (B + 1,), goals (G, 2), probs (G,)) of heatmap rows; StageError when a row's lengths differ."""
    offsets, goals = ragged(table.column(H.GOALS))
    prob_offsets, probs = ragged(table.column(H.PROBS))
    if not np.array_equal(offsets, prob_offsets):
        row = int(np.flatnonzero(np.diff(offsets) != np.diff(prob_offsets))[0])
        where = source if source is not None else "a heatmaps table"
        counts = f"{int(np.diff(offsets)[row])} goals but {int(np.diff(prob_offsets)[row])} probs"
        raise StageError(f"{where}: row {row} has {counts}: re-run `dtnt pseudo-label` with --overwrite")
    return offsets, goals.reshape(-1, 2), probs


def heatmap_batch(table: pa.Table, labels: torch.Tensor | None = None, source: Path | None = None) -> HeatmapBatch:
    """The HeatmapBatch of heatmap rows (sample_id, goals, probs columns), in row order; labels: the rows'
    pseudo-labels (B, K, 2) or None. StageError (naming `source`) when a row's goals and probs differ in length."""
    offsets, goals, probs = _ragged_cells(table, source)
    ids = [str(s) for s in table.column(H.SAMPLE_ID).to_pylist()]
    return HeatmapBatch(ids, offsets, goals.astype(np.float32), probs.astype(np.float32), labels=labels)
