"""dtnt synth on real maps (issue 16): Argoverse 1 city maps (--map-dir) and the Argoverse 2 sample's map archive
(--map-file). Routes, lanes and positions are checked against the real map files parsed here independently
(ElementTree / json), the written scenarios go through `dtnt preprocess` with the real maps, and the targets
are multimodal by the issue's definition."""

from __future__ import annotations

import itertools
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io.arrow import row_array
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.synth.run import SynthConfig, run_synth
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.support import stage_rows
from tests.synth.test_modes import _agent_now, _brute_force_multimodal

N = 24


@pytest.fixture(scope="module")
def av1_maps(av1_dir: Path) -> Path:
    """The real Argoverse 1 city maps (pruned_argoverse_*_vector_map.xml)."""
    return av1_dir / "map_files"


@pytest.fixture(scope="module")
def av2_map(av2_dir: Path) -> Path:
    """The real Argoverse 2 sample's map archive."""
    found = sorted(av2_dir.glob("*/log_map_archive_*.json"))
    assert found, f"no log_map_archive_*.json under {av2_dir}"
    return found[0]


def _xml_graph(map_dir: Path) -> tuple[dict[str, set[str]], dict[str, np.ndarray], dict[str, str]]:
    """Successors, centerlines and city per lane id of every Argoverse 1 map, read with ElementTree."""
    succ: dict[str, set[str]] = {}
    lines: dict[str, np.ndarray] = {}
    city: dict[str, str] = {}
    for path in sorted(map_dir.glob("pruned_argoverse_*_vector_map.xml")):
        name = path.name.split("_")[2]
        root = ET.parse(path).getroot()
        nodes = {n.get("id"): (float(n.get("x")), float(n.get("y"))) for n in root.iter("node")}
        for way in root.iter("way"):
            lane = way.get("lane_id")
            succ[lane] = {t.get("v") for t in way.iter("tag") if t.get("k") == "successor"}
            lines[lane] = np.array([nodes[nd.get("ref")] for nd in way.iter("nd")])
            city[lane] = name
    return succ, lines, city


def _check_preprocess(config: PreprocessConfig, work: Path, truth: list[dict]) -> None:
    """`dtnt preprocess` reads every written scenario against the real map: no skips, the recorded endpoint
    is the truth's recorded draw, and the target's map window holds lanes."""
    result = run_preprocess(config, work, RunOptions(progress=False))
    assert result.num_skipped == 0
    table = stage_rows(WorkDir(work).vectors)
    rows = {r["scenario_id"]: r for r in truth}
    assert sorted(table.column(S.SCENARIO_ID).to_pylist()) == sorted(rows)
    for i, sid in enumerate(table.column(S.SCENARIO_ID).to_pylist()):
        future = row_array(table.column(S.TARGET_FUTURE), i)
        origin = (table[S.ORIGIN_X_M][i].as_py(), table[S.ORIGIN_Y_M][i].as_py())
        end = to_world(future[-1:], *origin, table[S.THETA_RAD][i].as_py())[0]
        np.testing.assert_allclose(end, rows[sid]["future_endpoints"][rows[sid]["recorded_draw"]], atol=1e-6)
        assert table.column(S.MAP_VECTORS)[i].as_py()


def _distance_to_line(p: np.ndarray, line: np.ndarray) -> float:
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
    return float(np.min(np.hypot(*(a + t[:, None] * ab - p).T)))


