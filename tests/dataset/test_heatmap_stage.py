"""dataset/heatmap_stage.py, the one reader of WORK/heatmaps: its rows against the shards read by pyarrow
directly, and the refusal of a row whose goals and probs differ in length (by every consumer that reads it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.dataset.heatmap_sets import heatmap_batches, open_heatmaps
from dtnt_pipeline.dataset.heatmap_stage import heatmap_batch, open_heatmap_stage, read_heatmap_shard
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.optimize.settings import Budget, Objective
from dtnt_pipeline.pseudolabel.goal_sets import PseudoLabelConfig, run_pseudo_labels
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.workdir import WorkDir
from tests.support import synthetic_work, write_heatmaps


def test_rows_equal_the_shards_read_directly(tmp_path: Path) -> None:
    work = synthetic_work(tmp_path / "work", 20, seed=4)
    view = open_heatmap_stage(WorkDir(work).heatmaps)
    assert len(view.paths) == 2  # 16 rows a shard
    for path in view.paths:
        raw = pq.read_table(path).to_pylist()  # the reference: pyarrow's own rows
        batch = heatmap_batch(read_heatmap_shard(path))
        assert batch.sample_ids == [r["sample_id"] for r in raw]
        for b, row in enumerate(raw):
            goals, probs = batch.heatmap(b)
            np.testing.assert_array_equal(goals, np.asarray(row["goals"], dtype=np.float32).astype(np.float64))
            np.testing.assert_array_equal(probs, np.asarray(row["probs"], dtype=np.float32).astype(np.float64))


def _mismatched(work: Path) -> Path:
    rng = np.random.default_rng(0)
    good = [(f"s{i}", rng.normal(size=(4, 2)), np.full(4, 0.25)) for i in range(3)]
    bad = ("bad", rng.normal(size=(3, 2)), np.full(4, 0.25))
    write_heatmaps(work, [good[0], bad, *good[1:]])
    return work


def test_a_row_with_more_probs_than_goals_is_refused_by_every_reader(tmp_path: Path) -> None:
    work = _mismatched(tmp_path / "work")
    shard = open_heatmap_stage(WorkDir(work).heatmaps).paths[0]
    with pytest.raises(StageError, match=r"row 1 has 3 goals but 4 probs: re-run `dtnt pseudo-label`"):
        heatmap_batch(read_heatmap_shard(shard), source=shard)
    with pytest.raises(StageError, match=f"{shard.name}.*row 1 has 3 goals but 4 probs"):
        list(heatmap_batches(open_heatmaps(work), 8))  # train-setpred
    config = PseudoLabelConfig(heatmaps_dir=str(WorkDir(work).heatmaps), objective=Objective(k=2),
                               budget=Budget(time_ms=None, max_evals=50))  # fmt: skip
    with pytest.raises(StageError, match="row 1 has 3 goals but 4 probs"):
        run_pseudo_labels(config, work, RunOptions(progress=False, fail_fast=True))  # pseudo-label's optimiser
