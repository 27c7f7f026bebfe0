"""Bad Argoverse 1 inputs are recorded and skipped; parallel, resumed and repeated runs agree."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.runner.errors_log import read_errors
from dtnt_pipeline.runner.executor import LocalExecutor
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.shards import shard_path
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.support import invoke, same_table, stage_rows

GOOD = ["1", "2", "3"]


def _copy_good(av1_dir: Path, dest: Path) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    for name in GOOD:
        shutil.copy(av1_dir / "train_like" / f"{name}.csv", dest / f"{name}.csv")


def _raw(av1_dir: Path) -> pd.DataFrame:
    return pd.read_csv(av1_dir / "train_like" / "4.csv")


def _run(inputs: Path, maps: Path, work: Path) -> tuple[set[str], list[dict]]:
    config = PreprocessConfig(format="argoverse1", inputs=(str(inputs),), map_dir=str(maps))
    run_preprocess(config, work, RunOptions(progress=False))
    ids = set(stage_rows(WorkDir(work).vectors).column("scenario_id").to_pylist())
    return ids, read_errors(WorkDir(work).vectors / "_errors.jsonl")


def _bad_variants(raw: pd.DataFrame) -> dict[str, tuple[str, str]]:
    """File name -> (CSV text, expected kind)."""
    agent = raw.OBJECT_TYPE == "AGENT"
    non_numeric = raw.astype({"X": str})
    non_numeric.loc[non_numeric.index[5], "X"] = "abc"
    non_finite = raw.copy()
    non_finite.loc[raw.index[agent][3], "Y"] = float("inf")
    no_target = raw[~agent]
    few = raw[~agent | (raw.TIMESTAMP.unique()[5] > raw.TIMESTAMP)]
    dup = pd.concat([raw, raw[agent].iloc[[2]]])
    city = raw.assign(CITY_NAME="ATL")
    return {
        "missing_column.csv": (raw.drop(columns=["Y"]).to_csv(index=False), "missing_column"),
        "non_numeric.csv": (non_numeric.to_csv(index=False), "bad_value"),
        "non_finite.csv": (non_finite.to_csv(index=False), "non_finite"),
        "no_target.csv": (no_target.to_csv(index=False), "no_target"),
        "few_observed.csv": (few.to_csv(index=False), "too_few_observed"),
        "duplicate.csv": (dup.to_csv(index=False), "duplicate_timestamp"),
        "unknown_city.csv": (city.to_csv(index=False), "unknown_city"),
        "empty.csv": ("", "empty_file"),
        "header_only.csv": ("TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME\n", "empty_file"),
    }


def test_each_bad_input_is_recorded_and_good_ones_survive(av1_dir: Path, tmp_path: Path) -> None:
    inputs = tmp_path / "in"
    _copy_good(av1_dir, inputs)
    variants = _bad_variants(_raw(av1_dir))
    for name, (text, _) in variants.items():
        (inputs / name).write_text(text)
    ids, errors = _run(inputs, av1_dir / "map_files", tmp_path / "work")
    assert ids == set(GOOD)
    by_file = {Path(e["path"]).name: e for e in errors}
    assert set(by_file) == set(variants)
    for name, (_, kind) in variants.items():
        record = by_file[name]
        assert record["kind"] == kind, (name, record)
        assert record["skipped"] and record["scenario_id"] == Path(name).stem
        assert len(record["reason"]) > 20
    assert "Y" in by_file["missing_column.csv"]["reason"]
    assert "ATL" in by_file["unknown_city.csv"]["reason"]
    manifest = json.loads((WorkDir(tmp_path / "work").vectors / "_manifest.json").read_text())
    assert manifest["counts"]["skipped"] == len(variants)
    assert manifest["counts"]["rows"] == len(GOOD)


def _write_small_map(av1_dir: Path, maps: Path) -> None:
    """A city TST holding a real PIT lane near scenario 1, plus a lane of one point and one of zero."""
    src = next((av1_dir / "map_files").glob("pruned_argoverse_PIT_*.xml")).read_text()
    head, _, rest = src.partition("<way ")
    nodes_part = head
    first_way = "<way " + rest.split("</way>")[0] + "</way>"
    bad = (
        '<way lane_id="777"><tag k="turn_direction" v="NONE" /><nd ref="0" /></way>'
        '<way lane_id="778"><tag k="turn_direction" v="NONE" /></way>'
    )
    maps.mkdir()
    (maps / "pruned_argoverse_TST_1_vector_map.xml").write_text(
        nodes_part + first_way + bad + "</ArgoverseVectorMap>\n"
    )


def test_short_lane_is_dropped_with_a_warning(av1_dir: Path, tmp_path: Path) -> None:
    maps = tmp_path / "maps"
    _write_small_map(av1_dir, maps)
    raw = _raw(av1_dir)
    inputs = tmp_path / "in"
    inputs.mkdir()
    # move scenario 4 onto the lane kept in the TST map, so it has lanes in its window
    src = next((av1_dir / "map_files").glob("pruned_argoverse_PIT_*.xml")).read_text()
    node = src.split('<node id="0" x="')[1]
    x0, y0 = float(node.split('"')[0]), float(node.split('y="')[1].split('"')[0])
    agent_last = raw[raw.OBJECT_TYPE == "AGENT"].sort_values("TIMESTAMP").iloc[19]
    moved = raw.assign(X=raw.X - agent_last.X + x0, Y=raw.Y - agent_last.Y + y0, CITY_NAME="TST")
    moved.to_csv(inputs / "4.csv", index=False)
    ids, errors = _run(inputs, maps, tmp_path / "work")
    assert ids == {"4"}
    warnings = [e for e in errors if e["kind"] == "bad_lane"]
    assert {("777" in w["reason"]) or ("778" in w["reason"]) for w in warnings} == {True}
    assert len(warnings) == 2 and not any(w["skipped"] for w in warnings)


def test_no_lane_in_window_is_recorded(av1_dir: Path, tmp_path: Path) -> None:
    inputs = tmp_path / "in"
    _copy_good(av1_dir, inputs)
    raw = _raw(av1_dir)
    raw.assign(X=raw.X + 100_000.0).to_csv(inputs / "far.csv", index=False)
    ids, errors = _run(inputs, av1_dir / "map_files", tmp_path / "work")
    assert ids == set(GOOD)
    assert [e["kind"] for e in errors] == ["no_lanes"]
    assert "50 m window" in errors[0]["reason"]


def test_corrupt_map_is_recorded(av1_dir: Path, tmp_path: Path) -> None:
    inputs = tmp_path / "in"
    _copy_good(av1_dir, inputs)
    maps = tmp_path / "maps"
    maps.mkdir()
    (maps / "pruned_argoverse_PIT_1_vector_map.xml").write_text("<ArgoverseVectorMap><node id=")
    shutil.copy(next((av1_dir / "map_files").glob("*MIA*.xml")), maps)
    ids, errors = _run(inputs, maps, tmp_path / "work")
    pit = {e["scenario_id"] for e in errors}
    assert all(e["kind"] == "undecodable" for e in errors) and pit
    assert ids | pit == set(GOOD)


def _config(av1_dir: Path, shard_size: int = 7) -> PreprocessConfig:
    return PreprocessConfig(
        format="argoverse1", inputs=(str(av1_dir),), map_dir=str(av1_dir / "map_files"), shard_size=shard_size
    )


def test_two_workers_equal_one(av1_dir: Path, tmp_path: Path) -> None:
    run_preprocess(_config(av1_dir), tmp_path / "serial", RunOptions(progress=False))
    run_preprocess(_config(av1_dir), tmp_path / "parallel", RunOptions(executor=LocalExecutor(2), progress=False))
    serial = stage_rows(WorkDir(tmp_path / "serial").vectors)
    parallel = stage_rows(WorkDir(tmp_path / "parallel").vectors)
    assert serial.num_rows == 43 and same_table(serial, parallel)
    for i in range(7):  # shards hold the same rows, in the same order
        a = (WorkDir(tmp_path / "serial").vectors / f"part-{i:05d}.parquet").read_bytes()
        b = (WorkDir(tmp_path / "parallel").vectors / f"part-{i:05d}.parquet").read_bytes()
        assert a == b


def test_interrupted_run_resumes_to_the_same_result(av1_dir: Path, tmp_path: Path) -> None:
    work = tmp_path / "work"
    full = run_preprocess(_config(av1_dir), work, RunOptions(progress=False))
    reference = stage_rows(WorkDir(work).vectors)
    out = WorkDir(work).vectors
    # simulate a crash: two shards missing, a half-written temp file, an incomplete manifest
    shard_path(out, 2).unlink()
    shard_path(out, 5).unlink()
    (out / ".part-00002.parquet.1-abcd.incomplete").write_bytes(b"partial")
    manifest = json.loads((out / "_manifest.json").read_text())
    manifest["complete"] = False
    (out / "_manifest.json").write_text(json.dumps(manifest))
    resumed = run_preprocess(_config(av1_dir), work, RunOptions(progress=False))
    assert resumed.num_shards_reused == full.num_shards - 2
    assert same_table(stage_rows(out), reference)
    assert json.loads((out / "_manifest.json").read_text())["complete"]


def test_changed_config_is_refused_without_overwrite(av1_dir: Path, tmp_path: Path) -> None:
    run_preprocess(_config(av1_dir), tmp_path, RunOptions(progress=False))
    with pytest.raises(StageError, match="--overwrite"):
        run_preprocess(_config(av1_dir, shard_size=11), tmp_path, RunOptions(progress=False))
    result = run_preprocess(_config(av1_dir, shard_size=11), tmp_path, RunOptions(overwrite=True, progress=False))
    assert result.num_shards == 4 and not shard_path(WorkDir(tmp_path).vectors, 5).exists()


def test_cli_error_rate_and_fail_fast(av1_dir: Path, tmp_path: Path) -> None:
    inputs = tmp_path / "in"
    _copy_good(av1_dir, inputs)
    (inputs / "empty.csv").write_text("")
    maps = str(av1_dir / "map_files")
    base = ["preprocess", "--format", "argoverse1", "--input", str(inputs), "--map-dir", maps]
    code, out = invoke([*base, "--data", str(tmp_path / "a")])
    assert code == 1 and "above --max-error-rate" in out
    code, out = invoke([*base, "--data", str(tmp_path / "b"), "--max-error-rate", "0.5"])
    assert code == 0 and "3 samples written from 4 inputs, 1 skipped" in out
    code, out = invoke([*base, "--data", str(tmp_path / "c"), "--fail-fast", "--max-error-rate", "0.5"])
    assert code == 1 and "empty" in out
    code, out = invoke(["preprocess", "--format", "argoverse1", "--input", str(inputs), "--data", str(tmp_path / "d")])
    assert code == 1 and "--map-dir is required" in out
