"""Every field of every stage schema says its unit and frame (and its components), and the shards keep it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.schemas import goals, heatmaps, predictions, pseudo_labels, vectors
from dtnt_pipeline.schemas.columns import COLUMNS_KEY, FRAMES, UNITS, column, column_docs
from dtnt_pipeline.workdir import WorkDir
from tests.support import av1_work_dir, write_heatmaps, write_pseudo_labels

SCHEMAS = {m.STAGE: m.ARROW_SCHEMA for m in (vectors, goals, heatmaps, pseudo_labels, predictions)}


def _innermost_width(type_: pa.DataType) -> int | None:
    while pa.types.is_list(type_) or pa.types.is_fixed_size_list(type_):
        if pa.types.is_fixed_size_list(type_) and not pa.types.is_list(type_.value_type):
            return int(type_.list_size)
        type_ = type_.value_type
    return None


@pytest.mark.parametrize("stage", sorted(SCHEMAS))
def test_every_field_carries_unit_frame_and_components(stage: str) -> None:
    for field in SCHEMAS[stage]:
        meta = {k.decode(): v.decode() for k, v in (field.metadata or {}).items()}
        assert {"unit", "frame", "description"} <= set(meta), (stage, field.name)
        assert meta["frame"] in FRAMES and set(meta["unit"].split(",")) <= UNITS, (stage, field.name)
        width = _innermost_width(field.type)
        if width is not None:  # a vector of components: names for each (and a unit per component, or one)
            assert len(meta["components"].split(",")) == width, (stage, field.name)
            assert len(meta["unit"].split(",")) in (1, width), (stage, field.name)
        positional = field.name.endswith("_m") or meta.get("components", "").startswith("x")
        if positional and meta["unit"].startswith("m") and meta["frame"] == "none":
            assert field.name.endswith("dist_m") or field.name == "expected_fde_m", (stage, field.name)


def test_the_frames_that_matter_are_said() -> None:
    docs = {stage: column_docs(schema) for stage, schema in SCHEMAS.items()}
    assert docs["goals"]["goals"]["frame"] == "normalised" and docs["heatmaps"]["goals"]["frame"] == "normalised"
    assert docs["pseudo_labels"]["goals"]["frame"] == "normalised"
    assert docs["predictions"]["trajectories"]["frame"] == "world" and docs["predictions"]["goals"]["frame"] == "world"
    assert docs["vectors"]["agent_vectors"]["components"] == "x0_m,y0_m,x1_m,y1_m,t0_s,t1_s"
    assert docs["vectors"]["agent_vectors"]["unit"] == "m,m,m,m,s,s"
    assert docs["vectors"]["map_vectors"]["components"] == "x0_m,y0_m,x1_m,y1_m,index_in_polyline"
    assert (
        docs["vectors"]["origin_x_m"]["frame"] == "world" and docs["vectors"]["target_future"]["frame"] == "normalised"
    )
    assert docs["vectors"]["agent_vectors"]["components"].split(",") == list(vectors.AGENT_VECTOR_FIELDS)
    assert docs["vectors"]["map_vectors"]["components"].split(",") == list(vectors.MAP_VECTOR_FIELDS)


def test_an_unknown_unit_or_frame_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown unit"):
        column("a", pa.float64(), unit="metres", frame="world", description="x")
    with pytest.raises(ValueError, match="unknown unit"):
        column("a", pa.float64(), unit="m", frame="map", description="x")
    with pytest.raises(ValueError, match="3 units for 2 components"):
        column("a", pa.float64(), unit="m,m,s", frame="world", description="x", components=("x", "y"))


def _check_shard(path: Path, schema: pa.Schema) -> None:
    written = pq.read_schema(path)
    for field in schema:
        assert written.field(field.name).metadata == field.metadata, (path, field.name)
    table = json.loads(written.metadata[COLUMNS_KEY])  # what polars / DuckDB users read
    assert table["columns"] == column_docs(schema) and set(table["frames"]) == set(FRAMES)
    kv = pl.read_parquet_metadata(path)
    assert json.loads(kv[COLUMNS_KEY.decode()])["columns"] == column_docs(schema)


def test_written_shards_keep_the_metadata(av1_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    work = av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_columns", limit=3)
    stages = WorkDir(work)
    rng = np.random.default_rng(0)
    ids = pq.read_table(stages.goals, columns=["sample_id"]).column(0).to_pylist()
    write_heatmaps(work, [(s, rng.normal(size=(20, 2)), np.full(20, 0.05)) for s in ids])
    write_pseudo_labels(work, max_evals=200)
    for stage_dir, schema in ((stages.vectors, vectors.ARROW_SCHEMA), (stages.goals, goals.ARROW_SCHEMA),
                              (stages.heatmaps, heatmaps.ARROW_SCHEMA),
                              (stages.pseudo_labels, pseudo_labels.ARROW_SCHEMA)):  # fmt: skip
        shards = sorted(stage_dir.glob("part-*.parquet"))
        assert shards, stage_dir
        for shard in shards:
            _check_shard(shard, schema)
    assert b"dtnt.enums" in pq.read_schema(next(stages.vectors.glob("part-*.parquet"))).metadata  # both kept
