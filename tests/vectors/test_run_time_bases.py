"""`dtnt preprocess` over inputs with corrupt framing or another time base: each lost scenario is one recorded skip,
the others are all kept, and the input count is honest whatever the split of a file over shards."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from dtnt_pipeline.raw.tfrecord import HEADER_BYTES
from dtnt_pipeline.raw.tfrecord_index import record_offsets
from dtnt_pipeline.runner.errors_log import read_errors
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.e2e import make_corpus as corpus
from tests.support import stage_rows

QUIET = RunOptions(progress=False)


def _preprocess(fmt: str, inputs: list[Path], work: Path, **config: Any) -> tuple[Any, list[str], list[dict]]:
    """(result, sorted kept scenario ids, error records) of one preprocess run."""
    cfg = PreprocessConfig(format=fmt, inputs=tuple(map(str, inputs)), **config)
    result = run_preprocess(cfg, work, QUIET)
    ids = sorted(set(stage_rows(WorkDir(work).vectors).column("scenario_id").to_pylist()))
    return result, ids, read_errors(WorkDir(work).vectors / "_errors.jsonl")


@pytest.fixture(scope="module")
def five_records(waymo_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The real Waymo scenario five times (ids <id>-0 .. <id>-4) in one TFRecord file."""
    out = tmp_path_factory.mktemp("five") / "five.tfrecord"
    return corpus.waymo_records(waymo_file.parents[1], out, [None] * 5)


def _corrupt(source: Path, out: Path, where: str) -> Path:
    """`source` with one byte of record 1 flipped: in its data ("data") or in its length field ("length")."""
    offset = record_offsets(source)[1]
    data = bytearray(source.read_bytes())
    data[offset + (HEADER_BYTES + 100 if where == "data" else 3)] ^= 0x20
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(bytes(data))
    return out


@pytest.mark.parametrize("where", ["data", "length"])
def test_one_corrupt_waymo_record_loses_only_itself(five_records: Path, tmp_path: Path, where: str) -> None:
    path = _corrupt(five_records, tmp_path / "in" / "five.tfrecord", where)
    assert len(record_offsets(path)) == 5
    # shards of 2 units: the second starts at unit 2, right after the corrupt one, from the index's offset
    result, ids, errors = _preprocess("waymo", [path], tmp_path / "work", shard_size=2)
    assert (result.num_inputs, result.num_skipped) == (5, 1)
    assert [i.rsplit("-", 1)[1] for i in ids] == ["0", "2", "3", "4"]
    (error,) = [e for e in errors if e["skipped"]]
    assert error["kind"] == "crc_mismatch" and "record 1 at byte offset" in error["reason"]
    assert ("data" if where == "data" else "bytes skipped, resynchronised") in error["reason"]


def _one_hz(scenario: Any) -> None:
    scenario.timestamps_seconds[:] = [float(i) for i in range(len(scenario.timestamps_seconds))]


def _current_zero(scenario: Any) -> None:
    scenario.current_time_index = 0


def test_waymo_records_of_another_time_base_are_skipped(waymo_file: Path, tmp_path: Path) -> None:
    path = corpus.waymo_records(waymo_file.parents[1], tmp_path / "in" / "mixed.tfrecord",
                                [None, _one_hz, _current_zero, None])  # fmt: skip
    result, ids, errors = _preprocess("waymo", [path], tmp_path / "work")
    assert (result.num_inputs, result.num_skipped) == (4, 2)
    assert [i.rsplit("-", 1)[1] for i in ids] == ["0", "3"]
    assert [(e["kind"], e["scenario_id"].rsplit("-", 1)[1]) for e in errors if e["skipped"]] == [
        ("bad_time_base", "1"), ("bad_time_base", "2")
    ]  # fmt: skip
    skipped = [e for e in errors if e["skipped"]]
    assert "(1 Hz)" in skipped[0]["reason"] and "1 observed steps" in skipped[1]["reason"]


def test_argoverse1_csvs_of_another_time_base_are_skipped(av1_dir: Path, tmp_path: Path) -> None:
    """A 1 Hz CSV and a nanosecond CSV among real ones: both skipped with the reason, the real ones all kept."""
    inputs = tmp_path / "in"
    inputs.mkdir()
    good = ["4", "5", "6"]
    for name in good:
        (inputs / f"{name}.csv").write_bytes((av1_dir / "train_like" / f"{name}.csv").read_bytes())
    frame = pd.read_csv(av1_dir / "train_like" / "7.csv")
    t0 = frame.TIMESTAMP.min()
    frame.assign(TIMESTAMP=t0 + (frame.TIMESTAMP - t0) * 10).to_csv(inputs / "hz1.csv", index=False)
    frame.assign(TIMESTAMP=frame.TIMESTAMP * 1e9).to_csv(inputs / "ns.csv", index=False)
    result, ids, errors = _preprocess("argoverse1", [inputs], tmp_path / "work", map_dir=str(av1_dir / "map_files"))
    assert ids == good and (result.num_inputs, result.num_skipped) == (5, 2)
    errors = [e for e in errors if e["skipped"]]
    by_file = {Path(e["path"]).name: e for e in errors}
    assert set(by_file) == {"hz1.csv", "ns.csv"}
    assert all(e["kind"] == "bad_time_base" and e["skipped"] for e in errors)
    assert "another unit" in by_file["ns.csv"]["reason"] and "Hz" in by_file["hz1.csv"]["reason"]
