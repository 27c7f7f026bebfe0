"""`dtnt sample-goals`: lattice geometry against brute-force references, labels, the stage and its CLI.

Real Argoverse 1 samples are preprocessed once per session into a temporary work directory.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import shapely
from click.testing import CliRunner

from dtnt_pipeline.cli import main
from dtnt_pipeline.errors import InputError, StageError
from dtnt_pipeline.goals import grid_search, lattice, ragged, rasterise
from dtnt_pipeline.goals.labels import endpoint, in_rings, sample_labels
from dtnt_pipeline.goals.lane_geometry import lanes_from_map_vectors, lanes_from_polylines
from dtnt_pipeline.goals.lattice import goal_candidates
from dtnt_pipeline.goals.run import GoalConfig, SampleInput, iter_samples, run_sample_goals, sample_goals
from dtnt_pipeline.io.arrow import rows_to_table
from dtnt_pipeline.runner.manifest import manifest_hash, read_manifest
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.schemas import goals as gs
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import VECTORS, WorkDir
from tests.support import write_stage

RADIUS = 3.0


# ---------------------------------------------------------------- fixtures


@pytest.fixture(scope="session")
def av1_work(tmp_path_factory: pytest.TempPathFactory, av1_dir: Path) -> Path:
    """A work directory holding vectors/ of the real Argoverse 1 samples, in 3 shards (shard size 16)."""
    work = tmp_path_factory.mktemp("goals_av1")
    config = PreprocessConfig(
        format="argoverse1", inputs=(str(av1_dir),), map_dir=str(av1_dir / "map_files"), shard_size=16
    )
    result = run_preprocess(config, work, RunOptions(progress=False))
    assert result.num_rows > 0
    return work


@pytest.fixture(scope="session")
def av1_table(av1_work: Path) -> pa.Table:
    """All vectors rows of the real samples."""
    return read_table(WorkDir(av1_work).vectors)


@pytest.fixture(scope="session")
def av1_samples(av1_table: pa.Table) -> list[SampleInput]:
    """The real samples as SampleInput."""
    return list(iter_samples(av1_table))


@pytest.fixture(scope="session")
def av1_goals(av1_work: Path) -> pa.Table:
    """The goals stage output (default config) of the real samples."""
    result = run_sample_goals(GoalConfig(), av1_work, RunOptions(progress=False))
    assert result.num_skipped == 0
    return read_table(WorkDir(av1_work).goals)


def _fresh_work(av1_work: Path, tmp_path: Path) -> Path:
    """A private copy of the session's vectors/ (so a test may write goals/ freely)."""
    shutil.copytree(WorkDir(av1_work).vectors, WorkDir(tmp_path).vectors)
    return tmp_path


# ---------------------------------------------------------------- brute-force references


def _centerlines(sample: SampleInput) -> dict[int, np.ndarray]:
    """Map-polyline index -> (n, 2) points of every kind-0 polyline with a vector, rebuilt one by one."""
    out = {}
    vec = sample.map_vectors.astype(np.float64)
    for index in np.flatnonzero(sample.map_polyline_kind == 0):
        mine = vec[sample.map_vector_polyline == index]
        if len(mine):
            out[int(index)] = np.vstack([mine[:, :2], mine[-1:, 2:4]])
    return out


def _reference_lattice(lines: dict[int, np.ndarray], spacing: float, radius: float) -> tuple[np.ndarray, ...]:
    """Every lattice cell of the padded bounding box and its shapely distance to the nearest centerline."""
    points = np.vstack(list(lines.values()))
    lo = np.floor((points.min(axis=0) - radius) / spacing) - 2
    hi = np.ceil((points.max(axis=0) + radius) / spacing) + 2
    ii, jj = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    cells = np.column_stack([ii.ravel(), jj.ravel()]).astype(np.int64)
    union = shapely.MultiLineString([shapely.LineString(p) for p in lines.values()])
    return cells, shapely.distance(shapely.points(cells * spacing), union)


def _cell_set(cells: np.ndarray) -> set[tuple[int, int]]:
    return {(int(i), int(j)) for i, j in cells}


