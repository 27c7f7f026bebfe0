"""dtnt synth: file structure against the real samples, round trips through the readers and `dtnt preprocess`,
truth consistency, branch frequencies, diversity and byte-identical output."""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy import stats as scipy_stats

from dtnt_pipeline.io.arrow import row_array
from dtnt_pipeline.raw import find_inputs, read_unit
from dtnt_pipeline.raw.argoverse1_map import find_city_maps
from dtnt_pipeline.raw.tfrecord import iter_tfrecord
from dtnt_pipeline.raw.waymo_proto import decode_scenario
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.synth.agents import spawn_core, spawn_rest
from dtnt_pipeline.synth.layouts import LAYOUTS, STOP_PROB
from dtnt_pipeline.synth.naming import TIME_BASES
from dtnt_pipeline.synth.run import TRUTH_SCHEMA, SynthConfig, run_synth
from dtnt_pipeline.synth.scenario import generate
from dtnt_pipeline.synth.simulate import observe
from dtnt_pipeline.synth.sites import make_site, scenario_rng
from dtnt_pipeline.synth.stats import summarise
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.support import invoke, stage_rows

FORMATS = ("argoverse1", "argoverse2", "waymo")
N = 16
SEED = 5


@pytest.fixture(scope="session")
def synth_sets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A small set per format (N scenarios, 32 futures), generated once."""
    root = tmp_path_factory.mktemp("synth")
    for fmt in FORMATS:
        run_synth(SynthConfig(format=fmt, num_scenarios=N, out_dir=str(root / fmt), seed=SEED, num_futures=32))
    return {fmt: root / fmt for fmt in FORMATS}


def _truth(out: Path) -> dict[str, dict]:
    rows = pq.read_table(out / "truth.parquet").to_pylist()
    return {r["scenario_id"]: r for r in rows}


def _read_all(fmt: str, out: Path) -> list:
    maps = find_city_maps(out / "map_files") if fmt == "argoverse1" else {}
    units = find_inputs(fmt, [out])
    found = [s for unit in units for s in read_unit(fmt, unit, maps)]
    assert all(not isinstance(s, Exception) for s in found), [s for s in found if isinstance(s, Exception)][:2]
    return found


# ----------------------------------------------------------------------------------- structure vs real files
def test_argoverse1_structure_matches_real(synth_sets: dict[str, Path], av1_dir: Path) -> None:
    out = synth_sets["argoverse1"]
    real_csv = next((av1_dir / "forecasting_sample").glob("*.csv")).read_text().splitlines()
    csvs = sorted((out / "data").glob("*.csv"))
    assert [p.stem for p in csvs] == sorted(str(i + 1) for i in range(N))
    lines = csvs[0].read_text().splitlines()
    assert lines[0] == real_csv[0]
    rows = [line.split(",") for line in lines[1:]]
    assert {r[2] for r in rows} == {"AV", "AGENT", "OTHERS"}
    assert rows[0][1] == "00000000-0000-0000-0000-000000000000" and rows[0][2] == "AV"  # AV first, as real
    assert len({r[0] for r in rows}) == 50 and len({r[1] for r in rows if r[2] == "AGENT"}) == 1
    with open(av1_dir / "map_files" / "pruned_argoverse_PIT_10314_vector_map.xml", "rb") as handle:
        head = handle.read(2000).decode()
        handle.seek(-200_000, 2)
        real_head = head + handle.read().decode()  # the first nodes and the last ways
    ours = next((out / "map_files").glob("pruned_argoverse_SYN*_9000*_vector_map.xml")).read_text()
    assert ours.splitlines()[:2] == real_head.splitlines()[:2]
    element = re.compile(r"<(\w+)[ >]")
    assert set(element.findall(ours)) == set(element.findall(real_head))
    tag_keys = re.compile(r'<tag k="(\w+)"')
    assert set(tag_keys.findall(ours)) == set(tag_keys.findall(real_head))
    root = ET.fromstring(ours)
    way = root.find("way")
    assert way is not None and len(way.findall("nd")) == 10
    real_way = ET.fromstring(re.search(r"<way .*?</way>", real_head, re.S).group(0))  # type: ignore[union-attr]
    assert [t.get("k") for t in way.findall("tag")][:5] == [t.get("k") for t in real_way.findall("tag")][:5]
    assert [c.tag for c in way][:6] == [c.tag for c in real_way][:6]


def test_argoverse2_structure_matches_real(synth_sets: dict[str, Path], av2_dir: Path) -> None:
    real_dir = next(p for p in av2_dir.iterdir() if p.is_dir())
    real_schema = pq.read_schema(next(real_dir.glob("scenario_*.parquet")))
    real_map = json.loads(next(real_dir.glob("log_map_archive_*.json")).read_text())
    dirs = sorted(p for p in synth_sets["argoverse2"].iterdir() if p.is_dir())
    assert len(dirs) == N
    sid = dirs[0].name
    schema = pq.read_schema(dirs[0] / f"scenario_{sid}.parquet")
    assert [(f.name, f.type) for f in schema] == [(f.name, f.type) for f in real_schema]
    maps = [json.loads(next(d.glob("log_map_archive_*.json")).read_text()) for d in dirs]
    ours = maps[0]
    assert all(sorted(m) == sorted(real_map) for m in maps)
    for section in real_map:
        record = next(r for m in maps for r in m[section].values())  # not every layout has crossings
        assert sorted(record) == sorted(next(iter(real_map[section].values())))
    lane = next(iter(ours["lane_segments"].values()))
    assert sorted(lane["centerline"][0]) == ["x", "y", "z"]
    table = pq.read_table(dirs[0] / f"scenario_{sid}.parquet")
    assert set(table.column("object_category").to_pylist()) >= {1, 3}
    assert table.column("num_timestamps")[0].as_py() == 110
    assert "AV" in table.column("track_id").to_pylist()


def test_waymo_structure_matches_real(synth_sets: dict[str, Path], waymo_file: Path) -> None:
    real = decode_scenario(next(iter_tfrecord(waymo_file)).data)
    files = sorted(synth_sets["waymo"].glob("synthetic.tfrecord-*"))
    assert [f.name for f in files] == ["synthetic.tfrecord-00000-of-00001"]
    records = list(iter_tfrecord(files[0]))
    assert len(records) == N
    ours = decode_scenario(records[0].data)
    assert {f.name for f, _ in ours.ListFields()} == {f.name for f, _ in real.ListFields()}
    assert ours.current_time_index == real.current_time_index == 10
    assert len(ours.timestamps_seconds) == len(real.timestamps_seconds) == 91
    assert all(len(t.states) == 91 for t in ours.tracks)
    kinds = {f.WhichOneof("feature_data") for f in ours.map_features}
    assert kinds <= {f.WhichOneof("feature_data") for f in real.map_features} | {"stop_sign"}
    assert {"lane", "road_line", "road_edge"} <= kinds
    assert len(ours.tracks_to_predict) == 1 and ours.tracks_to_predict[0].track_index == 0


# ----------------------------------------------------------------------------------- readers and truth
@pytest.mark.parametrize("fmt", FORMATS)
def test_readers_round_trip(fmt: str, synth_sets: dict[str, Path]) -> None:
    out = synth_sets[fmt]
    truth = _truth(out)
    scenarios = _read_all(fmt, out)
    assert sorted(s.scenario_id for s in scenarios) == sorted(truth)
    for read in scenarios:
        row = truth[read.scenario_id]
        index = [s for s in range(N) if generate(SEED, s, fmt, N, 32).scenario.scenario_id == read.scenario_id]
        made = generate(SEED, index[0], fmt, N, 32).scenario
        order = [list(read.tracks.track_ids).index(t) for t in made.tracks.track_ids]
        np.testing.assert_array_equal(read.tracks.valid[order], made.tracks.valid)
        np.testing.assert_array_equal(read.tracks.positions_m[order], made.tracks.positions_m)  # bit for bit
        target = int(read.target_indices[0])
        assert read.tracks.track_ids[target] == row["track_id"]
        assert read.num_observed_steps == TIME_BASES[fmt].num_observed
        endpoints = np.array(row["future_endpoints"])
        recorded = read.tracks.positions_m[target, -1]
        assert np.array_equal(endpoints[row["recorded_draw"]], recorded)  # literally one of the draws
        assert not read.extra.get("warnings")


@pytest.mark.parametrize("fmt", FORMATS)
def test_preprocess_round_trip(fmt: str, synth_sets: dict[str, Path], tmp_path: Path) -> None:
    out = synth_sets[fmt]
    inputs = (str(out / "data"),) if fmt == "argoverse1" else (str(out),)
    config = PreprocessConfig(
        format=fmt, inputs=inputs, map_dir=str(out / "map_files") if fmt == "argoverse1" else None
    )
    result = run_preprocess(config, tmp_path, RunOptions(progress=False))
    assert result.num_skipped == 0 and result.num_warnings == 0
    table = stage_rows(WorkDir(tmp_path).vectors)
    truth = _truth(out)
    ids = table.column(S.SCENARIO_ID).to_pylist()
    assert sorted(ids) == sorted(truth)
    for i, sid in enumerate(ids):
        row = truth[sid]
        assert table.column(S.TARGET_TRACK_ID)[i].as_py() == row["track_id"]
        future = row_array(table.column(S.TARGET_FUTURE), i)
        origin = (table[S.ORIGIN_X_M][i].as_py(), table[S.ORIGIN_Y_M][i].as_py())
        end = to_world(future[-1:], *origin, table[S.THETA_RAD][i].as_py())[0]
        np.testing.assert_allclose(end, row["future_endpoints"][row["recorded_draw"]], atol=1e-6)
        assert table.column(S.MAP_VECTORS)[i].as_py(), "the map window around the target is not empty"


def test_truth_table(synth_sets: dict[str, Path]) -> None:
    table = pq.read_table(synth_sets["waymo"] / "truth.parquet")
    assert table.schema == TRUTH_SCHEMA
    for row in table.to_pylist():
        assert len(row["future_endpoints"]) == row["num_futures"] == 32
        assert len(row["draw_route"]) == 32 and max(row["draw_route"]) < len(row["route_probabilities"])
        assert abs(sum(row["route_probabilities"]) - 1.0) < 1e-9
        assert row["draw_route"][row["recorded_draw"]] == row["recorded_route"]
        assert len(row["route_lanes"]) == len(row["route_decisions"]) == len(row["route_probabilities"])


def test_target_past_does_not_depend_on_other_agents() -> None:
    """The futures condition on the target's past; that past is made by the target (and its leader) alone."""
    for index in range(12):
        rng = scenario_rng(3, index)
        site = make_site(3, index)
        tb = TIME_BASES["argoverse2"]
        core = spawn_core(site.graph, tb, rng)
        alone = observe(site.graph, core, STOP_PROB.get(site.kind, 0.0)).past_s_m
        agents = spawn_rest(site.graph, core, tb, rng)
        together = observe(site.graph, agents, STOP_PROB.get(site.kind, 0.0)).past_s_m
        np.testing.assert_array_equal(together[: len(core)], alone)


