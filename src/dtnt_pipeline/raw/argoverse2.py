"""Argoverse 2 motion-forecasting reader: `scenario_<id>.parquet` + `log_map_archive_*.json` -> Scenario.

The parquet holds one row per (track, timestep): track_id, object_type, object_category, timestep,
position_x/y (metres, city frame), heading (rad), velocity_x/y (m/s), observed, scenario_id,
focal_track_id, city, and optionally start_timestamp / end_timestamp (ns) and num_timestamps.

- Tracks are in order of first appearance in the file; the grid has `num_timestamps` steps (110),
  or max(timestep) + 1 when that column is absent. `valid` is True where a row exists.
- `timestamps_s`: seconds from the scenario start. When start/end timestamps are present (and
  end > start), T evenly spaced times from 0 to (end_timestamp - start_timestamp) * 1e-9 (0.0 .. 10.9 s);
  otherwise the timestep grid at 10 Hz (timestep * 0.1 s). The absolute start is kept in
  `extra["start_timestamp_ns"]` (int, None when absent).
- `num_observed_steps`: the observed timesteps (rows with observed=True) must be 0 .. K-1; K is used (50).
- the time base (110 steps of 0.1 s, 50 observed; 50 steps in the test split) is checked (`raw.time_base`):
  another one (30 observed steps, a 110 s span) skips the scenario ("bad_time_base").
- target_indices: the focal track (`focal_track_id`, object_category 3).
- object types: vehicle/bus -> VEHICLE, pedestrian -> PEDESTRIAN, cyclist/motorcyclist -> CYCLIST,
  anything else -> OTHER; track "AV" -> AV.
- extra: "warnings" list of (kind, sentence); "lane_graph" (see argoverse2_map.Av2Map);
  "object_categories" (A,) int8 (0 track fragment, 1 unscored, 2 scored, 3 focal);
  "object_type_names" (A,) str as in the file; "scored_indices" (K,) int64 (category 2);
  "drivable_areas" CSR dict; "map_path" str.
- Positions that are NaN/inf: fatal on a valid step of the focal track; elsewhere those rows are
  dropped (left invalid) with a "non_finite" warning.

The map: see `argoverse2_map` (lane centerlines with left/right boundaries as children, crosswalks).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from dtnt_pipeline.errors import InputError, StageError
from dtnt_pipeline.raw.argoverse2_map import Av2Map, find_map_file, read_av2_map
from dtnt_pipeline.raw.scenario import AgentType, Scenario, Tracks
from dtnt_pipeline.raw.time_base import check_time_base

DATASET = "argoverse2"
FILE_PATTERN = "scenario_*.parquet"
AV_TRACK_ID = "AV"
FOCAL_CATEGORY = 3
SCORED_CATEGORY = 2
STEP_S = 0.1
MAX_STEPS = 10_000  # guards the (A, T) allocation against a corrupt timestep / num_timestamps

FLOAT_COLUMNS = ("position_x", "position_y", "heading", "velocity_x", "velocity_y")
INT_COLUMNS = ("timestep", "object_category")
STRING_COLUMNS = ("track_id", "object_type", "scenario_id", "focal_track_id", "city")
REQUIRED_COLUMNS = (*STRING_COLUMNS, *INT_COLUMNS, *FLOAT_COLUMNS, "observed")
OPTIONAL_COLUMNS = ("start_timestamp", "end_timestamp", "num_timestamps")

OBJECT_TYPES = {
    "vehicle": AgentType.VEHICLE,
    "bus": AgentType.VEHICLE,
    "pedestrian": AgentType.PEDESTRIAN,
    "cyclist": AgentType.CYCLIST,
    "motorcyclist": AgentType.CYCLIST,
}


def find_inputs(paths: Sequence[Path]) -> list[str]:
    """Scenario parquet files under `paths`: directories searched recursively for `scenario_*.parquet`,
    files taken as given; sorted absolute paths without duplicates. StageError for a missing path."""
    found: set[str] = set()
    for path in map(Path, paths):
        if path.is_dir():
            found.update(os.path.abspath(p) for p in path.rglob(FILE_PATTERN) if p.is_file())
        elif path.is_file():
            found.add(os.path.abspath(path))
        else:
            raise StageError(f"Input path {path} does not exist.")
    return sorted(found)


def read_argoverse2(path: str) -> Iterator[Scenario]:
    """Yield the one Scenario in `path` (a scenario parquet); InputError for a bad input."""
    yield load_scenario(path)


@dataclass(frozen=True)
class _Rows:
    """Per-row columns after validation: track (R,) int64 index into `track_ids`, step (R,) int64,
    xy (R, 2) / heading (R,) / velocity (R, 2) float64, observed (R,) bool, category (R,) int64,
    type_names (R,) str; track_ids (A,) str in order of first appearance."""

    track: np.ndarray
    step: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    observed: np.ndarray
    category: np.ndarray
    type_names: np.ndarray
    track_ids: np.ndarray


def load_scenario(path: str) -> Scenario:
    """Read one scenario parquet and its map archive into a Scenario (world frame, metres)."""
    file = Path(path)
    table = _read_table(file)
    scenario_id = _scenario_id(table, file)
    rows = _rows(table, scenario_id)
    warnings: list[tuple[str, str]] = []
    tracks, focal, num_observed = _grid(table, rows, scenario_id, warnings)
    map_file = find_map_file(file, scenario_id)
    av2_map = read_av2_map(map_file, scenario_id)
    warnings.extend(av2_map.warnings)
    return Scenario(
        scenario_id=scenario_id,
        dataset=DATASET,
        city=_single_string(table, "city", scenario_id),
        tracks=tracks,
        map_polylines=av2_map.polylines,
        target_indices=np.array([focal], dtype=np.int64),
        num_observed_steps=num_observed,
        source_path=str(file),
        extra=_extra(table, rows, focal, av2_map, map_file, warnings),
    )


def _grid(table: pa.Table, rows: _Rows, scenario_id: str, warnings: list[tuple[str, str]]) -> tuple[Tracks, int, int]:
    """Checked (A, T) tracks, the focal track's index and the number of observed steps."""
    num_steps = _num_steps(table, rows, scenario_id)
    _check_duplicates(rows, num_steps, scenario_id)
    num_observed = _num_observed(rows, scenario_id)
    focal = _focal_index(table, rows, scenario_id)
    keep = _finite_rows(rows, focal, scenario_id, warnings)
    timestamps_s = _timestamps(table, num_steps)
    check_time_base(DATASET, timestamps_s, num_observed, f"scenario {scenario_id}", scenario_id)
    tracks = _tracks(rows, keep, num_steps, timestamps_s)
    _check_observed(tracks, focal, num_observed, scenario_id)
    return tracks, focal, num_observed


