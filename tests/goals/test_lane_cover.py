"""Lane filtering keeps the goals that a kept lane covers (issue 13, item 1), on the real Argoverse 1 samples.

The lane scorer is replaced by an oracle that keeps only `lane_label`; the true goal cell (`goal_label`) must
survive `goal_keep_mask` in every sample whose endpoint lies within 3 m of a centerline. The references
(which lanes cover a candidate, distances) are shapely computations on the vectors rows, independent of the
lattice code.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import shapely
import torch

from dtnt_pipeline.goals.lane_cover import covering_lanes
from dtnt_pipeline.goals.lane_geometry import lanes_from_polylines
from dtnt_pipeline.goals.lattice import Candidates, goal_candidates
from dtnt_pipeline.goals.run import GoalConfig, SampleInput, iter_samples, run_sample_goals
from dtnt_pipeline.model.batch import collate
from dtnt_pipeline.model.features import FeatureLayout
from dtnt_pipeline.model.inference import goal_keep_mask
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.schemas import goals as gs
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir

RADIUS_M = 3.0


@pytest.fixture(scope="module")
def av1(tmp_path_factory: pytest.TempPathFactory, av1_dir: Path) -> tuple[pa.Table, pa.Table]:
    """(vectors, goals) tables of all 43 real Argoverse 1 samples, in the same row order."""
    work = tmp_path_factory.mktemp("lane_cover_av1")
    config = PreprocessConfig(format="argoverse1", inputs=(str(av1_dir),), map_dir=str(av1_dir / "map_files"))
    run_preprocess(config, work, RunOptions(progress=False))
    result = run_sample_goals(GoalConfig(), work, RunOptions(progress=False))
    assert result.num_skipped == 0
    vectors, goals = read_table(WorkDir(work).vectors), read_table(WorkDir(work).goals)
    assert vectors.column("sample_id").to_pylist() == goals.column("sample_id").to_pylist()
    return vectors, goals


def _centerlines(sample: SampleInput) -> dict[int, shapely.LineString]:
    """Map-polyline index -> the centerline rebuilt from its vectors, as a shapely line."""
    out = {}
    vec = sample.map_vectors.astype(np.float64)
    for index in np.flatnonzero(sample.map_polyline_kind == 0):
        mine = vec[sample.map_vector_polyline == index]
        if len(mine):
            out[int(index)] = shapely.LineString(np.vstack([mine[:, :2], mine[-1:, 2:4]]))
    return out


def _endpoint(sample: SampleInput) -> np.ndarray:
    ok = np.flatnonzero(sample.target_future_valid & np.isfinite(sample.target_future).all(axis=1))
    return sample.target_future[ok[-1]]


def _oracle_kept(vectors: pa.Table, goals: pa.Table) -> tuple[torch.Tensor, torch.Tensor]:
    """(G,) kept goals with only lane_label kept, and the batch's goal offsets."""
    batch = collate(vectors, goals, 30, FeatureLayout())
    lane_keep = torch.zeros(batch.num_samples, batch.max_polylines, dtype=torch.bool)
    rows = torch.nonzero(batch.lane_label_slot >= 0)[:, 0]
    lane_keep[rows, batch.lane_label_slot[rows]] = True
    return goal_keep_mask(batch, lane_keep), batch.goal_offsets


def test_oracle_lane_keeps_the_true_goal(av1: tuple[pa.Table, pa.Table]) -> None:
    vectors, goals = av1
    kept, offsets = _oracle_kept(vectors, goals)
    samples = list(iter_samples(vectors))
    rows = goals.to_pylist()
    checked = 0
    for b, (sample, row) in enumerate(zip(samples, rows, strict=True)):
        y = shapely.Point(_endpoint(sample))
        lines = _centerlines(sample)
        if min(shapely.distance(y, line) for line in lines.values()) > RADIUS_M:
            continue
        checked += 1
        assert bool(kept[int(offsets[b]) + row[gs.GOAL_LABEL]]), f"sample {sample.sample_id} loses its goal"
    assert checked >= 40  # all but the few real endpoints farther than 3 m from every centerline


