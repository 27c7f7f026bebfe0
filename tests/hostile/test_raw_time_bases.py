"""Hostile raw inputs for issue 24 part 2: broken TFRecord framing and scenarios of another time base (Argoverse 1,
Argoverse 2, Waymo), derived in many variants. Each must be a recorded skip with its reason, the valid scenarios all
kept, every lost one recorded, and no run may end in a traceback.

Oracles are independent of the code under test: which records a set of flipped bytes touches (their byte ranges
in the file as written), the real CSV's own distinct timestamps and steps, and the format's time base as the
datasets define it (Argoverse 1: 50 steps, 20 observed, 10 Hz; Argoverse 2: 110 steps, 50 observed, 10 Hz; Waymo:
91 steps, current_time_index 10).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.raw import waymo_proto
from dtnt_pipeline.raw.argoverse1 import read_argoverse1
from dtnt_pipeline.raw.argoverse1_map import find_city_maps
from dtnt_pipeline.raw.argoverse2 import load_scenario
from dtnt_pipeline.raw.scenario import Scenario
from dtnt_pipeline.raw.tfrecord import TFRecord, encode_record, read_records
from dtnt_pipeline.raw.tfrecord_index import record_offsets
from dtnt_pipeline.raw.waymo import read_waymo
from dtnt_pipeline.workdir import WorkDir
from tests.e2e import make_corpus as corpus
from tests.support import invoke, stage_rows

PAYLOADS = [bytes([48 + i]) * (30 + 11 * i) + bytes(range(i * 7, i * 7 + 20)) for i in range(8)]
FRAMES = [encode_record(p) for p in PAYLOADS]
STARTS = np.cumsum([0] + [len(f) for f in FRAMES])  # record i is bytes STARTS[i]:STARTS[i + 1]
FILE = b"".join(FRAMES)
HOSTILE = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _touched(positions: list[int]) -> set[int]:
    """The records whose bytes hold a flipped position."""
    return {int(np.searchsorted(STARTS, p, side="right") - 1) for p in positions}


def _skipped_bytes(error: InputError) -> int:
    """The bytes an error unit stands for: a corrupt header's stretch, as its message counts them."""
    if "bytes skipped" in error.message:
        return int(error.message.split(" bytes skipped")[0].rsplit(" ", 1)[1])
    return -1  # a record with an intact length: its frame size, counted by the caller


@HOSTILE
@given(flips=st.lists(st.tuples(st.integers(0, len(FILE) - 1), st.integers(1, 255)), min_size=1, max_size=4),
       split=st.integers(0, 7))  # fmt: skip
def test_flipped_bytes_lose_only_the_records_they_touch(
    tmp_path: Path, flips: list[tuple[int, int]], split: int
) -> None:
    data = bytearray(FILE)
    for position, mask in flips:
        data[position] ^= mask
    path = tmp_path / "flipped.tfrecord"
    path.write_bytes(bytes(data))
    items = list(read_records(path))
    kept = [item.data for item in items if isinstance(item, TFRecord)]
    changed = np.flatnonzero(np.frombuffer(bytes(data), np.uint8) != np.frombuffer(FILE, np.uint8)).tolist()
    untouched = [PAYLOADS[i] for i in range(8) if i not in _touched(changed)]
    assert kept == untouched  # every record no flip touched is kept, in order, and nothing else
    # every byte of the file is accounted for: kept records, skipped records (intact length) and skipped stretches
    offsets = [item.offset if isinstance(item, TFRecord) else int(item.message.split("byte offset ")[1].split(":")[0])
               for item in items]  # fmt: skip
    assert offsets == record_offsets(path) and offsets[0] == 0
    ends = [*offsets[1:], len(data)]
    for item, start, end in zip(items, offsets, ends, strict=True):
        if isinstance(item, InputError):
            assert item.kind in {"crc_mismatch", "truncated_record"}, item.message
            assert _skipped_bytes(item) in (-1, end - start)
    # a shard that starts at any unit of the index reads exactly the units after it
    start = min(split, len(offsets) - 1)
    rest = list(read_records(path, (start, offsets[start])))
    assert [(type(i), i.message if isinstance(i, InputError) else i.data) for i in rest] == [
        (type(i), i.message if isinstance(i, InputError) else i.data) for i in items[start:]
    ]


# ------------------------------------------------------------------------------------------------ Argoverse 1
@pytest.fixture(scope="module")
def maps(av1_dir: Path) -> dict[str, str]:
    return find_city_maps(av1_dir / "map_files")


@pytest.fixture(scope="module")
def real_frame(av1_dir: Path) -> pd.DataFrame:
    return pd.read_csv(av1_dir / "forecasting_sample" / "2645.csv")


def _read_csv(frame: pd.DataFrame, folder: Path, maps: dict[str, str]) -> Scenario | InputError:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "2645.csv"
    frame.to_csv(path, index=False)
    try:
        (scenario,) = list(read_argoverse1(str(path), maps))
    except InputError as error:
        assert error.scenario_id == "2645" and str(path) in error.message
        return error
    return scenario