def _extra(
    table: pa.Table,
    rows: _Rows,
    focal: int,
    av2_map: Av2Map,
    map_file: Path,
    warnings: list[tuple[str, str]],
) -> dict[str, object]:
    """Scenario.extra: warnings, lane graph, drivable areas, per-track categories (see module docstring)."""
    categories = _per_track(rows, rows.category).astype(np.int8)
    if categories[focal] != FOCAL_CATEGORY:
        warnings.append(
            (
                "focal_category",
                f"The focal track {rows.track_ids[focal]} has object_category {int(categories[focal])}, "
                f"not {FOCAL_CATEGORY}; focal_track_id was used.",
            )
        )
    return {
        "warnings": warnings,
        "lane_graph": av2_map.lane_graph,
        "drivable_areas": av2_map.drivable_areas,
        "object_categories": categories,
        "object_type_names": _per_track(rows, rows.type_names),
        "scored_indices": np.flatnonzero(categories == SCORED_CATEGORY).astype(np.int64),
        "map_path": str(map_file),
        "start_timestamp_ns": _start_ns(table),
    }


def _read_table(file: Path) -> pa.Table:
    """The needed columns of `file`; InputError for an empty, unreadable or incomplete file."""
    if file.stat().st_size == 0:
        raise InputError("empty_file", f"The scenario file {file.name} is empty (0 bytes).")
    try:
        parquet = pq.ParquetFile(file)
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputError("undecodable", f"{file.name} is not a readable Parquet file: {exc}.") from exc
    with parquet:
        schema = parquet.schema_arrow
        _check_columns(schema, file)
        _check_types(schema, file)
        table = parquet.read(columns=[*REQUIRED_COLUMNS, *(n for n in OPTIONAL_COLUMNS if n in schema.names)])
    if table.num_rows == 0:
        raise InputError("empty_file", f"The scenario file {file.name} has no rows.")
    return table


def _check_columns(schema: pa.Schema, file: Path) -> None:
    """InputError("missing_column") naming every required column the file lacks."""
    missing = [name for name in REQUIRED_COLUMNS if name not in schema.names]
    if missing:
        raise InputError("missing_column", f"The scenario file {file.name} lacks the column(s) {', '.join(missing)}.")