def test_lane_label_is_the_nearest_centerline_by_segment_distance(av1: tuple[pa.Table, pa.Table]) -> None:
    vectors, goals = av1
    for sample, row in zip(iter_samples(vectors), goals.to_pylist(), strict=True):
        y = shapely.Point(_endpoint(sample))
        dist = {i: shapely.distance(y, line) for i, line in _centerlines(sample).items()}
        best = min(dist.values())
        assert row[gs.LANE_LABEL] == min(i for i, d in dist.items() if d <= best + 1e-9)
        assert row[gs.LANE_LABEL_DIST_M] == pytest.approx(best, abs=1e-6)


def test_cover_lanes_equal_shapely_buffers(av1: tuple[pa.Table, pa.Table]) -> None:
    """goal_cover_* of every candidate are exactly the lanes within 3 m (shapely distance, +-1e-6 m band)."""
    vectors, goals = av1
    for sample, row in list(zip(iter_samples(vectors), goals.to_pylist(), strict=True))[::4]:
        lines = _centerlines(sample)
        ids = np.array(sorted(lines))
        points = shapely.points(np.asarray(row[gs.GOALS], dtype=np.float64))
        dist = np.stack([shapely.distance(points, lines[i]) for i in ids], axis=1)  # (N, L)
        counts = np.asarray(row[gs.GOAL_COVER_COUNT])
        owner = np.repeat(np.arange(len(counts)), counts)
        got = np.zeros_like(dist, dtype=bool)
        got[owner, np.searchsorted(ids, row[gs.GOAL_COVER_LANES])] = True
        assert (counts >= 1).all()
        assert not (got & (dist > RADIUS_M + 1e-6)).any()
        assert (got | (dist > RADIUS_M - 1e-6)).all()


def test_a_goal_nearer_a_dropped_lane_survives() -> None:
    """Two parallel lanes 2 m apart: with lane 0 kept, the goals nearer lane 1 but within 3 m of lane 0 stay."""
    lanes = lanes_from_polylines([np.array([[0.0, -10.0], [0.0, 10.0]]), np.array([[2.0, -10.0], [2.0, 10.0]])])
    cand: Candidates = goal_candidates(lanes, 1.0, RADIUS_M)
    offsets, cover = covering_lanes(cand, lanes, RADIUS_M, "centerline")
    per = [set(cover[offsets[n] : offsets[n + 1]].tolist()) for n in range(cand.num)]
    x, cap = cand.points_m[:, 0], np.maximum(np.abs(cand.points_m[:, 1]) - 10.0, 0.0)
    assert all((0 in s) == (d <= RADIUS_M) for s, d in zip(per, np.hypot(x, cap), strict=True))
    assert all((1 in s) == (d <= RADIUS_M) for s, d in zip(per, np.hypot(x - 2.0, cap), strict=True))
    both = (x >= 1.5) & (x <= RADIUS_M) & (cap == 0)  # nearest lane 1 (or tie), still covered by lane 0
    assert both.any() and all(per[n] == {0, 1} for n in np.flatnonzero(both))


@pytest.mark.parametrize("region", ["polygon", "both"])
def test_polygon_cover(region: str) -> None:
    """Lane 0 has a polygon 1.8 m either side, lane 1 none: polygon cover = inside the polygon for lane 0,
    the centerline buffer for lane 1; `both` adds lane 0's buffer."""
    from dtnt_pipeline.goals.lattice import LaneGeometry

    ring = np.array([[-1.8, -10.0], [1.8, -10.0], [1.8, 10.0], [-1.8, 10.0]])
    lanes = LaneGeometry(
        segments=np.array([[0.0, -10.0, 0.0, 10.0], [8.0, -10.0, 8.0, 10.0]]),
        segment_lane=np.array([0, 1], dtype=np.int32),
        ring_points=ring,
        ring_offsets=np.array([0, 4]),
        ring_lane=np.array([0], dtype=np.int32),
    )
    cand = goal_candidates(lanes, 1.0, RADIUS_M, region)
    offsets, cover = covering_lanes(cand, lanes, RADIUS_M, region)
    assert (np.diff(offsets) >= 1).all()
    for n in range(cand.num):
        x, y = cand.points_m[n]
        on = set(cover[offsets[n] : offsets[n + 1]].tolist())
        in_poly = abs(x) <= 1.8 and abs(y) <= 10.0
        near0 = np.hypot(x, max(abs(y) - 10.0, 0.0)) <= RADIUS_M
        near1 = np.hypot(x - 8.0, max(abs(y) - 10.0, 0.0)) <= RADIUS_M
        assert (0 in on) == (in_poly or (region == "both" and near0))
        assert (1 in on) == near1