def _lane_distances(points: np.ndarray, lines: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(N, L) shapely distances from points to each centerline, and the (L,) lane ids."""
    ids = np.array(sorted(lines))
    geoms = np.array([shapely.LineString(lines[i]) for i in ids])
    return shapely.distance(shapely.points(points)[:, None], geoms[None, :]), ids


# ---------------------------------------------------------------- lattice on real samples


@pytest.mark.parametrize(("spacing", "radius"), [(1.0, 3.0), (0.5, 2.2)])
def test_candidates_equal_bruteforce_lattice(av1_samples: list[SampleInput], spacing: float, radius: float) -> None:
    """No lattice point within the radius is missing and none beyond it is kept (shapely reference)."""
    for sample in av1_samples[:: max(1, len(av1_samples) // 4)]:
        lines = _centerlines(sample)
        cells, dist = _reference_lattice(lines, spacing, radius)
        cand = goal_candidates(
            lanes_from_map_vectors(
                sample.map_vectors,
                sample.map_vector_polyline,
                sample.map_polyline_kind,
                sample.map_parent_polyline,
            ),
            spacing,
            radius,
        )
        got = _cell_set(cand.cells)
        assert _cell_set(cells[dist <= radius]) <= got, sample.sample_id
        assert got <= _cell_set(cells[dist <= radius + 1e-8]), sample.sample_id
        assert np.all(np.diff(cand.cells[:, 1] * 10**6 + cand.cells[:, 0]) > 0), "sorted row-major, unique"


def test_goal_lane_is_nearest_centerline(av1_samples: list[SampleInput]) -> None:
    """goal_lane equals the brute-force nearest centerline (shapely distance to every lane)."""
    for sample in av1_samples[:3]:
        lines = _centerlines(sample)
        row = sample_goals(sample, GoalConfig())
        dist, ids = _lane_distances(row[gs.GOALS].astype(np.float64), lines)
        best = dist.min(axis=1)
        clear = (dist <= best[:, None] + 1e-9).sum(axis=1) == 1
        assert clear.mean() > 0.99
        np.testing.assert_array_equal(row[gs.GOAL_LANE][clear], ids[dist.argmin(axis=1)][clear])


def test_stage_goals_on_lattice_and_within_radius(av1_goals: pa.Table, av1_samples: list[SampleInput]) -> None:
    """Every stored goal is k * spacing (within 1e-6) and within the radius of a kept lane of its sample."""
    samples = {s.sample_id: s for s in av1_samples}
    assert av1_goals.num_rows == len(samples)
    for row in av1_goals.to_pylist():
        goals = np.asarray(row[gs.GOALS], dtype=np.float64)
        assert len(goals) == row[gs.NUM_GOALS] > 0
        np.testing.assert_allclose(goals, np.round(goals), atol=1e-6)
        union = shapely.MultiLineString(
            [shapely.LineString(p) for p in _centerlines(samples[row[gs.SAMPLE_ID]]).values()]
        )
        assert shapely.distance(shapely.points(goals), union).max() <= RADIUS + 1e-6


def test_stage_keeps_vectors_row_order(av1_goals: pa.Table, av1_table: pa.Table) -> None:
    """Goals rows come in the vectors rows' order (no sample dropped on real data)."""
    assert av1_goals[gs.SAMPLE_ID].to_pylist() == av1_table[vs.SAMPLE_ID].to_pylist()


# ---------------------------------------------------------------- labels on real samples


def test_labels_equal_bruteforce(av1_goals: pa.Table, av1_samples: list[SampleInput]) -> None:
    """goal_label / lane_label (and distances, endpoint_in_region) equal a plain nearest search."""
    for sample, row in zip(av1_samples, av1_goals.to_pylist(), strict=True):
        valid = np.flatnonzero(sample.target_future_valid & np.isfinite(sample.target_future).all(axis=1))
        y = sample.target_future[valid[-1]]
        goals = np.asarray(row[gs.GOALS], dtype=np.float64)
        d_goal = np.hypot(*(goals - y).T)
        assert row[gs.GOAL_LABEL] == int(np.argmin(d_goal))
        assert row[gs.GOAL_LABEL_DIST_M] == pytest.approx(d_goal.min(), abs=1e-9)
        lines = _centerlines(sample)
        d_lane = {i: shapely.distance(shapely.Point(y), shapely.LineString(pts)) for i, pts in lines.items()}
        best = min(d_lane.values())  # segment distance, as goal_lane (issue 13)
        assert row[gs.LANE_LABEL] == min(i for i, d in d_lane.items() if d <= best + 1e-9)
        assert row[gs.LANE_LABEL_DIST_M] == pytest.approx(best, abs=1e-9)
        union = shapely.MultiLineString([shapely.LineString(p) for p in lines.values()])
        assert row[gs.ENDPOINT_IN_REGION] == bool(shapely.distance(shapely.Point(y), union) <= RADIUS)


def test_endpoint_share_within_radius(av1_goals: pa.Table) -> None:
    """Report the share of real Argoverse 1 endpoints within 3 m of a centerline (docs/bench/goals.md)."""
    share = float(np.mean(av1_goals[gs.ENDPOINT_IN_REGION].to_pylist()))
    dist = np.asarray(av1_goals[gs.GOAL_LABEL_DIST_M].to_pylist())
    print(
        f"\nArgoverse 1 real samples: {share:.1%} of {av1_goals.num_rows} endpoints within {RADIUS:g} m of a "
        f"centerline; nearest-goal distance mean {dist.mean():.3f} m, max {dist.max():.3f} m"
    )
    assert share >= 0.9
    assert dist.max() < RADIUS


# ---------------------------------------------------------------- hand-made geometry


def test_tie_rule_points_at_exactly_the_radius_are_kept() -> None:
    """A lane along +x from (0, 0) to (10, 0): the set is exactly the closed 3 m capsule's lattice points."""
    cand = goal_candidates(lanes_from_polylines([np.array([[0.0, 0.0], [10.0, 0.0]])]), 1.0, 3.0)
    got = _cell_set(cand.cells)
    expected = {(i, j) for i in range(-4, 15) for j in range(-4, 5) if (min(max(i, 0), 10) - i) ** 2 + j**2 <= 9}
    assert got == expected
    assert (0, 3) in got and (-3, 0) in got and (13, 0) in got and (-3, 1) not in got and (0, 4) not in got


def test_lattice_aligned_with_origin_and_spacing() -> None:
    """Candidates are integer multiples of the spacing, and (0, 0) is one when a lane passes through it."""
    lanes = lanes_from_polylines([np.array([[-5.3, 0.2], [7.1, 1.9]])])
    for spacing in (1.0, 0.5, 0.3):
        cand = goal_candidates(lanes, spacing, 1.0)
        np.testing.assert_array_equal(cand.points_m, cand.cells * spacing)
        assert (0, 0) in _cell_set(cand.cells)


def test_steep_horizontal_and_degenerate_segments() -> None:
    """Vertical, near-vertical, horizontal and zero-length segments against the shapely reference."""
    shapes = [
        np.array([[0.0, -10.0], [0.0, 10.0]]),
        np.array([[2.0000001, -10.0], [2.0, 30.0]]),
        np.array([[-7.0, 1.0], [8.0, 1.0]]),
        np.array([[-7.0, 1.0], [8.0, 1.0000002]]),
        np.array([[3.3, 3.3], [3.3, 3.3]]),
        np.array([[0.5, 0.5]]),
    ]
    for pts in shapes:
        for spacing, radius in [(1.0, 3.0), (0.5, 1.5), (1.0, 0.0), (1.0, 0.5)]:
            cand = goal_candidates(lanes_from_polylines([pts]), spacing, radius)
            cells, dist = _reference_lattice({0: np.vstack([pts, pts[-1:]])}, spacing, radius)
            got = _cell_set(cand.cells)
            assert _cell_set(cells[dist <= radius]) <= got, (pts.tolist(), spacing, radius)
            assert got <= _cell_set(cells[dist <= radius + 1e-8]), (pts.tolist(), spacing, radius)


def test_chunked_and_sorted_paths_agree(monkeypatch: pytest.MonkeyPatch, av1_samples: list[SampleInput]) -> None:
    """Small chunks and the sort-based duplicate merge give the same candidates and lanes."""
    sample = av1_samples[0]
    lanes = lanes_from_map_vectors(
        sample.map_vectors, sample.map_vector_polyline, sample.map_polyline_kind, sample.map_parent_polyline
    )
    base = goal_candidates(lanes)
    monkeypatch.setattr(ragged, "MAX_PAIRS_PER_CHUNK", 257)
    monkeypatch.setattr(grid_search, "MAX_DENSE_CELLS", 0)
    other = goal_candidates(lanes)
    np.testing.assert_array_equal(base.cells, other.cells)
    np.testing.assert_array_equal(base.lane, other.lane)


def _lane_ring(center: np.ndarray, half_width: float) -> tuple[np.ndarray, np.ndarray]:
    """Left and right boundaries at +/- half_width along the normals of a centerline (n, 2)."""
    tangent = np.gradient(center, axis=0)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]]) / np.linalg.norm(tangent, axis=1)[:, None]
    return center + half_width * normal, center - half_width * normal