def _check_types(schema: pa.Schema, file: Path) -> None:
    """InputError("bad_value") when a numeric column has a non-numeric type."""
    bad = [
        f"{name} ({schema.field(name).type})"
        for name in (*FLOAT_COLUMNS, *INT_COLUMNS, *OPTIONAL_COLUMNS)
        if name in schema.names and not _is_numeric(schema.field(name).type)
    ]
    if not pa.types.is_boolean(schema.field("observed").type):
        bad.append(f"observed ({schema.field('observed').type}, expected bool)")
    if bad:
        raise InputError(
            "bad_value", f"The scenario file {file.name} has non-numeric column type(s): {', '.join(bad)}."
        )


def _is_numeric(dtype: pa.DataType) -> bool:
    """True for integer and floating types (a float integer column must hold whole numbers: `_whole`)."""
    return bool(pa.types.is_integer(dtype) or pa.types.is_floating(dtype))


def _whole(table: pa.Table, name: str, scenario_id: str) -> np.ndarray:
    """An integer column (INT_COLUMNS) as int64; a float column is accepted when every value is a whole
    number (5.0), InputError("bad_value") naming the first fraction (5.5) or non-finite value otherwise."""
    values = table.column(name).to_numpy()
    if np.issubdtype(values.dtype, np.integer):
        return values.astype(np.int64)
    values = values.astype(np.float64)
    bad = ~np.isfinite(values) | (np.floor(values) != values) | (np.abs(values) > np.iinfo(np.int64).max / 2)
    if bad.any():
        raise InputError(
            "bad_value",
            f"The column {name} holds {int(bad.sum())} value(s) that are not whole numbers (e.g. "
            f"{values[bad][0]!r}); {name} counts in whole steps (0, 1, 2, ...).",
            scenario_id=scenario_id,
        )
    return values.astype(np.int64)


def _unique_strings(table: pa.Table, name: str) -> list[str]:
    """The distinct non-null values of a column, as str."""
    column = table.column(name)
    if not pa.types.is_string(column.type) and not pa.types.is_large_string(column.type):
        column = pc.cast(column, pa.string())
    return [str(v) for v in pc.unique(column.drop_null()).to_pylist()]


def _single_string(table: pa.Table, name: str, scenario_id: str | None) -> str:
    """The one value a per-scenario column holds; InputError("bad_value") for none or several."""
    values = _unique_strings(table, name)
    if len(values) != 1:
        shown = ", ".join(values[:5]) or "none"
        raise InputError(
            "bad_value",
            f"The column {name} must hold one value for the whole scenario, found {len(values)}: {shown}.",
            scenario_id=scenario_id,
        )
    return values[0]


def _scenario_id(table: pa.Table, file: Path) -> str:
    """The scenario_id column's value, checked against the file name scenario_<id>.parquet."""
    scenario_id = _single_string(table, "scenario_id", None)
    expected = file.stem.removeprefix("scenario_")
    if scenario_id != expected:
        raise InputError(
            "bad_value",
            f"The scenario_id column says {scenario_id!r} but the file name {file.name} says {expected!r}.",
            scenario_id=scenario_id,
        )
    return scenario_id


def _numpy(table: pa.Table, name: str, dtype: type) -> np.ndarray:
    """A column as a numpy array of `dtype` (nulls become NaN for floats)."""
    return np.asarray(table.column(name).to_numpy(), dtype=dtype)


def _require_no_nulls(table: pa.Table, names: Sequence[str], scenario_id: str) -> None:
    """InputError("bad_value") when an identifying column has nulls."""
    with_nulls = [name for name in names if table.column(name).null_count]
    if with_nulls:
        raise InputError(
            "bad_value",
            f"The column(s) {', '.join(with_nulls)} have empty (null) entries.",
            scenario_id=scenario_id,
        )


def _encode(table: pa.Table, name: str) -> tuple[np.ndarray, np.ndarray]:
    """A string column as (R,) int64 codes and the (U,) str values in order of first appearance."""
    column = table.column(name)
    if not pa.types.is_string(column.type) and not pa.types.is_large_string(column.type):
        column = pc.cast(column, pa.string())
    encoded = pc.dictionary_encode(column).combine_chunks()
    codes = np.asarray(encoded.indices.to_numpy(zero_copy_only=False), dtype=np.int64)
    return codes, np.array(encoded.dictionary.to_pylist(), dtype=object)