# ----------------------------------------------------------------------------------- the distribution
@pytest.fixture(scope="module")
def many_truths() -> list:
    """Truths of 640 Argoverse 1 scenarios (the shortest horizon, hence the hardest for diversity; targets sit
    mostly before turns, so lane-change decisions need this many to be tested)."""
    return [generate(11, i, "argoverse1", 96, 64).truth for i in range(640)]


def test_branch_frequencies_match_stated(many_truths: list) -> None:
    groups = summarise(many_truths)["branch_frequencies"]
    tested = {k: g for k, g in groups.items() if "p_value" in g and g["n"] >= 15}
    assert len(tested) >= 8
    assert all(g["p_value"] > 1e-3 for g in tested.values()), {k: g["p_value"] for k, g in tested.items()}
    chi2 = sum(g["chi2"] for g in tested.values())
    dof = sum(g["dof"] for g in tested.values())
    assert scipy_stats.chi2.sf(chi2, dof) > 1e-3
    junction = [k for k in tested if "lane_change" not in k]
    assert {k.split("/")[0] for k in junction} >= {"four_way", "t_junction", "roundabout", "merge"}


def test_draw_routes_match_route_probabilities(many_truths: list) -> None:
    chi2, dof = 0.0, 0
    for t in many_truths:
        probs = t.route_probs
        if len(probs) < 2:
            continue
        counts = np.bincount(t.draw_route, minlength=len(probs))
        expected = probs * len(t.draw_route)
        chi2 += float(((counts - expected) ** 2 / expected).sum())
        dof += len(probs) - 1
    assert dof > 100 and scipy_stats.chi2.sf(chi2, dof) > 1e-3


