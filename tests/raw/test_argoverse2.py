"""Argoverse 2 reader on the real sample, and one test per bad-input kind (modified copies in tmp_path)."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.errors import InputError, StageError
from dtnt_pipeline.raw.argoverse2 import find_inputs, load_scenario, read_argoverse2
from dtnt_pipeline.raw.argoverse2_map import midpoint_line
from dtnt_pipeline.raw.scenario import AgentType, PolylineKind, Scenario

SCENARIO_ID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
NUM_STEPS = 110


@pytest.fixture(scope="module")
def sample_dir(av2_dir: Path) -> Path:
    """The real sample's directory."""
    return av2_dir / SCENARIO_ID


@pytest.fixture(scope="module")
def table(sample_dir: Path) -> pa.Table:
    """The real scenario parquet as an Arrow table."""
    return pq.read_table(sample_dir / f"scenario_{SCENARIO_ID}.parquet")


@pytest.fixture(scope="module")
def archive(sample_dir: Path) -> dict[str, Any]:
    """The real map archive as decoded JSON."""
    with open(sample_dir / f"log_map_archive_{SCENARIO_ID}.json") as handle:
        data: dict[str, Any] = json.load(handle)
    return data


@pytest.fixture(scope="module")
def scenario(sample_dir: Path) -> Scenario:
    """The real sample, read once."""
    (result,) = list(read_argoverse2(str(sample_dir / f"scenario_{SCENARIO_ID}.parquet")))
    return result


def write_case(
    tmp_path: Path,
    table: pa.Table | None,
    archive: dict[str, Any] | None,
    *,
    map_text: str | None = None,
    raw_bytes: bytes | None = None,
) -> str:
    """Write a scenario directory (parquet + map archive; None omits a part); returns the parquet path."""
    folder = tmp_path / SCENARIO_ID
    folder.mkdir(exist_ok=True)
    path = folder / f"scenario_{SCENARIO_ID}.parquet"
    if raw_bytes is not None:
        path.write_bytes(raw_bytes)
    elif table is not None:
        pq.write_table(table, path)
    if map_text is None and archive is not None:
        map_text = json.dumps(archive)
    if map_text is not None:
        (folder / f"log_map_archive_{SCENARIO_ID}.json").write_text(map_text)
    return str(path)


def expect_error(path: str, kind: str, *words: str) -> InputError:
    """Reading `path` raises InputError of `kind` whose message contains every word."""
    with pytest.raises(InputError) as info:
        list(read_argoverse2(path))
    assert info.value.kind == kind, info.value.message
    for word in words:
        assert word in info.value.message
    return info.value


def replace_column(table: pa.Table, name: str, values: Any) -> pa.Table:
    """`table` with column `name` replaced by `values`."""
    return table.set_column(table.column_names.index(name), name, pa.array(values))


def focal_id(table: pa.Table) -> str:
    """The focal track id of the table."""
    return str(table.column("focal_track_id")[0].as_py())


def point_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(n,) distance of each of (n, 2) points to the (m, 2) polyline."""
    start, seg = line[:-1], np.diff(line, axis=0)
    rel = points[:, None] - start[None]
    t = np.clip((rel * seg[None]).sum(-1) / np.maximum((seg * seg).sum(-1), 1e-12)[None], 0.0, 1.0)
    return np.asarray(np.linalg.norm(rel - t[..., None] * seg[None], axis=-1).min(axis=1))


def warnings_of(scenario: Scenario) -> list[tuple[str, str]]:
    """The reader's warnings list."""
    warnings = scenario.extra["warnings"]
    assert isinstance(warnings, list)
    return warnings


def indices(mask: np.ndarray) -> list[int]:
    """Positions where `mask` is True, as ints."""
    return [int(i) for i in np.flatnonzero(mask)]


def xy(points: list[dict[str, float]]) -> np.ndarray:
    """JSON points -> (n, 2)."""
    return np.array([(p["x"], p["y"]) for p in points])


# ----------------------------------------------------------------------------- the real sample


def test_find_inputs(av2_dir: Path, sample_dir: Path, tmp_path: Path) -> None:
    parquet = sample_dir / f"scenario_{SCENARIO_ID}.parquet"
    assert find_inputs([av2_dir]) == [str(parquet)]
    assert find_inputs([av2_dir, parquet, sample_dir]) == [str(parquet)]
    assert find_inputs([tmp_path]) == []
    with pytest.raises(StageError):
        find_inputs([tmp_path / "nowhere"])