def _rows(table: pa.Table, scenario_id: str) -> _Rows:
    """The per-row columns as numpy arrays."""
    _require_no_nulls(table, ("track_id", "timestep", "object_category", "observed"), scenario_id)
    track, track_ids = _encode(table, "track_id")
    type_codes, type_values = _encode(table, "object_type")
    return _Rows(
        track=track,
        step=_whole(table, "timestep", scenario_id),
        xy=np.stack([_numpy(table, "position_x", np.float64), _numpy(table, "position_y", np.float64)], 1),
        heading=_numpy(table, "heading", np.float64),
        velocity=np.stack([_numpy(table, "velocity_x", np.float64), _numpy(table, "velocity_y", np.float64)], 1),
        observed=_numpy(table, "observed", np.bool_),
        category=_whole(table, "object_category", scenario_id),
        type_names=type_values[type_codes],
        track_ids=track_ids,
    )


def _declared_steps(table: pa.Table, scenario_id: str) -> int | None:
    """The num_timestamps value (None when the column is absent); InputError unless one whole number."""
    if "num_timestamps" not in table.column_names:
        return None
    values = pc.unique(table.column("num_timestamps").drop_null()).to_pylist()
    if len(values) != 1 or not float(values[0]).is_integer():
        raise InputError(
            "bad_value",
            f"The column num_timestamps must hold one whole number, found {values[:5]}.",
            scenario_id=scenario_id,
        )
    return int(values[0])


def _num_steps(table: pa.Table, rows: _Rows, scenario_id: str) -> int:
    """T: the num_timestamps value, else max(timestep) + 1; every timestep must lie in [0, T)."""
    declared = _declared_steps(table, scenario_id)
    num_steps = int(rows.step.max()) + 1 if declared is None else declared
    outside = (rows.step < 0) | (rows.step >= num_steps)
    if outside.any():
        raise InputError(
            "bad_value",
            f"{int(outside.sum())} row(s) have a timestep outside 0..{num_steps - 1} "
            f"(e.g. {int(rows.step[outside][0])}).",
            scenario_id=scenario_id,
        )
    if num_steps > MAX_STEPS:
        raise InputError(
            "bad_value",
            f"The scenario has {num_steps} timesteps, more than the {MAX_STEPS} this reader accepts.",
            scenario_id=scenario_id,
        )
    return num_steps


def _check_duplicates(rows: _Rows, num_steps: int, scenario_id: str) -> None:
    """InputError("duplicate_timestamp") when a track has two rows at one timestep."""
    flat = rows.track * num_steps + rows.step
    counts = np.bincount(flat, minlength=len(rows.track_ids) * num_steps)
    repeated = np.flatnonzero(counts > 1)
    if len(repeated):
        track, step = divmod(int(repeated[0]), num_steps)
        raise InputError(
            "duplicate_timestamp",
            f"Track {rows.track_ids[track]} has {int(counts[repeated[0]])} rows at timestep {step} "
            f"({len(repeated)} repeated (track, timestep) pair(s) in all).",
            scenario_id=scenario_id,
        )


def _num_observed(rows: _Rows, scenario_id: str) -> int:
    """K such that exactly the timesteps 0 .. K-1 are marked observed."""
    observed_steps = np.unique(rows.step[rows.observed])
    num_observed = int(observed_steps[-1]) + 1 if len(observed_steps) else 0
    inconsistent = rows.observed != (rows.step < num_observed)
    if inconsistent.any():
        raise InputError(
            "bad_value",
            f"The observed column is not true exactly for timesteps 0..{num_observed - 1}: "
            f"{int(inconsistent.sum())} row(s) disagree.",
            scenario_id=scenario_id,
        )
    if num_observed < 2:
        raise InputError(
            "too_few_observed",
            f"Only {num_observed} timestep(s) are marked observed; at least 2 are needed.",
            scenario_id=scenario_id,
        )
    return num_observed


def _focal_index(table: pa.Table, rows: _Rows, scenario_id: str) -> int:
    """The track index of focal_track_id; InputError("no_target") when it is missing."""
    values = _unique_strings(table, "focal_track_id")
    if len(values) != 1:
        raise InputError(
            "no_target",
            f"The focal_track_id column should name one track, it names {len(values)}.",
            scenario_id=scenario_id,
        )
    matches = np.flatnonzero(rows.track_ids == values[0])
    if not len(matches):
        raise InputError(
            "no_target",
            f"The focal track {values[0]} (focal_track_id) has no rows in the scenario.",
            scenario_id=scenario_id,
        )
    return int(matches[0])


