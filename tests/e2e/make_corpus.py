"""The corpus of broken, hostile and mismatched inputs of issue 18, generated at test time.

Every case is a mutation of a real public sample (read from ../shared/real_samples, never copied into the
repository) written into a caller's directory. `tests/e2e/test_bad_inputs.py` runs them; run this file as a
script to write the whole corpus somewhere for a look:

    python tests/e2e/make_corpus.py OUT_DIR

Cases (function -> what it writes):
- av1_value(...): an Argoverse 1 CSV with one value replaced (an OTHERS X of 1e39, an AGENT glitch of 1e12);
- av1_off_grid: one OTHERS row at a timestamp no other row has;
- av1_many_agent_steps / av1_many_tracks: a CSV whose time base or grid is past the per-file bounds;
- av2_value: the Argoverse 2 scenario with one value replaced (1e300, a NaN heading);
- waymo_records: a Waymo TFRecord of several (mutated) copies of the real record;
- gzip_tfrecord: the real TFRecord gzip-compressed;
- av1_same_name_dirs: two folders holding different `1.csv` files; copies: one file under two names;
- av1_utf16, av2_map_archive: a UTF-16 CSV; a map archive with a 400-digit number, deep nesting, a directory
  in its place, or `successors: 5`.
"""

from __future__ import annotations

import gzip
import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from dtnt_pipeline.raw import waymo_proto
from dtnt_pipeline.raw.tfrecord import iter_tfrecord, write_tfrecord

AV1_SOURCE = ("argoverse1", "train_like", "4.csv")
AV1_OTHERS = ("argoverse1", "train_like", "1.csv")


def real_av1(real: Path, name: tuple[str, ...] = AV1_SOURCE) -> pd.DataFrame:
    """A real Argoverse 1 sequence as a DataFrame."""
    return pd.read_csv(real.joinpath(*name))


def _others_row(frame: pd.DataFrame) -> Any:
    """Index of an OTHERS row seen at the last observed timestamp (so it reaches the agent vectors)."""
    times = np.sort(frame.TIMESTAMP.unique())
    others = frame[(frame.OBJECT_TYPE == "OTHERS") & (times[19] == frame.TIMESTAMP)]
    return others.index[0]


def av1_value(real: Path, out: Path, who: str, column: str, value: float, step: int = 19) -> Path:
    """A copy of the real CSV with `column` of one row set to `value`: who="OTHERS" (an OTHERS row at the last
    observed step) or "AGENT" (the AGENT's row at `step`)."""
    frame = real_av1(real)
    if who == "AGENT":
        times = np.sort(frame.TIMESTAMP.unique())
        row = frame.index[(frame.OBJECT_TYPE == "AGENT") & (times[step] == frame.TIMESTAMP)][0]
    else:
        row = _others_row(frame)
    frame[column] = frame[column].astype(np.float64)
    frame.loc[row, column] = value
    out.parent.mkdir(parents=True, exist_ok=True)
    frame.to_csv(out, index=False)
    return out


def av1_off_grid(real: Path, out: Path) -> Path:
    """The real CSV with one OTHERS row moved to a timestamp between two steps of the grid."""
    frame = real_av1(real)
    times = np.sort(frame.TIMESTAMP.unique())
    row = _others_row(frame)
    frame.loc[row, "TIMESTAMP"] = (times[3] + times[4]) / 2
    out.parent.mkdir(parents=True, exist_ok=True)
    frame.to_csv(out, index=False)
    return out