@HOSTILE
@given(steps=st.sets(st.integers(0, 49), min_size=1, max_size=4), others=st.integers(0, 30), seed=st.integers(0, 99))
def test_dropped_agent_rows_skip_and_never_move_now(
    real_frame: pd.DataFrame, maps: dict[str, str], tmp_path: Path, steps: set[int], others: int, seed: int
) -> None:
    times = np.sort(real_frame.TIMESTAMP.unique())
    agent = real_frame.OBJECT_TYPE == "AGENT"
    drop = agent & real_frame.TIMESTAMP.isin(times[sorted(steps)])
    rng = np.random.default_rng(seed)
    drop |= real_frame.index.isin(rng.choice(real_frame.index[real_frame.OBJECT_TYPE == "OTHERS"], others))
    result = _read_csv(real_frame[~drop], tmp_path / "drop", maps)
    assert isinstance(result, InputError)
    history = sorted(s for s in steps if s < 20)
    assert result.kind == ("too_few_observed" if history else "incomplete_future")
    named = history or sorted(steps)
    assert (
        f"{len(named)} {'observed' if history else 'future'} step(s) of the sequence's 50-step grid: {named[0]} "
        in result.message
    )
    assert f"now = step 19, t = {times[19] - times[0]:.3f} s" in result.message