def _finite_rows(rows: _Rows, focal: int, scenario_id: str, warnings: list[tuple[str, str]]) -> np.ndarray:
    """(R,) bool rows with finite positions; fatal for the focal track, else a warning."""
    finite = np.isfinite(rows.xy).all(axis=1)
    if finite.all():
        return finite
    bad_focal = ~finite & (rows.track == focal)
    if bad_focal.any():
        steps = ", ".join(str(s) for s in rows.step[bad_focal][:5])
        raise InputError(
            "non_finite",
            f"The focal track {rows.track_ids[focal]} has NaN/inf positions at timestep(s) {steps}.",
            scenario_id=scenario_id,
        )
    bad_tracks = np.unique(rows.track[~finite])
    names = ", ".join(str(rows.track_ids[t]) for t in bad_tracks[:5])
    warnings.append(
        (
            "non_finite",
            f"Dropped {int((~finite).sum())} row(s) with NaN/inf positions from {len(bad_tracks)} track(s): {names}.",
        )
    )
    return finite


def _tracks(rows: _Rows, keep: np.ndarray, num_steps: int, timestamps_s: np.ndarray) -> Tracks:
    """Scatter the kept rows onto the (A, T) grid."""
    num_tracks = len(rows.track_ids)
    track, step = rows.track[keep], rows.step[keep]
    positions = np.full((num_tracks, num_steps, 2), np.nan)
    headings = np.full((num_tracks, num_steps), np.nan)
    velocities = np.full((num_tracks, num_steps, 2), np.nan)
    valid = np.zeros((num_tracks, num_steps), dtype=bool)
    positions[track, step] = rows.xy[keep]
    headings[track, step] = rows.heading[keep]
    velocities[track, step] = rows.velocity[keep]
    valid[track, step] = True
    return Tracks(
        track_ids=rows.track_ids.astype(object),
        object_types=_agent_types(rows),
        positions_m=positions,
        valid=valid,
        headings_rad=headings,
        velocities_mps=velocities,
        timestamps_s=timestamps_s,
    )


def _per_track(rows: _Rows, values: np.ndarray) -> np.ndarray:
    """(A,) the value at each track's first row."""
    _, first = np.unique(rows.track, return_index=True)
    return values[first]


def _agent_types(rows: _Rows) -> np.ndarray:
    """(A,) int8 AgentType from each track's object_type; the "AV" track is AV."""
    names = _per_track(rows, rows.type_names)
    types = np.array([int(OBJECT_TYPES.get(str(n), AgentType.OTHER)) for n in names], dtype=np.int8)
    types[rows.track_ids == AV_TRACK_ID] = int(AgentType.AV)
    return types


def _start_end_ns(table: pa.Table) -> tuple[float, float] | None:
    """(start, end) timestamps in ns when both columns are present, finite and end > start."""
    if "start_timestamp" not in table.column_names or "end_timestamp" not in table.column_names:
        return None
    start = pc.min(table.column("start_timestamp")).as_py()
    end = pc.max(table.column("end_timestamp")).as_py()
    if start is None or end is None or not np.isfinite([start, end]).all() or end <= start:
        return None
    return float(start), float(end)


def _timestamps(table: pa.Table, num_steps: int) -> np.ndarray:
    """(T,) float64 seconds from the scenario start: 0 .. (end - start) ns evenly spaced, else 0.1 s steps."""
    span = _start_end_ns(table)
    if span is None:
        return np.arange(num_steps, dtype=np.float64) * STEP_S
    return np.linspace(0.0, (span[1] - span[0]) * 1e-9, num_steps)


def _start_ns(table: pa.Table) -> int | None:
    """The scenario's start timestamp in ns, or None."""
    span = _start_end_ns(table)
    return None if span is None else round(span[0])


def _check_observed(tracks: Tracks, focal: int, num_observed: int, scenario_id: str) -> None:
    """InputError("too_few_observed") unless the focal track has >= 2 valid observed steps incl. the last."""
    history = tracks.valid[focal, :num_observed]
    if history.sum() < 2 or not history[-1]:
        raise InputError(
            "too_few_observed",
            f"The focal track {tracks.track_ids[focal]} has {int(history.sum())} valid observed step(s) "
            f"and is {'' if history[-1] else 'not '}valid at the last observed step {num_observed - 1}; "
            "at least 2, including that step, are needed.",
            scenario_id=scenario_id,
        )