def test_diversity(many_truths: list, synth_sets: dict[str, Path]) -> None:
    assert summarise(many_truths)["lane_sequences"]["share_two_or_more"] >= 0.4
    for fmt in ("argoverse2", "waymo"):
        plausible = pq.read_table(synth_sets[fmt] / "truth.parquet").column("num_plausible_routes").to_numpy()
        assert (plausible >= 2).mean() >= 0.4
    assert {t.layout for t in many_truths} == set(LAYOUTS)


# ----------------------------------------------------------------------------------- determinism and CLI
def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("fmt", FORMATS)
def test_byte_identical_for_seed_and_workers(fmt: str, tmp_path: Path, synth_sets: dict[str, Path]) -> None:
    config = SynthConfig(format=fmt, num_scenarios=N, out_dir=str(tmp_path / "w2"), seed=SEED, num_futures=32)
    if fmt == "argoverse1":  # several chunks on two workers (the same files as one chunk on one)
        config = SynthConfig(**{**config.__dict__, "workers": 2, "chunk_size": 5})
    run_synth(config)
    assert _files(tmp_path / "w2") == _files(synth_sets[fmt])
    if fmt == "waymo":  # Waymo groups chunks into files, so compare chunked runs with each other
        for workers in (1, 2):
            cfg = SynthConfig(**{**config.__dict__, "out_dir": str(tmp_path / f"c{workers}"), "workers": workers,
                                 "chunk_size": 6})  # fmt: skip
            run_synth(cfg)
        assert _files(tmp_path / "c1") == _files(tmp_path / "c2")
        assert len(list((tmp_path / "c1").glob("synthetic.tfrecord-*-of-00003"))) == 3