@HOSTILE
@given(others=st.integers(1, 60), seed=st.integers(0, 99))
def test_dropped_rows_of_other_tracks_keep_the_grid(
    real_frame: pd.DataFrame, maps: dict[str, str], tmp_path: Path, others: int, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    drop = real_frame.index.isin(rng.choice(real_frame.index[real_frame.OBJECT_TYPE == "OTHERS"], others))
    result = _read_csv(real_frame[~drop], tmp_path / "others", maps)
    assert isinstance(result, Scenario)
    assert np.array_equal(result.tracks.timestamps_s, np.sort(real_frame.TIMESTAMP.unique()))


@HOSTILE
@given(scale=st.floats(0.05, 60.0), unit=st.sampled_from([1.0, 1e3, 1e9]))
@example(scale=1.0, unit=1.0)  # the real file
@example(scale=10.0, unit=1.0)  # 1 Hz
@example(scale=1.0, unit=1e9)  # nanoseconds
def test_rescaled_timestamps_are_kept_only_on_the_formats_time_base(
    real_frame: pd.DataFrame, maps: dict[str, str], tmp_path: Path, scale: float, unit: float
) -> None:
    t0 = real_frame.TIMESTAMP.min()
    rescaled = real_frame.assign(TIMESTAMP=t0 * unit + (real_frame.TIMESTAMP - t0) * scale * unit)
    steps = np.diff(np.sort(rescaled.TIMESTAMP.unique()))
    # Argoverse 1 at 10 Hz, sweep jitter allowed: a median step of 0.04-0.4 s and no step past 0.8 s
    fits = 0.04 <= np.median(steps) <= 0.4 and steps.max() <= 0.8
    result = _read_csv(rescaled, tmp_path / "scaled", maps)
    if fits:
        assert isinstance(result, Scenario) and result.tracks.num_steps == 50
    else:
        assert isinstance(result, InputError) and result.kind == "bad_time_base", result


# ------------------------------------------------------------------------------------------------ Waymo
@pytest.fixture(scope="module")
def waymo_scenario(waymo_file: Path) -> bytes:
    return waymo_proto.encode_scenario(corpus.waymo_scenario(waymo_file.parents[1]))


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(step=st.sampled_from([0.1, 0.1, 0.05, 0.2, 1.0, 1e9 * 0.1]), current=st.sampled_from([10, 10, 0, 9, 11, 90]))
def test_waymo_records_of_another_time_base_are_skipped(
    waymo_scenario: bytes, tmp_path: Path, step: float, current: int
) -> None:
    message = waymo_proto.decode_scenario(waymo_scenario)
    message.timestamps_seconds[:] = [step * i for i in range(91)]
    message.current_time_index = current
    path = tmp_path / "one.tfrecord"
    path.write_bytes(encode_record(waymo_proto.encode_scenario(message)) + encode_record(waymo_scenario))
    first, second = list(read_waymo(str(path)))
    assert isinstance(second, Scenario)  # the next record is read whatever the first holds
    if step == 0.1 and current == 10:
        assert isinstance(first, Scenario) and first.num_observed_steps == 11
    else:
        assert isinstance(first, InputError) and first.kind == "bad_time_base" and "record 0" in first.message


# ------------------------------------------------------------------------------------------------ whole runs
def _errors(work: Path) -> list[dict[str, Any]]:
    text = (WorkDir(work).vectors / "_errors.jsonl").read_text()
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def test_preprocess_runs_exit_as_documented(av1_dir: Path, real_frame: pd.DataFrame, tmp_path: Path) -> None:
    """Broken variants among real sequences: exit 1 past --max-error-rate (naming the share), exit 0 under it;
    the real sequences all kept, every broken one recorded once as a skip."""
    inputs = tmp_path / "in"
    inputs.mkdir()
    good = sorted(p.stem for p in (av1_dir / "train_like").glob("*.csv"))[:6]
    for name in good:
        (inputs / f"{name}.csv").write_bytes((av1_dir / "train_like" / f"{name}.csv").read_bytes())
    times = np.sort(real_frame.TIMESTAMP.unique())
    t0 = times[0]
    agent = real_frame.OBJECT_TYPE == "AGENT"
    variants = {
        "hz1": real_frame.assign(TIMESTAMP=t0 + (real_frame.TIMESTAMP - t0) * 10),
        "ns": real_frame.assign(TIMESTAMP=real_frame.TIMESTAMP * 1e9),
        "agent5": real_frame[~(agent & (times[5] == real_frame.TIMESTAMP))],
        "gap": real_frame.assign(TIMESTAMP=real_frame.TIMESTAMP + 5.0 * (times[25] <= real_frame.TIMESTAMP)),
    }
    for name, frame in variants.items():
        frame.to_csv(inputs / f"{name}.csv", index=False)
    args = ["preprocess", "--format", "argoverse1", "--input", str(inputs), "--map-dir", str(av1_dir / "map_files")]
    code, out = invoke([*args, "--data", str(tmp_path / "work"), "--workers", "1"])
    assert code == 1 and "Traceback" not in out, out
    code, out = invoke([*args, "--data", str(tmp_path / "ok"), "--workers", "1", "--max-error-rate", "0.5"])
    assert code == 0 and "Traceback" not in out, out
    kept = sorted(set(stage_rows(WorkDir(tmp_path / "ok").vectors).column("scenario_id").to_pylist()))
    assert kept == good
    skipped = {Path(e["path"]).stem: e["kind"] for e in _errors(tmp_path / "ok") if e["skipped"]}
    assert skipped == {"hz1": "bad_time_base", "ns": "bad_time_base", "agent5": "too_few_observed",
                       "gap": "bad_time_base"}  # fmt: skip


def test_a_corrupt_waymo_file_keeps_its_valid_records(waymo_file: Path, tmp_path: Path) -> None:
    """Record 1's length and record 3's data corrupt, in a file of five split over three shards: three kept, two
    skipped, five inputs."""
    path = corpus.waymo_records(waymo_file.parents[1], tmp_path / "in" / "five.tfrecord", [None] * 5)
    offsets = record_offsets(path)
    data = bytearray(path.read_bytes())
    data[offsets[1] + 2] ^= 0x08
    data[offsets[3] + 500] ^= 0x08
    path.write_bytes(bytes(data))
    work = tmp_path / "work"
    code, out = invoke(["preprocess", "--format", "waymo", "--input", str(path), "--data", str(work),
                        "--shard-size", "2", "--max-error-rate", "0.5"])  # fmt: skip
    assert code == 0 and "Traceback" not in out, out
    kept = sorted(i.rsplit("-", 1)[1] for i in set(stage_rows(WorkDir(work).vectors).column("scenario_id").to_pylist()))
    assert kept == ["0", "2", "4"]
    skipped = [e for e in _errors(work) if e["skipped"]]
    assert [(e["kind"], "record 1" in e["reason"] or "record 3" in e["reason"]) for e in skipped] == [
        ("crc_mismatch", True), ("crc_mismatch", True)
    ]  # fmt: skip
    manifest = json.loads((WorkDir(work).vectors / "_manifest.json").read_text())
    assert manifest["counts"]["inputs"] == 5 and manifest["counts"]["skipped"] == 2, manifest["counts"]


# ------------------------------------------------------------------------------------------------ Argoverse 2
@pytest.fixture(scope="module")
def av2_source(av2_dir: Path) -> tuple[Any, Path]:
    """The real scenario's table and its folder (with the map archive)."""
    folder = next(p for p in av2_dir.iterdir() if p.is_dir())
    return pq.read_table(next(folder.glob("scenario_*.parquet"))), folder


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(observed=st.sampled_from([50, 50, 2, 30, 49, 51, 109]), span_s=st.sampled_from([10.9, 10.9, 109.0, 5.45, 11.5]))
def test_argoverse2_scenarios_of_another_time_base_are_skipped(
    av2_source: tuple[Any, Path], tmp_path: Path, observed: int, span_s: float
) -> None:
    table, source = av2_source
    folder = tmp_path / source.name
    folder.mkdir(exist_ok=True)
    for archive in source.glob("log_map_archive_*.json"):
        shutil.copy(archive, folder / archive.name)
    names = table.column_names
    table = table.set_column(names.index("observed"), "observed", pc.less(table.column("timestep"), observed))
    end = pc.add(table.column("start_timestamp"), pa.scalar(span_s * 1e9, table.schema.field("end_timestamp").type))
    table = table.set_column(names.index("end_timestamp"), "end_timestamp", end)
    path = folder / f"scenario_{source.name}.parquet"
    pq.write_table(table, path)
    # Argoverse 2: 110 steps of 0.1 s (10.9 s from the first to the last), 50 observed; 11.5 s is within its band
    if observed == 50 and span_s in (10.9, 11.5):
        assert load_scenario(str(path)).num_observed_steps == 50
    else:
        with pytest.raises(InputError) as caught:
            load_scenario(str(path))
        assert caught.value.kind == "bad_time_base", caught.value.message
