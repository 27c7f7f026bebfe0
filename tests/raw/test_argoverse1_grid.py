"""The Argoverse 1 time grid is the sequence's, checked against the format's: CSVs derived from the real samples
by deleting, moving or rescaling rows (raw/argoverse1_grid.py, raw/time_base.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.raw.argoverse1 import read_argoverse1
from dtnt_pipeline.raw.argoverse1_map import find_city_maps
from dtnt_pipeline.raw.scenario import Scenario

SOURCE = ("forecasting_sample", "2645.csv")  # "now" (step 19) is 1.8976 s after its first timestamp


@pytest.fixture(scope="module")
def maps(av1_dir: Path) -> dict[str, str]:
    return find_city_maps(av1_dir / "map_files")


@pytest.fixture(scope="module")
def frame(av1_dir: Path) -> pd.DataFrame:
    return pd.read_csv(av1_dir.joinpath(*SOURCE))


def _times(frame: pd.DataFrame) -> np.ndarray:
    return np.sort(frame.TIMESTAMP.unique())


def _read(frame: pd.DataFrame, tmp_path: Path, maps: dict[str, str], name: str = "2645.csv") -> Scenario:
    path = tmp_path / name
    frame.to_csv(path, index=False)
    (scenario,) = list(read_argoverse1(str(path), maps))
    return scenario


def _error(frame: pd.DataFrame, tmp_path: Path, maps: dict[str, str], kind: str) -> str:
    with pytest.raises(InputError) as caught:
        _read(frame, tmp_path, maps)
    assert caught.value.kind == kind, caught.value.message
    assert caught.value.scenario_id == "2645" and str(tmp_path / "2645.csv") in caught.value.message
    return caught.value.message


def _without_agent_step(frame: pd.DataFrame, step: int) -> pd.DataFrame:
    time = _times(frame)[step]
    return frame[~((frame.OBJECT_TYPE == "AGENT") & (time == frame.TIMESTAMP))]


def test_the_real_samples_keep_their_own_50_step_grid(av1_dir: Path, maps: dict[str, str]) -> None:
    """All 43 real sequences are read, each on its own 50 distinct timestamps, jitter and all."""
    csvs = sorted(av1_dir.rglob("*.csv"))
    assert len(csvs) == 43
    for csv in csvs:
        (scenario,) = list(read_argoverse1(str(csv), maps))
        assert np.array_equal(scenario.tracks.timestamps_s, _times(pd.read_csv(csv)))
        assert scenario.num_observed_steps == 20 and scenario.tracks.num_steps == 50
        assert scenario.tracks.valid[scenario.target_indices[0]].all()


@pytest.mark.parametrize("step", [5, 19])
def test_a_missing_agent_history_row_skips_without_moving_now(
    frame: pd.DataFrame, tmp_path: Path, maps: dict[str, str], step: int
) -> None:
    times = _times(frame)
    assert round(times[19] - times[0], 3) == 1.898
    message = _error(_without_agent_step(frame, step), tmp_path, maps, "too_few_observed")
    assert f"1 observed step(s) of the sequence's 50-step grid: {step} (t = {times[step] - times[0]:.3f} s)" in message
    assert "now = step 19, t = 1.898 s" in message


def test_a_missing_agent_future_row_is_an_incomplete_future(
    frame: pd.DataFrame, tmp_path: Path, maps: dict[str, str]
) -> None:
    message = _error(_without_agent_step(frame, 33), tmp_path, maps, "incomplete_future")
    assert "1 future step(s)" in message and ": 33 (t = " in message and "now = step 19, t = 1.898 s" in message


def test_a_5_s_gap_in_the_future_is_refused(frame: pd.DataFrame, tmp_path: Path, maps: dict[str, str]) -> None:
    times = _times(frame)
    gap = frame.copy()
    gap.loc[times[30] <= gap.TIMESTAMP, "TIMESTAMP"] += 5.0  # every row of the last 20 steps: one 5 s step
    message = _error(gap, tmp_path, maps, "bad_time_base")
    assert "the step from step 29 to 30" in message and "gap" in message
    agent_only = frame.copy()
    moved = (agent_only.OBJECT_TYPE == "AGENT") & (times[30] <= agent_only.TIMESTAMP)
    agent_only.loc[moved, "TIMESTAMP"] += 5.0  # only the AGENT's rows: 70 distinct timestamps
    assert "70 time steps" in _error(agent_only, tmp_path, maps, "bad_time_base")


@pytest.mark.parametrize(("scale", "words"), [(10.0, "0.994 s (1.01 Hz)"), (1e9, "another unit"), (0.1, "(101 Hz)")])
def test_another_rate_or_unit_is_refused(
    frame: pd.DataFrame, tmp_path: Path, maps: dict[str, str], scale: float, words: str
) -> None:
    rescaled = frame.assign(TIMESTAMP=(frame.TIMESTAMP - frame.TIMESTAMP.min()) * scale + 315968203.0)
    assert words in _error(rescaled, tmp_path, maps, "bad_time_base")


def test_the_test_split_keeps_its_20_steps(frame: pd.DataFrame, tmp_path: Path, maps: dict[str, str]) -> None:
    times = _times(frame)
    scenario = _read(frame[times[19] >= frame.TIMESTAMP], tmp_path, maps)
    assert np.array_equal(scenario.tracks.timestamps_s, times[:20]) and scenario.num_observed_steps == 20
    with pytest.raises(InputError, match="30 time steps"):
        _read(frame[times[29] >= frame.TIMESTAMP], tmp_path, maps)
    with pytest.raises(InputError, match="fewer than the 20 observed steps") as caught:
        _read(frame[times[14] >= frame.TIMESTAMP], tmp_path, maps)
    assert caught.value.kind == "too_few_observed"


def test_a_stray_row_of_another_track_leaves_the_grid(
    frame: pd.DataFrame, tmp_path: Path, maps: dict[str, str]
) -> None:
    """An OTHERS row at a new timestamp: the grid is the AGENT's and AV's 50, the row dropped with a warning."""
    times = _times(frame)
    stray = frame.copy()
    row = stray.index[(stray.OBJECT_TYPE == "OTHERS") & (times[10] == stray.TIMESTAMP)][0]
    stray.loc[row, "TIMESTAMP"] = (times[10] + times[11]) / 2
    scenario = _read(stray, tmp_path, maps)
    assert np.array_equal(scenario.tracks.timestamps_s, times)
    assert [kind for kind, _ in scenario.extra["warnings"]].count("off_grid") == 1  # type: ignore[attr-defined]
    # a stray row and a missing AGENT + AV step: no 50-step grid to be found
    both = stray[~((stray.OBJECT_TYPE.isin(["AGENT", "AV"])) & (times[40] == stray.TIMESTAMP))]
    both = both[times[40] != both.TIMESTAMP]
    extra = both.iloc[[0]].assign(TIMESTAMP=(times[41] + times[42]) / 2, OBJECT_TYPE="OTHERS", TRACK_ID="x")
    message = _error(pd.concat([both, extra]), tmp_path, maps, "bad_time_base")
    assert "51 time steps" in message