def test_polygon_cells_equal_shapely_covers() -> None:
    """Random curved lanes (some with integer vertices on the lattice): cells = shapely intersects_xy."""
    rng = np.random.default_rng(7)
    for trial in range(60):
        x = np.linspace(0.0, rng.uniform(3, 30), int(rng.integers(2, 10)))
        angle = rng.uniform(0, 2 * np.pi)
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        center = np.column_stack([x, rng.uniform(-0.05, 0.05) * x**2]) @ rot.T + rng.uniform(-20, 20, 2)
        left, right = _lane_ring(center, rng.uniform(1.0, 2.5))
        if trial % 4 == 0:
            left, right = np.round(left), np.round(right)
        ring = np.concatenate([left, right[::-1]])
        polygon = shapely.Polygon(ring)
        if not polygon.is_valid:
            continue
        spacing = (1.0, 0.5)[trial % 2]
        cells = rasterise.polygon_cells(ring, np.array([0, len(ring)]), spacing)
        lo, hi = np.floor(ring.min(0) / spacing) - 2, np.ceil(ring.max(0) / spacing) + 2
        ii, jj = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        grid = np.column_stack([ii.ravel(), jj.ravel()]).astype(np.int64)
        inside = shapely.intersects_xy(polygon, grid[:, 0] * spacing, grid[:, 1] * spacing)
        assert _cell_set(cells) == _cell_set(grid[inside]), trial
        for y in grid[:: max(1, len(grid) // 50)] * spacing:
            assert bool(in_rings(y, ring, np.array([0, len(ring)]))[0]) == shapely.intersects_xy(polygon, *y)


def test_regions_polygon_both_and_fallback() -> None:
    """polygon = inside the ring (a lane without boundaries keeps its buffer); both = the union."""
    wide = np.array([[0.0, 0.0], [20.0, 0.0]])
    left, right = np.array([[0.0, 1.5], [20.0, 1.5]]), np.array([[0.0, -1.5], [20.0, -1.5]])
    bare = np.array([[0.0, 30.0], [10.0, 30.0]])
    lanes = lanes_from_polylines([wide, bare], polygons={0: np.concatenate([left, right[::-1]])})
    center = _cell_set(goal_candidates(lanes, 1.0, 3.0, "centerline").cells)
    poly = goal_candidates(lanes, 1.0, 3.0, "polygon")
    both = _cell_set(goal_candidates(lanes, 1.0, 3.0, "both").cells)
    got = _cell_set(poly.cells)
    in_ring = {(i, j) for i in range(21) for j in range(-1, 2)}
    bare_buffer = {c for c in center if c[1] >= 27}
    assert got == in_ring | bare_buffer
    assert both == center | in_ring
    assert set(poly.lane[poly.cells[:, 1] >= 27]) == {1} and set(poly.lane[poly.cells[:, 1] <= 2]) == {0}


def test_polygon_lane_goal_lane_beyond_radius() -> None:
    """Polygon cells farther than the radius from every centerline still get their nearest lane."""
    center = np.array([[0.0, 0.0], [10.0, 0.0]])
    other = np.array([[0.0, 20.0], [10.0, 20.0]])
    ring = np.array([[0.0, 6.0], [10.0, 6.0], [10.0, -6.0], [0.0, -6.0]])
    cand = goal_candidates(lanes_from_polylines([center, other], polygons={0: ring}), 1.0, 1.0, "polygon")
    far = np.abs(cand.cells[:, 1]) > 1
    assert far.any() and np.all(cand.lane[far & (cand.cells[:, 1] < 0)] == 0)
    assert np.all(cand.lane[cand.cells[:, 1] == 6] == 0)  # 6 m from lane 0, 14 m from lane 1


# ---------------------------------------------------------------- hand-made vectors rows


def _boundary_row(base: dict, region_row: bool = True) -> dict:
    """A vectors row with one lane along +y and its left/right boundaries (kinds 0, 1, 2; parents 0)."""
    row = dict(base)
    y = np.arange(0.0, 21.0, 2.0)
    polylines = [
        np.column_stack([np.zeros_like(y), y]),
        np.column_stack([np.full_like(y, -1.8), y]),
        np.column_stack([np.full_like(y, 1.8), y]),
    ]
    vectors = [np.column_stack([p[:-1], p[1:], np.arange(len(p) - 1)]) for p in polylines]
    row[vs.MAP_VECTORS] = np.concatenate(vectors).astype(np.float32)
    row[vs.MAP_VECTOR_POLYLINE] = np.repeat(np.arange(3), [len(v) for v in vectors]).astype(np.int32)
    row[vs.MAP_POLYLINE_KIND] = np.array([0, 1, 2], dtype=np.int8)
    row[vs.MAP_PARENT_POLYLINE] = np.array([-1, 0, 0], dtype=np.int32)
    row[vs.MAP_POLYLINE_ID] = ["c", "l", "r"]
    for name in (vs.MAP_TURN_DIRECTION, vs.MAP_LANE_TYPE):
        row[name] = np.zeros(3, dtype=np.int8)
    for name in (vs.MAP_IS_INTERSECTION, vs.MAP_HAS_TRAFFIC_CONTROL):
        row[name] = np.zeros(3, dtype=bool)
    return row


def _sample(row: dict) -> SampleInput:
    return next(iter_samples(rows_to_table([row], vs.ARROW_SCHEMA)))


def test_boundaries_from_vectors_row_make_the_polygon(av1_table: pa.Table) -> None:
    """Kind 1/2 polylines with map_parent_polyline form the lane polygon; region polygon keeps |x| <= 1.8."""
    row = _boundary_row(av1_table.slice(0, 1).to_pylist()[0])
    row[vs.TARGET_FUTURE] = np.array([[0.0, 5.0], [2.7, 12.2]])
    row[vs.TARGET_FUTURE_VALID] = np.array([True, True])
    sample = _sample(row)
    poly = sample_goals(sample, GoalConfig(region="polygon"))
    xs = np.asarray(poly[gs.GOALS])[:, 0]
    assert set(np.unique(xs)) == {-1.0, 0.0, 1.0}
    assert poly[gs.ENDPOINT_IN_REGION] is False
    center = sample_goals(sample, GoalConfig())
    assert set(np.unique(np.asarray(center[gs.GOALS])[:, 0])) == {-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0}
    assert center[gs.ENDPOINT_IN_REGION] is True
    assert center[gs.LANE_LABEL] == 0 and center[gs.LANE_LABEL_DIST_M] == pytest.approx(2.7)  # segment distance
    assert (np.asarray(poly[gs.GOAL_COVER_COUNT]) == 1).all() and not np.any(poly[gs.GOAL_COVER_LANES])
    assert np.asarray(center[gs.GOALS])[center[gs.GOAL_LABEL]].tolist() == [3.0, 12.0]


def test_lane_label_uses_segments_like_goal_lane() -> None:
    """lane_label is by segment distance, as goal_lane: a long segment passing close wins over a near vertex."""
    long_lane = np.array([[-50.0, 0.0], [50.0, 0.0]])  # segment 0.5 m from y, points 50 m away
    short_lane = np.array([[0.0, 3.0], [0.0, 4.0]])  # a point 2.5 m from y
    lanes = lanes_from_polylines([long_lane, short_lane])
    cand = goal_candidates(lanes, 1.0, 3.0)
    labels = sample_labels(cand, lanes, np.array([[0.0, 0.0], [0.0, 0.5]]), np.array([True, True]), 3.0, "centerline")
    assert labels.lane_label == 0 and labels.lane_label_dist_m == pytest.approx(0.5)
    assert labels.endpoint_in_region and labels.goal_label_dist_m == pytest.approx(0.5)


def test_unknown_future_gives_missing_labels() -> None:
    """No valid future point: labels -1, distances NaN, endpoint_in_region False."""
    lanes = lanes_from_polylines([np.array([[0.0, 0.0], [5.0, 0.0]])])
    cand = goal_candidates(lanes)
    for future, valid in [
        (np.zeros((0, 2)), np.zeros(0, bool)),
        (np.ones((3, 2)), np.zeros(3, bool)),
        (np.full((2, 2), np.nan), np.ones(2, bool)),
    ]:
        labels = sample_labels(cand, lanes, future, valid, 3.0, "centerline")
        assert labels.goal_label == -1 and labels.lane_label == -1 and not labels.endpoint_in_region
        assert np.isnan(labels.goal_label_dist_m) and np.isnan(labels.lane_label_dist_m)
    assert endpoint(np.array([[1.0, 1.0], [2.0, 2.0], [np.nan, 3.0]]), np.array([True, True, True])).tolist() == [
        2.0,
        2.0,
    ]


# ---------------------------------------------------------------- the stage


def _write_vectors_shard(work: Path, rows: list[dict]) -> None:
    """Replace the vectors output of `work` by one shard of these rows (manifest kept, counts updated)."""
    write_stage(WorkDir(work).vectors, VECTORS, [rows_to_table(rows, vs.ARROW_SCHEMA)])


def test_no_lane_and_no_goal_samples_give_error_records(av1_work: Path, av1_table: pa.Table, tmp_path: Path) -> None:
    """No centerline -> no_lanes, a lane that misses the lattice -> no_goals; neither gets a row."""
    work = _fresh_work(av1_work, tmp_path)
    rows = av1_table.slice(0, 4).to_pylist()
    rows[1][vs.MAP_POLYLINE_KIND] = [3] * len(rows[1][vs.MAP_POLYLINE_KIND])
    tiny = _boundary_row(rows[2])
    tiny[vs.MAP_VECTORS] = np.array([[0.4, 0.4, 0.6, 0.4, 0.0]], dtype=np.float32)
    tiny[vs.MAP_VECTOR_POLYLINE] = np.array([0], dtype=np.int32)
    rows[2] = tiny
    rows[3][vs.TARGET_FUTURE_VALID] = [False] * len(rows[3][vs.TARGET_FUTURE_VALID])
    _write_vectors_shard(work, rows)
    result = run_sample_goals(GoalConfig(radius_m=0.3), work, RunOptions(progress=False))
    assert (result.num_inputs, result.num_rows, result.num_skipped) == (4, 2, 2)
    errors = [json.loads(line) for line in (WorkDir(work).goals / "_errors.jsonl").read_text().splitlines()]
    assert [(e["kind"], e["sample_id"], e["skipped"]) for e in errors] == [
        ("no_lanes", rows[1][vs.SAMPLE_ID], True),
        ("no_goals", rows[2][vs.SAMPLE_ID], True),
    ]
    out = read_table(WorkDir(work).goals)
    assert out[gs.SAMPLE_ID].to_pylist() == [rows[0][vs.SAMPLE_ID], rows[3][vs.SAMPLE_ID]]
    assert out[gs.GOAL_LABEL].to_pylist()[1] == -1 and out[gs.LANE_LABEL].to_pylist()[1] == -1
    assert min(out[gs.NUM_GOALS].to_pylist()) > 0
    cli = CliRunner().invoke(main, ["sample-goals", "--data", str(work), "--radius-m", "0.3"])
    assert cli.exit_code == 1 and "50.0% of inputs were skipped" in cli.output


def test_resume_and_overwrite(av1_work: Path, tmp_path: Path) -> None:
    """A second run reuses committed shards; a lost shard is redone; a new config needs --overwrite."""
    work = _fresh_work(av1_work, tmp_path)
    first = run_sample_goals(GoalConfig(), work, RunOptions(progress=False))
    assert first.num_shards == 3 and first.num_shards_reused == 0
    shard = WorkDir(work).goals / "part-00001.parquet"
    stamp = (WorkDir(work).goals / "part-00000.parquet").stat().st_mtime_ns
    shard.unlink()
    again = run_sample_goals(GoalConfig(), work, RunOptions(progress=False))
    assert again.num_shards_reused == 2 and again.num_rows == first.num_rows and shard.exists()
    assert (WorkDir(work).goals / "part-00000.parquet").stat().st_mtime_ns == stamp
    with pytest.raises(StageError, match="different configuration"):
        run_sample_goals(GoalConfig(spacing_m=2.0), work, RunOptions(progress=False))
    new = run_sample_goals(GoalConfig(spacing_m=2.0), work, RunOptions(overwrite=True, progress=False))
    assert new.num_shards_reused == 0
    manifest = read_manifest(WorkDir(work).goals)
    assert manifest is not None and manifest["config"]["spacing_m"] == 2.0 and manifest["complete"]
    for name in ("part-00000.parquet", "part-00001.parquet", "part-00002.parquet"):
        goals = pq.read_table(WorkDir(work).goals / name)
        vectors = pq.read_table(WorkDir(work).vectors / name, columns=[vs.SAMPLE_ID])
        assert goals[gs.SAMPLE_ID].to_pylist() == vectors[vs.SAMPLE_ID].to_pylist()


def test_upstream_checks(av1_work: Path, tmp_path: Path) -> None:
    """A vectors output of another schema version, an incomplete one, or one with gaps is refused."""
    work = _fresh_work(av1_work, tmp_path)
    path = WorkDir(work).vectors / "_manifest.json"
    good = json.loads(path.read_text())
    path.write_text(json.dumps({**good, "schema_version": vs.SCHEMA_VERSION + 1}))
    with pytest.raises(StageError, match="schema version"):
        run_sample_goals(GoalConfig(), work, RunOptions(progress=False))
    path.write_text(json.dumps({**good, "complete": False}))
    with pytest.raises(StageError, match="incomplete"):
        run_sample_goals(GoalConfig(), work, RunOptions(progress=False))
    path.write_text(json.dumps({**good, "shards": [e for e in good["shards"] if e["name"] != "part-00001.parquet"]}))
    with pytest.raises(StageError, match="gaps"):  # the manifest lists part-00000 and part-00002
        run_sample_goals(GoalConfig(), work, RunOptions(progress=False))
    path.write_text(json.dumps(good))
    (WorkDir(work).vectors / "part-00001.parquet").unlink()
    with pytest.raises(StageError, match=r"part-00001\.parquet is listed in its manifest but missing"):
        run_sample_goals(GoalConfig(), work, RunOptions(progress=False))
    with pytest.raises(StageError, match=r"no _manifest\.json: run `dtnt preprocess` first"):
        run_sample_goals(GoalConfig(), tmp_path / "nowhere", RunOptions(progress=False))


def test_cli_end_to_end(av1_work: Path, av1_table: pa.Table, tmp_path: Path) -> None:
    """`dtnt sample-goals` through click: output, manifest upstream hash, resume message, bad option."""
    work = _fresh_work(av1_work, tmp_path)
    runner = CliRunner()
    result = runner.invoke(main, ["sample-goals", "--data", str(work), "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert f"{av1_table.num_rows} samples written from {av1_table.num_rows} inputs, 0 skipped" in result.output
    manifest = read_manifest(WorkDir(work).goals)
    vectors_manifest = read_manifest(WorkDir(work).vectors)
    assert manifest is not None and vectors_manifest is not None
    assert manifest["upstream"] == {VECTORS.name: manifest_hash(vectors_manifest)}
    assert manifest["config"] == {"spacing_m": 1.0, "radius_m": 3.0, "region": "centerline", "shard_size": 1}
    assert read_table(WorkDir(work).goals).num_rows == av1_table.num_rows
    again = runner.invoke(main, ["sample-goals", "--data", str(work)])
    assert again.exit_code == 0 and "3 shards reused" in again.output
    clash = runner.invoke(main, ["sample-goals", "--data", str(work), "--region", "both"])
    assert clash.exit_code == 1 and "--overwrite" in clash.output
    bad = runner.invoke(main, ["sample-goals", "--data", str(work), "--spacing-m", "0"])
    assert bad.exit_code == 2
    helptext = runner.invoke(main, ["sample-goals", "--help"])
    assert "--region" in helptext.output and "--radius-m" in helptext.output


def test_ring_from_boundary_pieces() -> None:
    """Two left and two right pieces: ring = left pieces in order, then the right path reversed."""
    pieces = {  # polyline index -> (kind, points)
        0: (0, np.array([[0.0, 0.0], [0.0, 10.0]])),
        1: (1, np.array([[-2.0, 0.0], [-2.0, 5.0]])),
        2: (2, np.array([[2.0, 0.0], [2.0, 5.0]])),
        3: (1, np.array([[-2.0, 5.0], [-2.0, 10.0]])),
        4: (2, np.array([[2.0, 5.0], [2.0, 10.0]])),
        5: (1, np.array([[9.0, 9.0], [9.0, 10.0]])),  # a boundary of lane 6, which has no right side
        6: (0, np.array([[9.0, 0.0], [9.0, 10.0]])),
    }
    vectors = [np.column_stack([p[:-1], p[1:], np.zeros(len(p) - 1)]) for _, p in pieces.values()]
    owner = np.repeat(np.arange(len(pieces)), [len(v) for v in vectors])
    kinds = np.array([k for k, _ in pieces.values()], dtype=np.int8)
    parents = np.array([-1, 0, 0, 0, 0, 6, -1], dtype=np.int32)
    lanes = lanes_from_map_vectors(np.concatenate(vectors), owner, kinds, parents)
    assert lanes.ring_lane.tolist() == [0] and lanes.ring_offsets.tolist() == [0, 8]
    expected = [[-2, 0], [-2, 5], [-2, 5], [-2, 10], [2, 10], [2, 5], [2, 5], [2, 0]]
    assert lanes.ring_points.tolist() == expected
    assert sorted(set(lanes.segment_lane.tolist())) == [0, 6]


def test_nearest_centerline_and_non_finite_lanes(av1_samples: list[SampleInput]) -> None:
    """nearest_centerline is exact with lowest-id ties; a NaN lane point gives InputError non_finite."""
    lanes = lanes_from_polylines([np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[0.0, 2.0], [10.0, 2.0]])])
    dist, lane = lattice.nearest_centerline(np.array([[5.0, 1.0], [5.0, 1.5], [-3.0, -4.0]]), lanes)
    np.testing.assert_allclose(dist, [1.0, 0.5, 5.0])
    assert lane.tolist() == [0, 1, 0]
    sample = av1_samples[0]
    bad = sample.map_vectors.copy()
    bad[np.flatnonzero(sample.map_polyline_kind[sample.map_vector_polyline] == 0)[0], 0] = np.nan
    with pytest.raises(InputError) as info:
        sample_goals(replace(sample, map_vectors=bad), GoalConfig())
    assert info.value.kind == "non_finite"