def test_shapes_and_metadata(scenario: Scenario, table: pa.Table) -> None:
    tracks = scenario.tracks
    num_tracks = len(pc.unique(table.column("track_id")))
    assert scenario.scenario_id == SCENARIO_ID
    assert scenario.dataset == "argoverse2"
    assert scenario.city == table.column("city")[0].as_py()
    assert tracks.positions_m.shape == (num_tracks, NUM_STEPS, 2)
    assert tracks.velocities_mps.shape == (num_tracks, NUM_STEPS, 2)
    assert tracks.valid.shape == tracks.headings_rad.shape == (num_tracks, NUM_STEPS)
    assert tracks.track_ids.shape == tracks.object_types.shape == (num_tracks,)
    assert tracks.valid.sum() == table.num_rows
    assert warnings_of(scenario) == []


def test_focal_track_and_observed(scenario: Scenario, table: pa.Table) -> None:
    (focal,) = scenario.target_indices
    assert scenario.tracks.track_ids[focal] == focal_id(table)
    categories = scenario.extra["object_categories"]
    assert isinstance(categories, np.ndarray) and categories[focal] == 3
    assert scenario.num_observed_steps == 50
    observed_steps = np.unique(table.column("timestep").to_numpy()[table.column("observed").to_numpy()])
    np.testing.assert_array_equal(observed_steps, np.arange(50))
    assert scenario.tracks.valid[focal, :50].all()


def test_values_at_track_and_timestep(scenario: Scenario, table: pa.Table) -> None:
    tracks = scenario.tracks
    index = {tid: i for i, tid in enumerate(tracks.track_ids)}
    rows = np.array([index[t] for t in table.column("track_id").to_pylist()])
    steps = table.column("timestep").to_numpy()
    assert tracks.valid[rows, steps].all()
    for axis, name in enumerate(("position_x", "position_y")):
        np.testing.assert_array_equal(tracks.positions_m[rows, steps, axis], table.column(name).to_numpy())
    for axis, name in enumerate(("velocity_x", "velocity_y")):
        np.testing.assert_array_equal(tracks.velocities_mps[rows, steps, axis], table.column(name).to_numpy())
    np.testing.assert_array_equal(tracks.headings_rad[rows, steps], table.column("heading").to_numpy())
    assert np.isnan(tracks.positions_m[~tracks.valid]).all()


def test_timestamps(scenario: Scenario, table: pa.Table) -> None:
    times = scenario.tracks.timestamps_s
    assert times.shape == (NUM_STEPS,)
    assert times[0] == 0.0
    np.testing.assert_allclose(np.diff(times), 0.1, atol=1e-9)
    assert scenario.extra["start_timestamp_ns"] == round(table.column("start_timestamp")[0].as_py())


def test_object_types(scenario: Scenario, table: pa.Table) -> None:
    tracks = scenario.tracks
    pairs = zip(table.column("track_id").to_pylist(), table.column("object_type").to_pylist(), strict=True)
    types = dict(pairs)
    expected = {"vehicle": AgentType.VEHICLE, "pedestrian": AgentType.PEDESTRIAN, "bus": AgentType.VEHICLE}
    for tid, code in zip(tracks.track_ids, tracks.object_types, strict=True):
        if tid == "AV":
            assert code == AgentType.AV
        else:
            assert code == expected.get(types[tid], AgentType.OTHER)
    assert (tracks.object_types == AgentType.AV).sum() == 1


def test_every_lane_with_boundary_children(scenario: Scenario, archive: dict[str, Any]) -> None:
    polylines = scenario.map_polylines
    centers = indices(polylines.kinds == PolylineKind.LANE_CENTERLINE)
    assert sorted(polylines.ids[centers]) == sorted(archive["lane_segments"])
    for index in centers:
        segment = archive["lane_segments"][polylines.ids[index]]
        children = indices(polylines.parent == index)
        kinds = polylines.kinds[children].tolist()
        assert kinds == [PolylineKind.LANE_BOUNDARY_LEFT, PolylineKind.LANE_BOUNDARY_RIGHT]
        left, right = (polylines.polyline(c) for c in children)
        np.testing.assert_array_equal(left, xy(segment["left_lane_boundary"]))
        np.testing.assert_array_equal(right, xy(segment["right_lane_boundary"]))
        np.testing.assert_array_equal(polylines.polyline(index), xy(segment["centerline"]))
        assert polylines.is_intersection[index] == segment["is_intersection"]
        assert polylines.lane_type[index] == {"VEHICLE": 1, "BIKE": 2, "BUS": 3}.get(segment["lane_type"], 0)
    assert (polylines.parent[polylines.kinds == PolylineKind.LANE_CENTERLINE] == -1).all()