@pytest.fixture(scope="module")
def av1_real(av1_maps: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("real") / "av1"
    run_synth(SynthConfig("argoverse1", N, str(out), seed=4, num_futures=128, stats=True, map_dir=str(av1_maps)))
    return out


def test_av1_routes_follow_the_real_lane_graph(av1_real: Path, av1_maps: Path) -> None:
    succ, lines, city = _xml_graph(av1_maps)
    truth = pq.read_table(av1_real / "truth.parquet").to_pylist()
    assert not (av1_real / "map_files").exists()  # the real maps are referenced, never copied
    turns = 0
    for row in truth:
        assert row["city"] in {"MIA", "PIT"}
        for route in row["route_lanes"]:
            lanes = route.split()
            assert all(lane in succ for lane in lanes)
            assert all(b in succ[a] for a, b in itertools.pairwise(lanes)), route
            assert {city[lane] for lane in lanes} == {row["city"]}
        now = np.array(_agent_now(av1_real / "data" / f"{row['scenario_id']}.csv"))
        first = row["route_lanes"][row["recorded_route"]].split()
        assert min(_distance_to_line(now, lines[lane]) for lane in first) < 3.0
        turns += len({r.split()[-1] for r in row["route_lanes"]}) > 1
    assert turns >= N // 2


def test_av1_real_maps_multimodal_and_preprocess(av1_real: Path, av1_maps: Path, tmp_path: Path) -> None:
    truth = pq.read_table(av1_real / "truth.parquet").to_pylist()
    flags = [
        _brute_force_multimodal([tuple(p) for p in row["future_endpoints"]],
                                _agent_now(av1_real / "data" / f"{row['scenario_id']}.csv"))
        for row in truth
    ]  # fmt: skip
    assert float(np.mean(flags)) >= 0.4
    stats = json.loads((av1_real / "stats.json").read_text())
    assert stats["multimodal_endpoints"]["share"] == pytest.approx(float(np.mean(flags)))
    config = PreprocessConfig(format="argoverse1", inputs=(str(av1_real / "data"),), map_dir=str(av1_maps))
    _check_preprocess(config, tmp_path, truth)


def test_av2_real_map(av2_map: Path, tmp_path: Path) -> None:
    real = json.loads(av2_map.read_text())["lane_segments"]
    real_succ = {str(k): {str(s) for s in v["successors"]} for k, v in real.items()}
    neighbours = {
        str(k): {str(v[n]) for n in ("left_neighbor_id", "right_neighbor_id") if v.get(n) is not None}
        for k, v in real.items()
    }
    out = tmp_path / "av2"
    run_synth(SynthConfig("argoverse2", 24, str(out), seed=3, num_futures=128, map_file=str(av2_map)))
    truth = pq.read_table(out / "truth.parquet").to_pylist()
    for row in truth:
        for route in row["route_lanes"]:
            lanes = route.split()
            for a, b in itertools.pairwise(lanes):
                # a successor, or a lane change into a real neighbour of the successor
                assert b in real_succ[a] or any(b in neighbours[s] for s in real_succ[a]), route
        written = json.loads(next((out / row["scenario_id"]).glob("log_map_archive_*.json")).read_text())
        for lane_id, seg in written["lane_segments"].items():
            assert lane_id in real_succ
            assert {str(s) for s in seg["successors"]} <= real_succ[lane_id]
            for side in ("left_neighbor_id", "right_neighbor_id"):  # only real, same-direction neighbours
                assert seg[side] is None or str(seg[side]) == str(real[lane_id][side])
    share = np.mean([_brute_force_multimodal([tuple(p) for p in r["future_endpoints"]], tuple(r["target_now"]))
                     for r in truth])  # fmt: skip
    # 6 s horizon: the along-track spread leaves fewer clusters of 10% within 2 m than Argoverse 1's 3 s
    # (25% here, 38% on 40 scenarios; see docs/benchmarks.md); at least one target in five is multimodal
    assert share >= 0.2
    _check_preprocess(PreprocessConfig(format="argoverse2", inputs=(str(out),)), tmp_path, truth)


def test_map_options_checked(av2_map: Path, tmp_path: Path) -> None:
    with pytest.raises(StageError, match="--map-dir"):
        run_synth(SynthConfig("waymo", 2, str(tmp_path / "a"), map_dir=str(tmp_path)))
    with pytest.raises(StageError, match="--map-file"):
        run_synth(SynthConfig("argoverse1", 2, str(tmp_path / "b"), map_file=str(av2_map)))
    with pytest.raises(StageError, match="no pruned_argoverse"):
        run_synth(SynthConfig("argoverse1", 2, str(tmp_path / "c"), map_dir=str(tmp_path)))
    assert not (tmp_path / "c").exists()
