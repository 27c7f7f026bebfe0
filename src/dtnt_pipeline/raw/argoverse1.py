"""Argoverse 1 motion-forecasting CSVs (`TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME`) with city maps.

A sequence has 50 timestamps (20 observed + 30 future; test files only the 20 observed), not always evenly
spaced; the AGENT track is the target, seen at every one of them; the AV's TRACK_ID is all zeros. The scenario id
is the file stem. The time grid is the sequence's timestamps, checked against the format's
(`raw.argoverse1_grid`, `raw.time_base`).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.raw.argoverse1_grid import (
    check_agent_steps,
    check_encoding,
    check_file_size,
    check_grid_size,
    sequence_time_base,
)
from dtnt_pipeline.raw.argoverse1_map import CityMap, load_city_map
from dtnt_pipeline.raw.scenario import AgentType, Scenario, Tracks
from dtnt_pipeline.raw.time_base import FORMAT_TIME_BASES
from dtnt_pipeline.raw.validate import CHECKED_MAP

COLUMNS = ("TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y", "CITY_NAME")
NUM_OBSERVED_STEPS = FORMAT_TIME_BASES["argoverse1"].num_observed  # 20
NUM_FUTURE_STEPS = FORMAT_TIME_BASES["argoverse1"].num_future  # 30
_TYPES = {"AGENT": AgentType.VEHICLE, "AV": AgentType.AV, "OTHERS": AgentType.OTHER}
_CONVERT = pacsv.ConvertOptions(
    column_types={
        "TIMESTAMP": pa.float64(),
        "X": pa.float64(),
        "Y": pa.float64(),
        "TRACK_ID": pa.string(),
        "OBJECT_TYPE": pa.string(),
        "CITY_NAME": pa.string(),
    },
    strings_can_be_null=False,
)


def find_inputs(paths: Sequence[Path]) -> list[str]:
    """Every `*.csv` under `paths` (files or directories, searched recursively), sorted, de-duplicated."""
    found: set[str] = set()
    for path in paths:
        path = Path(path)
        if path.is_dir():
            found.update(str(p) for p in path.rglob("*.csv") if p.is_file())
        else:
            found.add(str(path))
    return sorted(found)


def read_argoverse1(path: str, city_maps: dict[str, str]) -> Iterator[Scenario]:
    """Read one forecasting CSV; `city_maps` maps city name -> vector-map XML path (see find_city_maps)."""
    scenario_id = Path(path).stem
    check_file_size(path, scenario_id)
    check_encoding(path, scenario_id)
    table = _read_csv(path, scenario_id)
    yield _build_scenario(table, path, scenario_id, city_maps)


def _read_csv(path: str, scenario_id: str) -> dict[str, np.ndarray]:
    if os.stat(path).st_size == 0:
        raise InputError("empty_file", f"{path} is empty (0 bytes)", scenario_id=scenario_id)
    try:
        table = pacsv.read_csv(path, convert_options=_CONVERT)
    except pa.ArrowInvalid as exc:
        text = str(exc)
        kind = "empty_file" if "Empty CSV file" in text else "bad_value"
        raise InputError(
            kind, f"{path} could not be read as an Argoverse 1 CSV: {text}", scenario_id=scenario_id
        ) from exc
    missing = [c for c in COLUMNS if c not in table.column_names]
    if missing:
        raise InputError(
            "missing_column",
            f"{path} lacks the column(s) {', '.join(missing)} (has: {', '.join(table.column_names)}); "
            f"Argoverse 1 CSVs have {','.join(COLUMNS)}",
            scenario_id=scenario_id,
        )
    if table.num_rows == 0:
        raise InputError("empty_file", f"{path} has a header but no rows", scenario_id=scenario_id)
    return {c: table.column(c).to_numpy(zero_copy_only=False) for c in COLUMNS}


def _drop_rows(columns: dict[str, np.ndarray], keep: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[keep] for k, v in columns.items()}


def _check_finite(
    cols: dict[str, np.ndarray], is_target: np.ndarray, path: str, sid: str, warnings: list[tuple[str, str]]
) -> dict[str, np.ndarray]:
    finite = np.isfinite(cols["X"]) & np.isfinite(cols["Y"]) & np.isfinite(cols["TIMESTAMP"])
    if finite.all():
        return cols
    if not finite[is_target].all():
        bad = int(np.flatnonzero(~finite & is_target)[0])
        raise InputError(
            "non_finite",
            f"{path}: the AGENT has a non-finite coordinate or timestamp in data row "
            f"{bad + 1} (X={cols['X'][bad]}, Y={cols['Y'][bad]})",
            scenario_id=sid,
        )
    warnings.append(
        (
            "non_finite",
            f"{path}: {int((~finite).sum())} row(s) of other tracks with non-finite values were dropped",
        )
    )
    return _drop_rows(cols, finite)


def _target_track(cols: dict[str, np.ndarray], path: str, sid: str) -> str:
    agent_ids = np.unique(cols["TRACK_ID"][cols["OBJECT_TYPE"] == "AGENT"])
    if len(agent_ids) == 0:
        raise InputError(
            "no_target",
            f"{path} has no row with OBJECT_TYPE AGENT, so there is no target to predict",
            scenario_id=sid,
        )
    if len(agent_ids) > 1:
        raise InputError(
            "bad_value",
            f"{path} has {len(agent_ids)} AGENT tracks ({', '.join(agent_ids[:3])}...); Argoverse 1 has exactly one",
            scenario_id=sid,
        )
    return str(agent_ids[0])


def _dedupe(
    cols: dict[str, np.ndarray],
    track_index: np.ndarray,
    step: np.ndarray,
    target: int,
    path: str,
    sid: str,
    warnings: list[tuple[str, str]],
) -> np.ndarray:
    key = track_index.astype(np.int64) * 1_000_000 + step
    _, first, counts = np.unique(key, return_index=True, return_counts=True)
    if (counts == 1).all():
        return np.ones(len(key), dtype=bool)
    dup_keys = np.unique(key)[counts > 1]
    if np.any(dup_keys // 1_000_000 == target):
        t = cols["TIMESTAMP"][np.isin(key, dup_keys[dup_keys // 1_000_000 == target])][0]
        raise InputError(
            "duplicate_timestamp",
            f"{path}: the AGENT has more than one row at TIMESTAMP {float(t)}",
            scenario_id=sid,
        )
    warnings.append(
        (
            "duplicate_timestamp",
            f"{path}: {int((counts - 1).sum())} duplicate row(s) of other tracks "
            "(same TRACK_ID and TIMESTAMP) were dropped, keeping the first",
        )
    )
    keep = np.zeros(len(key), dtype=bool)
    keep[first] = True
    return keep


def _build_scenario(cols: dict[str, np.ndarray], path: str, sid: str, city_maps: dict[str, str]) -> Scenario:
    warnings: list[tuple[str, str]] = []
    target_id = _target_track(cols, path, sid)
    is_target = cols["TRACK_ID"] == target_id
    finite = _check_finite(cols, is_target, path, sid, warnings)
    if finite is not cols:  # rows were dropped
        cols, is_target = finite, finite["TRACK_ID"] == target_id
    cols, times = sequence_time_base(cols, is_target, path, sid, warnings)
    step = np.searchsorted(times, cols["TIMESTAMP"])
    unique_ids, first_row, track_index = np.unique(cols["TRACK_ID"], return_index=True, return_inverse=True)
    check_grid_size(len(unique_ids), len(times), path, sid)
    order = np.argsort(first_row, kind="stable")  # tracks in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    track_index = rank[track_index]
    track_ids = unique_ids[order]
    target = int(np.flatnonzero(track_ids == target_id)[0])
    keep = _dedupe(cols, track_index, step, target, path, sid, warnings)
    tracks = _tracks(cols, keep, track_index, step, track_ids, times)
    check_agent_steps(tracks.valid[target], times, path, sid)
    city = _city(cols, path, sid)
    if city not in city_maps:
        raise InputError(
            "unknown_city",
            f"{path} is in city {city!r}, which has no map file "
            f"pruned_argoverse_{city}_<number>_vector_map.xml in the map directory (cities with "
            f"maps: {', '.join(sorted(city_maps)) or 'none'})",
            scenario_id=sid,
        )
    city_map = load_city_map(city_maps[city])
    return Scenario(
        scenario_id=sid,
        dataset="argoverse1",
        city=city,
        tracks=tracks,
        map_polylines=city_map.polylines,
        target_indices=np.array([target], dtype=np.int64),
        num_observed_steps=NUM_OBSERVED_STEPS,
        source_path=path,
        extra=_extra(warnings, city_map),
        map_index=city_map.index,
    )


def _extra(warnings: list[tuple[str, str]], city_map: CityMap) -> dict[str, object]:
    """Scenario.extra: the file's warnings (the city map's own are CityMap.warnings, recorded once per map) and,
    for a city map found clean when loaded, its bounds (raw.validate.CHECKED_MAP: not checked per scenario)."""
    extra: dict[str, object] = {"warnings": warnings}
    if city_map.clean_bounds is not None:
        extra[CHECKED_MAP] = (city_map.polylines, city_map.clean_bounds)
    return extra


def _tracks(
    cols: dict[str, np.ndarray],
    keep: np.ndarray,
    track_index: np.ndarray,
    step: np.ndarray,
    track_ids: np.ndarray,
    times: np.ndarray,
) -> Tracks:
    num_tracks, num_steps = len(track_ids), len(times)
    positions = np.full((num_tracks, num_steps, 2), np.nan)
    valid = np.zeros((num_tracks, num_steps), dtype=bool)
    rows, cols_t = track_index[keep], step[keep]
    positions[rows, cols_t, 0] = cols["X"][keep]
    positions[rows, cols_t, 1] = cols["Y"][keep]
    valid[rows, cols_t] = True
    types = np.zeros(num_tracks, dtype=np.int8)
    # each track's type is its last kept row's (as a per-row assignment would leave it): one lookup per track
    last_row = np.full(num_tracks, -1)
    np.maximum.at(last_row, rows, np.flatnonzero(keep))
    seen = np.flatnonzero(last_row >= 0)
    types[seen] = [_TYPES.get(t, AgentType.OTHER) for t in cols["OBJECT_TYPE"][last_row[seen]]]
    return Tracks(
        track_ids=track_ids.astype(object),
        object_types=types,
        positions_m=positions,
        valid=valid,
        headings_rad=np.full((num_tracks, num_steps), np.nan),
        velocities_mps=np.full((num_tracks, num_steps, 2), np.nan),
        timestamps_s=times.astype(np.float64),
    )


def _city(cols: dict[str, np.ndarray], path: str, sid: str) -> str:
    names = cols["CITY_NAME"]
    cities = names[:1] if len(names) and (names == names[0]).all() else np.unique(names)
    if len(cities) != 1:
        raise InputError(
            "bad_value",
            f"{path} names {len(cities)} cities ({', '.join(map(str, cities[:3]))}); a sequence lies in one city",
            scenario_id=sid,
        )
    return str(cities[0])
