"""A stage folder read by polars, pyarrow.dataset and pandas with the calls docs/data_formats.md documents."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import polars as pl
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.api import read_stage, stage_glob
from dtnt_pipeline.io.naming import ERRORS_DIR, ERRORS_FILE, MANIFEST_FILE
from dtnt_pipeline.workdir import WorkDir
from tests.support import av1_work_dir


@pytest.fixture(scope="module")
def work(av1_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    # 10 samples in two shards of 8 and 2, beside the sidecars every stage writes
    return av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_readers", limit=10, shard_size=8)


def _ids_by_shard(stage_dir: Path) -> list[str]:
    """Sample ids read straight from each shard file with pyarrow, in shard order (the reference)."""
    return [s for path in sorted(stage_dir.glob("part-*.parquet")) for s in pq.read_table(path).column(0).to_pylist()]


@pytest.mark.parametrize("stage", ["vectors", "goals"])
def test_polars_reads_the_documented_glob(work: Path, stage: str) -> None:
    stage_dir = getattr(WorkDir(work), stage)
    assert {MANIFEST_FILE, ERRORS_FILE, ERRORS_DIR} <= {p.name for p in stage_dir.iterdir()}
    expected = _ids_by_shard(stage_dir)
    assert len(expected) == 10 and len(list(stage_dir.glob("part-*.parquet"))) == 2
    assert stage_glob(stage_dir) == f"{stage_dir}/part-*.parquet"
    eager = pl.read_parquet(stage_glob(stage_dir))
    lazy = pl.scan_parquet(stage_glob(stage_dir)).select("sample_id").collect()
    assert eager["sample_id"].to_list() == expected == lazy["sample_id"].to_list()
    assert pl.read_parquet(f"{stage_dir}/*.parquet")["sample_id"].to_list() == expected
    assert eager.columns == read_stage(stage_dir).column_names


def test_pyarrow_dataset_and_pandas_read_the_folder_itself(work: Path) -> None:
    stage_dir = WorkDir(work).vectors
    expected = _ids_by_shard(stage_dir)
    assert sorted(ds.dataset(stage_dir).to_table(columns=["sample_id"]).column(0).to_pylist()) == sorted(expected)
    assert sorted(pd.read_parquet(stage_dir, columns=["sample_id"])["sample_id"]) == sorted(expected)
    assert read_stage(stage_dir, columns=["sample_id"]).column(0).to_pylist() == expected