def test_other_seed_differs(tmp_path: Path, synth_sets: dict[str, Path]) -> None:
    run_synth(SynthConfig(format="argoverse1", num_scenarios=N, out_dir=str(tmp_path), seed=SEED + 1, num_futures=32))
    assert (tmp_path / "data" / "1.csv").read_bytes() != (synth_sets["argoverse1"] / "data" / "1.csv").read_bytes()


def test_cli(tmp_path: Path) -> None:
    code, text = invoke(["synth", "--help"])
    assert code == 0 and "--futures" in text and "truth.parquet" in text
    out = tmp_path / "set"
    args = ["synth", "--format", "waymo", "--scenarios", "3", "--out", str(out), "--futures", "8", "--stats"]
    code, text = invoke(args)
    assert code == 0 and "branch frequencies" in text and "lane sequences" in text and "multimodal targets" in text
    stats = json.loads((out / "stats.json").read_text())
    assert stats["scenarios"] == 3 and sum(stats["layouts"].values()) == 3
    assert json.loads((out / "synth.json").read_text())["complete"] is True
    code, text = invoke(args)
    assert code == 1 and "--overwrite" in text
    assert invoke([*args, "--overwrite"])[0] == 0
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    code, text = invoke(["synth", "--format", "argoverse1", "--scenarios", "1", "--out", str(foreign), "--overwrite"])
    assert code == 1 and (foreign / "keep.txt").exists()


def test_truth_reads_with_pyarrow_list_of_points(synth_sets: dict[str, Path]) -> None:
    column = pq.read_table(synth_sets["argoverse2"] / "truth.parquet").column("future_endpoints")
    assert pa.types.is_fixed_size_list(column.type.value_type) and column.type.value_type.list_size == 2