def test_centerline_between_boundaries(scenario: Scenario) -> None:
    polylines = scenario.map_polylines
    for index in indices(polylines.kinds == PolylineKind.LANE_CENTERLINE):
        left, right = (polylines.polyline(c) for c in indices(polylines.parent == index))
        center = polylines.polyline(index)
        to_left, to_right = point_to_polyline(center, left), point_to_polyline(center, right)
        assert np.abs(to_left - to_right).max() < 0.5  # the midpoint of the two boundaries
        assert (to_left + to_right).min() > 0.5  # the lane has a width


def test_computed_centerline_matches_explicit(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    stripped = copy.deepcopy(archive)
    for segment in stripped["lane_segments"].values():
        del segment["centerline"]
    computed = load_scenario(write_case(tmp_path, table, stripped)).map_polylines
    for index in indices(computed.kinds == PolylineKind.LANE_CENTERLINE):
        explicit = xy(archive["lane_segments"][computed.ids[index]]["centerline"])
        line = computed.polyline(index)
        assert line.shape == (10, 2)
        assert point_to_polyline(line, explicit).max() < 0.25  # chord error of the coarser explicit line


def test_midpoint_line_straight() -> None:
    left = np.array([[0.0, 1.0], [10.0, 1.0]])
    right = np.array([[0.0, -1.0], [4.0, -1.0], [10.0, -1.0]])
    expected = np.stack([np.arange(0, 12, 2.0), np.zeros(6)], axis=1)
    np.testing.assert_allclose(midpoint_line(left, right, 6), expected)


def test_crosswalks_and_lane_graph(scenario: Scenario, archive: dict[str, Any]) -> None:
    polylines = scenario.map_polylines
    walks = indices(polylines.kinds == PolylineKind.CROSSWALK)
    assert sorted(polylines.ids[walks]) == sorted(archive["pedestrian_crossings"])
    for index in walks:
        ring = polylines.polyline(index)
        crossing = archive["pedestrian_crossings"][polylines.ids[index]]
        assert len(ring) == len(crossing["edge1"]) + len(crossing["edge2"]) + 1
        np.testing.assert_array_equal(ring[0], ring[-1])
    graph = scenario.extra["lane_graph"]
    assert isinstance(graph, dict)
    columns = (graph["lane_ids"], graph["successors"], graph["left_neighbor"])
    for lane_id, successors, left in zip(*columns, strict=True):
        segment = archive["lane_segments"][lane_id]
        assert successors == [str(s) for s in segment["successors"]]
        assert left == (None if segment["left_neighbor_id"] is None else str(segment["left_neighbor_id"]))
    areas = scenario.extra["drivable_areas"]
    assert isinstance(areas, dict) and len(areas["ids"]) == len(archive["drivable_areas"])


# ----------------------------------------------------------------------------- bad inputs


def test_empty_file_zero_bytes(tmp_path: Path, archive: dict[str, Any]) -> None:
    expect_error(write_case(tmp_path, None, archive, raw_bytes=b""), "empty_file", "0 bytes")


def test_empty_file_zero_rows(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    expect_error(write_case(tmp_path, table.slice(0, 0), archive), "empty_file", "no rows")


def test_undecodable_parquet(tmp_path: Path, archive: dict[str, Any]) -> None:
    expect_error(write_case(tmp_path, None, archive, raw_bytes=b"not parquet"), "undecodable", "Parquet")


def test_missing_column(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    path = write_case(tmp_path, table.drop_columns(["heading", "city"]), archive)
    expect_error(path, "missing_column", "heading", "city")


def test_bad_value_non_numeric_coordinates(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    strings = pc.cast(table.column("position_x"), pa.string())
    path = write_case(tmp_path, replace_column(table, "position_x", strings.combine_chunks()), archive)
    expect_error(path, "bad_value", "position_x", "string")


def test_bad_value_scenario_id_mismatch(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    path = write_case(tmp_path, replace_column(table, "scenario_id", ["other"] * table.num_rows), archive)
    expect_error(path, "bad_value", "'other'", SCENARIO_ID)


def test_bad_value_observed_not_a_prefix(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    observed = table.column("observed").to_numpy().copy()
    observed[np.flatnonzero(table.column("timestep").to_numpy() == 10)[0]] = False
    path = write_case(tmp_path, replace_column(table, "observed", observed), archive)
    expect_error(path, "bad_value", "observed", "1 row(s)")


def test_bad_value_timestep_outside_grid(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    steps = table.column("timestep").to_numpy().copy()
    steps[np.argmax(steps)] = 110
    path = write_case(tmp_path, replace_column(table, "timestep", steps), archive)
    expect_error(path, "bad_value", "timestep outside 0..109")


def test_timestamps_fallback_grid(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    trimmed = table.drop_columns(["start_timestamp", "end_timestamp", "num_timestamps"])
    scenario = load_scenario(write_case(tmp_path, trimmed, archive))
    np.testing.assert_allclose(scenario.tracks.timestamps_s, np.arange(NUM_STEPS) * 0.1)
    assert scenario.extra["start_timestamp_ns"] is None


def test_non_finite_focal_is_fatal(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    x = table.column("position_x").to_numpy().copy()
    focal_rows = np.flatnonzero(np.array(table.column("track_id").to_pylist()) == focal_id(table))
    x[focal_rows[3]] = np.nan
    path = write_case(tmp_path, replace_column(table, "position_x", x), archive)
    expect_error(path, "non_finite", focal_id(table), "NaN")


def test_non_finite_other_track_is_dropped(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    track_ids = np.array(table.column("track_id").to_pylist())
    other = next(t for t in track_ids if t != focal_id(table))
    y = table.column("position_y").to_numpy().copy()
    bad = np.flatnonzero(track_ids == other)[:2]
    y[bad] = np.inf
    scenario = load_scenario(write_case(tmp_path, replace_column(table, "position_y", y), archive))
    (warning,) = warnings_of(scenario)
    assert warning[0] == "non_finite" and other in warning[1] and "2 row(s)" in warning[1]
    assert scenario.tracks.valid.sum() == table.num_rows - 2
    assert np.isfinite(scenario.tracks.positions_m[scenario.tracks.valid]).all()


def test_no_target_unknown_focal_id(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    path = write_case(tmp_path, replace_column(table, "focal_track_id", ["ghost"] * table.num_rows), archive)
    expect_error(path, "no_target", "ghost")


def test_no_target_null_focal_id(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    nulls = pa.nulls(table.num_rows, pa.string())
    path = write_case(tmp_path, replace_column(table, "focal_track_id", nulls), archive)
    expect_error(path, "no_target", "focal_track_id")


def test_focal_category_mismatch_warns(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    category = table.column("object_category").to_numpy().copy()
    category[category == 3] = 2
    path = write_case(tmp_path, replace_column(table, "object_category", category), archive)
    scenario = load_scenario(path)
    assert [kind for kind, _ in warnings_of(scenario)] == ["focal_category"]
    assert scenario.tracks.track_ids[scenario.target_indices[0]] == focal_id(table)


def test_too_few_observed_last_step_missing(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    is_focal = pc.equal(table.column("track_id"), focal_id(table))
    at_49 = pc.equal(table.column("timestep"), 49)
    path = write_case(tmp_path, table.filter(pc.invert(pc.and_(is_focal, at_49))), archive)
    expect_error(path, "too_few_observed", focal_id(table), "not valid", "49")


def test_too_few_observed_one_step(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    is_focal = pc.equal(table.column("track_id"), focal_id(table))
    early = pc.less(table.column("timestep"), 49)
    path = write_case(tmp_path, table.filter(pc.invert(pc.and_(is_focal, early))), archive)
    expect_error(path, "too_few_observed", "1 valid observed step")


def test_duplicate_timestamp(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    path = write_case(tmp_path, pa.concat_tables([table, table.slice(5, 1)]), archive)
    track = table.column("track_id")[5].as_py()
    step = table.column("timestep")[5].as_py()
    expect_error(path, "duplicate_timestamp", f"Track {track}", f"timestep {step}")


def test_missing_map(tmp_path: Path, table: pa.Table) -> None:
    expect_error(write_case(tmp_path, table, None), "missing_map", "log_map_archive_")


def test_undecodable_map(tmp_path: Path, table: pa.Table) -> None:
    path = write_case(tmp_path, table, None, map_text='{"lane_segments": {')
    expect_error(path, "undecodable", "not valid JSON")


def test_bad_lane_is_dropped_with_warning(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    broken = copy.deepcopy(archive)
    lane_id = next(iter(broken["lane_segments"]))
    broken["lane_segments"][lane_id]["right_lane_boundary"] = broken["lane_segments"][lane_id]["right_lane_boundary"][
        :1
    ]
    scenario = load_scenario(write_case(tmp_path, table, broken))
    (warning,) = warnings_of(scenario)
    assert warning[0] == "bad_lane" and lane_id in warning[1] and "right_lane_boundary" in warning[1]
    polylines = scenario.map_polylines
    assert lane_id not in set(polylines.ids)
    assert (polylines.kinds == PolylineKind.LANE_CENTERLINE).sum() == len(archive["lane_segments"]) - 1
    graph = scenario.extra["lane_graph"]
    assert isinstance(graph, dict) and lane_id not in graph["lane_ids"]


def _with_float_column(table: pa.Table, name: str, values: np.ndarray) -> pa.Table:
    return table.set_column(table.schema.get_field_index(name), name, pa.array(values, type=pa.float64()))


@pytest.mark.parametrize("name", ["timestep", "object_category"])
def test_integer_valued_float_columns_read_as_their_integers(
    tmp_path: Path, table: pa.Table, archive: dict[str, Any], scenario: Scenario, name: str
) -> None:
    as_float = _with_float_column(table, name, table.column(name).to_numpy().astype(np.float64))
    (read,) = list(read_argoverse2(write_case(tmp_path, as_float, archive)))
    assert np.array_equal(read.tracks.positions_m, scenario.tracks.positions_m, equal_nan=True)
    assert np.array_equal(read.tracks.valid, scenario.tracks.valid)
    assert read.tracks.object_types.tolist() == scenario.tracks.object_types.tolist()
    assert read.tracks.timestamps_s.tolist() == scenario.tracks.timestamps_s.tolist()


@pytest.mark.parametrize("bad", [5.5, float("nan"), float("inf")])
def test_a_fractional_timestep_is_refused_with_its_value(
    tmp_path: Path, table: pa.Table, archive: dict[str, Any], bad: float
) -> None:
    steps = table.column("timestep").to_numpy().astype(np.float64)
    steps[3] = bad
    error = expect_error(write_case(tmp_path, _with_float_column(table, "timestep", steps), archive), "bad_value",
                         "timestep", "not whole numbers", repr(bad))  # fmt: skip
    assert "non-numeric" not in error.message


# --------------------------------------------------------------------------------------------- time base
def test_thirty_observed_steps_are_another_time_base(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    """observed true for timesteps 0-29 only: 30 observed steps, not Argoverse 2's 50: skipped, not re-split."""
    observed = pc.less(table.column("timestep"), 30)
    path = write_case(tmp_path, replace_column(table, "observed", observed), archive)
    expect_error(path, "bad_time_base", "30 observed steps", "Argoverse 2 has 110 steps of 0.1 s (50 observed")


def test_a_110_s_span_is_another_time_base(tmp_path: Path, table: pa.Table, archive: dict[str, Any]) -> None:
    """start..end of 109 s over 110 steps (1 s steps: ns read as 10 ns, or a 1 Hz log): skipped."""
    start = pc.min(table.column("start_timestamp")).as_py()
    end = [start + 109e9] * len(table)
    path = write_case(
        tmp_path,
        replace_column(table, "end_timestamp", pa.array(end, table.schema.field("end_timestamp").type)),
        archive,
    )
    expect_error(path, "bad_time_base", "median step between timestamps is 1 s")
    # the real span (10.9 s) over the same 110 steps is read, 0.1 s apart
    (tmp_path / "ok").mkdir()
    scenario = load_scenario(write_case(tmp_path / "ok", table, archive))
    assert np.allclose(np.diff(scenario.tracks.timestamps_s), 0.1)