def av1_many_agent_steps(real: Path, out: Path, steps: int) -> Path:
    """An AGENT-only CSV with `steps` distinct timestamps (past the per-file timestamp bound)."""
    frame = real_av1(real)
    agent = frame[frame.OBJECT_TYPE == "AGENT"].iloc[0]
    t = agent.TIMESTAMP + 0.1 * np.arange(steps)
    rows = pd.DataFrame(
        {
            "TIMESTAMP": t,
            "TRACK_ID": agent.TRACK_ID,
            "OBJECT_TYPE": "AGENT",
            "X": agent.X + 0.5 * np.arange(steps),
            "Y": agent.Y,
            "CITY_NAME": agent.CITY_NAME,
        }
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    rows.to_csv(out, index=False)
    return out


def av1_many_tracks(real: Path, out: Path, tracks: int) -> Path:
    """The real CSV plus `tracks` one-row OTHERS tracks at one timestamp (past the per-file grid bound)."""
    frame = real_av1(real)
    first = frame.iloc[0]
    extra = pd.DataFrame(
        {
            "TIMESTAMP": first.TIMESTAMP,
            "TRACK_ID": [f"x-{i}" for i in range(tracks)],
            "OBJECT_TYPE": "OTHERS",
            "X": first.X,
            "Y": first.Y,
            "CITY_NAME": first.CITY_NAME,
        }
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    pd.concat([frame, extra]).to_csv(out, index=False)
    return out


def av1_same_name_dirs(real: Path, out: Path) -> Path:
    """OUT/a/1.csv and OUT/b/1.csv: two different real sequences under one file name (one scenario id)."""
    for folder, name in (("a", "1.csv"), ("b", "2.csv")):
        (out / folder).mkdir(parents=True, exist_ok=True)
        shutil.copy(real / "argoverse1" / "train_like" / name, out / folder / "1.csv")
    return out


def copies(source: Path, out: Path, names: tuple[str, ...]) -> Path:
    """OUT/<name> for each name: byte-for-byte copies of one file."""
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        shutil.copy(source, out / name)
    return out


def av2_value(real: Path, out: Path, column: str, value: float, focal: bool, step: int = 49) -> Path:
    """A copy of the real Argoverse 2 scenario directory with `column` of one row set to `value`: the focal
    track's row at `step` (focal=True) or another track's row seen at the last observed step."""
    source = next(p for p in (real / "argoverse2").iterdir() if p.is_dir())
    target = out / source.name
    shutil.copytree(source, target)
    parquet = next(target.glob("scenario_*.parquet"))
    frame = pq.read_table(parquet).to_pandas()
    focal_id = frame.focal_track_id.iloc[0]
    if focal:
        row = frame.index[(frame.track_id == focal_id) & (frame.timestep == step)][0]
    else:
        row = frame.index[(frame.track_id != focal_id) & (frame.track_id != "AV") & (frame.timestep == 49)][0]
    frame.loc[row, column] = value
    frame.to_parquet(parquet, index=False)
    return target


def waymo_scenario(real: Path) -> Any:
    """The real Waymo record decoded as a Scenario message."""
    record = next(iter_tfrecord(real / "waymo" / "motion_data_one_scenario.tfrecord"))
    return waymo_proto.decode_scenario(record.data)


def waymo_records(real: Path, out: Path, mutations: list[Callable[[Any], None] | None]) -> Path:
    """A TFRecord with one record per mutation: the real scenario (renamed `<id>-<i>`) changed by it."""
    payloads = []
    for index, mutate in enumerate(mutations):
        scenario = waymo_scenario(real)
        scenario.scenario_id = f"{scenario.scenario_id}-{index}"
        if mutate is not None:
            mutate(scenario)
        payloads.append(waymo_proto.encode_scenario(scenario))
    out.parent.mkdir(parents=True, exist_ok=True)
    write_tfrecord(out, payloads)
    return out


def gzip_tfrecord(real: Path, out: Path) -> Path:
    """The real TFRecord gzip-compressed (as TFRecordWriter with GZIP options writes it)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(gzip.compress((real / "waymo" / "motion_data_one_scenario.tfrecord").read_bytes()))
    return out


def difficulty(value: int) -> Callable[[Any], None]:
    """A mutation: the first tracks_to_predict entry gets `value` as its difficulty."""

    def mutate(scenario: Any) -> None:
        scenario.tracks_to_predict[0].difficulty = value

    return mutate


def repeat_first_target(scenario: Any) -> None:
    """A mutation: the first tracks_to_predict entry is listed twice."""
    first = scenario.tracks_to_predict[0]
    scenario.tracks_to_predict.add(track_index=first.track_index, difficulty=first.difficulty)


def object_type(value: int) -> Callable[[Any], None]:
    """A mutation: the last track's object_type becomes `value`."""

    def mutate(scenario: Any) -> None:
        scenario.tracks[len(scenario.tracks) - 1].object_type = value

    return mutate


def av1_utf16(real: Path, out: Path) -> Path:
    """A real CSV re-encoded as UTF-16 (with its byte-order mark)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(real.joinpath(*AV1_OTHERS).read_text().encode("utf-16"))
    return out


def av2_map_archive(real: Path, out: Path, how: str) -> Path:
    """A copy of the real Argoverse 2 scenario whose map archive is broken `how`: "bigint" (a 400-digit
    coordinate), "nested" (JSON nested 100,000 deep), "directory" (the archive is a directory), "successors"
    (a lane's successors is the number 5)."""
    source = next(p for p in (real / "argoverse2").iterdir() if p.is_dir())
    target = out / source.name
    shutil.copytree(source, target)
    archive = next(target.glob("log_map_archive_*.json"))
    if how == "nested":
        archive.write_text("[" * 100_000 + "]" * 100_000)
    elif how == "directory":
        archive.unlink()
        archive.mkdir()
    else:
        data = json.loads(archive.read_text())
        segment = next(iter(data["lane_segments"].values()))
        if how == "bigint":
            segment["centerline"][0]["x"] = int("9" * 400)
        else:
            segment["successors"] = 5
        archive.write_text(json.dumps(data))
    return target


def write_all(real: Path, out: Path) -> list[Path]:
    """Every case of the corpus under OUT (for a look; the tests build what each needs)."""
    av1 = out / "argoverse1"
    made = [
        av1_value(real, av1 / "others_1e39.csv", "OTHERS", "X", 1e39),
        av1_value(real, av1 / "agent_glitch_1e12.csv", "AGENT", "X", 1e12, step=10),
        av1_off_grid(real, av1 / "off_grid.csv"),
        av1_many_agent_steps(real, av1 / "many_steps.csv", 1500),
        av1_many_tracks(real, av1 / "many_tracks.csv", 45_000),
        av1_same_name_dirs(real, av1 / "same_name"),
        av2_value(real, out / "argoverse2_1e300", "position_x", 1e300, focal=False),
        av2_value(real, out / "argoverse2_nan_heading", "heading", float("nan"), focal=True, step=70),
        waymo_records(real, out / "waymo" / "difficulty.tfrecord", [None, difficulty(1000), None]),
        waymo_records(real, out / "waymo" / "repeated_target.tfrecord", [repeat_first_target]),
        gzip_tfrecord(real, out / "waymo" / "gzip.tfrecord"),
        av1_utf16(real, av1 / "utf16.csv"),
        *(
            av2_map_archive(real, out / f"argoverse2_map_{how}", how)
            for how in ("bigint", "nested", "directory", "successors")
        ),
    ]
    return made


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from tests.conftest import REAL_SAMPLES

    if REAL_SAMPLES is None or len(sys.argv) != 2:
        raise SystemExit("usage: make_corpus.py OUT_DIR (with ../shared/real_samples beside the repository)")
    for path in write_all(REAL_SAMPLES, Path(sys.argv[1])):
        print(path)
