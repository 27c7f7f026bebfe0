"""Every stage on generated Waymo data (no real samples needed, so a fresh clone covers it): shards bounded by
samples (several per input file, several files per shard), the same rows for any executor or job split,
resume, and stage folders that pandas / pyarrow.dataset (and polars / DuckDB when installed) read directly."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pandas as pd
import pyarrow.dataset as pds
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.run import GoalConfig, run_sample_goals
from dtnt_pipeline.raw.tfrecord import iter_tfrecord
from dtnt_pipeline.raw.waymo import read_waymo
from dtnt_pipeline.raw.waymo_proto import decode_scenario
from dtnt_pipeline.runner.executor import LocalExecutor
from dtnt_pipeline.runner.manifest import read_manifest
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.synth.run import SynthConfig, run_synth
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import GOALS, HEATMAPS, PSEUDO_LABELS, VECTORS, Stage, WorkDir
from tests.support import invoke, same_table

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SHARD_ROWS = 24  # Waymo: 24 // 8 = 3 scenarios per shard; 5 scenarios per file, so shards straddle files
STAGES = (VECTORS, GOALS, HEATMAPS, PSEUDO_LABELS)
QUIET = RunOptions(progress=False)


def shard_files(stage_dir: Path) -> list[Path]:
    """The shard files in a stage folder (the test looks at the files themselves)."""
    return sorted(Path(stage_dir).glob("part-*.parquet"))


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """13 synthetic Waymo scenarios in 3 TFRecord files (5, 5, 3), up to 8 tracks_to_predict each."""
    out = tmp_path_factory.mktemp("gen") / "raw"
    run_synth(SynthConfig(format="waymo", num_scenarios=13, out_dir=str(out), seed=3, num_futures=4, chunk_size=5,
                          max_targets=8))  # fmt: skip
    return out


def _config(raw: Path) -> PreprocessConfig:
    return PreprocessConfig(format="waymo", inputs=(str(raw),), shard_rows=SHARD_ROWS)


@pytest.fixture(scope="module")
def work(raw: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """vectors, goals, a 1-epoch stage-1 model, heatmaps and pseudo-labels of the generated set."""
    work = tmp_path_factory.mktemp("gen") / "work"
    run_preprocess(_config(raw), work, QUIET)
    run_sample_goals(GoalConfig(), work, QUIET)
    code, out = invoke(["train-stage1", "--data", str(work), "--out", str(work / "run"), "--epochs", "1",
                        "--hidden", "16", "--batch-size", "4", "--device", "cpu"])  # fmt: skip
    assert code == 0, out
    code, out = invoke(["pseudo-label", "--data", str(work), "--checkpoint", str(work / "run" / "model.pt"),
                        "--max-evals", "200", "--device", "cpu"])  # fmt: skip
    assert code == 0, out
    return work


def _expected_sample_ids(raw: Path) -> list[str]:
    """Sample ids straight from the raw records, in file then record then tracks_to_predict order."""
    ids = []
    for path in sorted(raw.glob("synthetic.tfrecord-*")):
        for record in iter_tfrecord(path):
            proto = decode_scenario(record.data)
            for required in proto.tracks_to_predict:
                ids.append(f"waymo/{proto.scenario_id}/{proto.tracks[required.track_index].id}")
    return ids


def test_several_targets_per_scenario_and_real_file_shape(raw: Path) -> None:
    files = sorted(raw.glob("synthetic.tfrecord-*"))
    counts = [sum(1 for _ in iter_tfrecord(f)) for f in files]
    assert counts == [5, 5, 3]
    targets = [len(decode_scenario(r.data).tracks_to_predict) for f in files for r in iter_tfrecord(f)]
    assert max(targets) > 1 and max(targets) <= 8
    assert json.loads((raw / "synth.json").read_text())["scenarios_per_file"] == 5


def test_shards_are_bounded_by_samples_and_cut_across_files(raw: Path, work: Path) -> None:
    vectors = WorkDir(work).vectors
    manifest = read_manifest(vectors)
    assert manifest is not None and manifest["complete"]
    expected = _expected_sample_ids(raw)
    got: list[str] = []
    files_per_shard = []
    for path in shard_files(vectors):
        table = pq.read_table(path, columns=["sample_id", "source_path"])
        assert table.num_rows <= SHARD_ROWS
        got += table.column("sample_id").to_pylist()
        files_per_shard.append(set(table.column("source_path").to_pylist()))
    assert got == expected and manifest["counts"]["rows"] == len(expected)
    assert len(files_per_shard) == 5  # ceil(13 scenarios / 3 per shard)
    assert any(len(files) > 1 for files in files_per_shard)  # a shard holds parts of several files
    first_file = str(sorted(raw.glob("synthetic.tfrecord-*"))[0])
    assert sum(first_file in files for files in files_per_shard) == 2  # one file feeds several shards
    assert manifest["counts"]["inputs"] == 13 and manifest["config"]["shard_rows"] == SHARD_ROWS


def test_rows_stream_in_row_groups(work: Path) -> None:
    """A shard is written one row group at a time (io/shard_writer.py), not as one in-memory table."""
    from dtnt_pipeline.io.shard_writer import ShardWriter

    path = work / "rg.parquet"
    table = pq.read_table(shard_files(WorkDir(work).vectors)[0])
    with ShardWriter(path, table.schema, row_group_rows=2) as writer:
        for i in range(table.num_rows):
            writer.write(table.slice(i, 1))
        writer.commit({b"k": b"v"})
    file = pq.ParquetFile(path)
    assert [file.metadata.row_group(i).num_rows for i in range(file.num_row_groups)] == [
        min(2, table.num_rows - i) for i in range(0, table.num_rows, 2)
    ]
    assert same_table(file.read().replace_schema_metadata(None), table.replace_schema_metadata(None))
    assert file.metadata.metadata[b"k"] == b"v"
    assert [p.name for p in work.glob(".*") if not p.name.endswith(".lock")] == []  # locks: runner/lock.py


def test_workers_dask_and_split_jobs_write_the_same_shards(raw: Path, work: Path, tmp_path: Path) -> None:
    from distributed import LocalCluster

    from dtnt_pipeline.runner.dask_executor import DaskExecutor

    reference = [pq.read_table(p) for p in shard_files(WorkDir(work).vectors)]
    run_preprocess(_config(raw), tmp_path / "w2", RunOptions(executor=LocalExecutor(2), progress=False))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None,
                      local_directory=str(tmp_path / "dask")) as cluster:  # fmt: skip
        dask = RunOptions(executor=DaskExecutor(cluster.scheduler_address), progress=False)
        run_preprocess(_config(raw), tmp_path / "dask", dask)
    for job in range(2):
        run_preprocess(_config(raw), tmp_path / "split", RunOptions(shard_index=job, num_shards=2, progress=False))
    for other in ("w2", "dask", "split"):
        tables = [pq.read_table(p) for p in shard_files(WorkDir(tmp_path / other).vectors)]
        assert len(tables) == len(reference)
        assert all(same_table(a, b) for a, b in zip(tables, reference, strict=True)), other
    merged = read_manifest(WorkDir(tmp_path / "split").vectors)
    assert merged is not None and merged["shards"] == read_manifest(WorkDir(work).vectors)["shards"]  # type: ignore[index]


def test_resume_rewrites_only_the_missing_shard(raw: Path, work: Path, tmp_path: Path) -> None:
    copy = tmp_path / "work"
    shutil.copytree(WorkDir(work).vectors, WorkDir(copy).vectors)
    (WorkDir(copy).vectors / "part-00001.parquet").unlink()
    (WorkDir(copy).vectors / "_errors" / "part-00001.jsonl").unlink()
    result = run_preprocess(_config(raw), copy, QUIET)
    assert result.num_shards_reused == 4 and result.num_shards == 5
    for a, b in zip(shard_files(WorkDir(copy).vectors), shard_files(WorkDir(work).vectors), strict=True):
        assert same_table(pq.read_table(a), pq.read_table(b))


def _readers() -> list[str]:
    return ["pandas", "pyarrow.dataset"] + [m for m in ("polars", "duckdb") if importlib.util.find_spec(m)]


@pytest.mark.parametrize("stage", STAGES, ids=[s.name for s in STAGES])
def test_every_stage_folder_opens_with_every_installed_reader(work: Path, stage: Stage) -> None:
    folder = stage.dir(work)
    manifest = read_manifest(folder)
    assert manifest is not None and manifest["complete"]
    assert (folder / "_errors.jsonl").exists() and (folder / "_errors").is_dir()
    assert not [p for p in folder.iterdir() if not p.name.startswith(("_", ".", "part-"))]
    expected = sorted(id_ for p in shard_files(folder) for id_ in pq.read_table(p).column("sample_id").to_pylist())
    assert len(expected) == manifest["counts"]["rows"] > 0
    for reader in _readers():
        if reader == "pandas":
            ids = pd.read_parquet(folder)["sample_id"].tolist()
        elif reader == "pyarrow.dataset":
            ids = pds.dataset(folder, format="parquet").to_table(columns=["sample_id"]).column("sample_id").to_pylist()
        elif reader == "polars":
            import polars as pl

            ids = pl.read_parquet(str(folder / "*.parquet"))["sample_id"].to_list()
        else:
            import duckdb

            ids = [r[0] for r in duckdb.sql(f"SELECT sample_id FROM '{folder}/*.parquet'").fetchall()]
        assert sorted(ids) == expected, reader


def test_enum_names_travel_in_the_schema(raw: Path, work: Path) -> None:
    """A reader without this package decodes the enum columns from the schema metadata alone."""
    shard = shard_files(WorkDir(work).vectors)[0]
    tables = json.loads(pq.read_schema(shard).metadata[b"dtnt.enums"])
    frame = pd.read_parquet(shard)
    # raw reference: Waymo object_type 1 is TYPE_VEHICLE (scenario.proto); every synthetic target is a vehicle
    first = decode_scenario(next(iter_tfrecord(sorted(raw.glob("synthetic.tfrecord-*"))[0])).data)
    assert first.tracks[first.tracks_to_predict[0].track_index].object_type == 1
    assert {tables["target_type"][str(code)] for code in frame["target_type"]} == {"VEHICLE"}
    kinds = {tables["map_polyline_kind"][str(code)] for codes in frame["map_polyline_kind"] for code in codes}
    assert "LANE_CENTERLINE" in kinds and kinds <= {"LANE_CENTERLINE", "LANE_BOUNDARY_LEFT", "LANE_BOUNDARY_RIGHT",
                                                    "ROAD_LINE", "ROAD_EDGE", "CROSSWALK"}  # fmt: skip
    lane_types = {tables["map_lane_type"]["waymo"][str(c)] for codes in frame["map_lane_type"] for c in codes}
    assert "TYPE_SURFACE_STREET" in lane_types  # the synthetic writer's LaneCenter.type 2
    assert set(tables["map_turn_direction"].values()) == {"NONE", "LEFT", "RIGHT"}


def test_error_records_live_under_underscore_names(raw: Path, tmp_path: Path) -> None:
    inputs = tmp_path / "in"
    shutil.copytree(raw, inputs)
    bad = inputs / "synthetic.tfrecord-00001-of-00003"
    bad.write_bytes(bad.read_bytes()[:-10])  # the last record is truncated
    result = run_preprocess(PreprocessConfig(format="waymo", inputs=(str(inputs),), shard_rows=SHARD_ROWS),
                            tmp_path / "work", QUIET)  # fmt: skip
    assert result.num_skipped == 1 and result.num_inputs == 13
    folder = WorkDir(tmp_path / "work").vectors
    records = [json.loads(line) for line in (folder / "_errors.jsonl").read_text().splitlines()]
    assert [r["kind"] for r in records] == ["truncated_record"] and records[0]["path"] == str(bad)
    per_shard = {p.name: p.read_text() for p in (folder / "_errors").iterdir()}
    assert sum(bool(text) for text in per_shard.values()) == 1
    assert len(pd.read_parquet(folder)) == result.num_rows


def test_an_old_layout_directory_is_refused_with_the_fix(raw: Path, work: Path, tmp_path: Path) -> None:
    old = tmp_path / "work"
    shutil.copytree(WorkDir(work).vectors, WorkDir(old).vectors)
    (WorkDir(old).vectors / "_manifest.json").rename(WorkDir(old).vectors / "manifest.json")
    (WorkDir(old).vectors / "_errors.jsonl").rename(WorkDir(old).vectors / "errors.jsonl")
    with pytest.raises(StageError, match="--overwrite"):
        run_preprocess(_config(raw), old, QUIET)
    with pytest.raises(StageError, match="older dtnt-pipeline"):
        run_sample_goals(GoalConfig(), old, QUIET)
    code, out = invoke(["sample-goals", "--data", str(old)])
    assert code == 1 and "re-run the stage that wrote it with --overwrite" in out.lower()
    result = run_preprocess(_config(raw), old, RunOptions(overwrite=True, progress=False))
    assert result.num_rows == read_manifest(WorkDir(work).vectors)["counts"]["rows"]  # type: ignore[index]
    assert not (WorkDir(old).vectors / "manifest.json").exists()


def test_legacy_readers_of_a_single_file_still_work(raw: Path) -> None:
    """read_waymo with a start and count reads exactly those records (what a shard of one file's part does)."""
    path = str(sorted(raw.glob("synthetic.tfrecord-*"))[0])
    everything = [s.scenario_id for s in read_waymo(path)]  # type: ignore[union-attr]
    from dtnt_pipeline.raw.tfrecord_index import record_offsets

    offsets = record_offsets(path)
    part = [s.scenario_id for s in read_waymo(path, (2, offsets[2]), 2)]  # type: ignore[union-attr]
    assert len(offsets) == 5 and part == everything[2:4]


def test_map_style_dataset_matches_the_shards(work: Path) -> None:
    """WorkDirDataset[i] is the i-th (vectors, goals) pair in shard order; its collate_fn equals collate()."""
    import torch

    from dtnt_pipeline.dataset.pairs import read_pair
    from dtnt_pipeline.dataset.work_dataset import WorkDirDataset
    from dtnt_pipeline.model.batch import collate
    from dtnt_pipeline.model.features import FeatureLayout

    dataset = WorkDirDataset(work, cache_shards=1)
    goals_ids = [i for p in shard_files(WorkDir(work).goals) for i in pq.read_table(p).column("sample_id").to_pylist()]
    assert [dataset[i].sample_id for i in range(len(dataset))] == goals_ids
    assert dataset[-1].sample_id == goals_ids[-1]
    with pytest.raises(IndexError):
        dataset[len(dataset)]
    vectors, goals = read_pair(*dataset.pairs[1])
    first = len(pq.read_table(shard_files(WorkDir(work).goals)[0]))
    picked = [dataset[first], dataset[first + 1], dataset[0]]  # crosses shards: the cache reloads
    batch = dataset.collate_fn(picked)
    expected = collate(vectors.slice(0, 2), goals.slice(0, 2), dataset.future_steps, FeatureLayout())
    assert batch.sample_ids[:2] == expected.sample_ids and batch.sample_ids[2] == goals_ids[0]
    assert torch.equal(batch.goals[: expected.goals.shape[0]], expected.goals)
