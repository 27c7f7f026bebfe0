"""dtnt plot and the viz figures on Argoverse 1 samples (generated and real) with hand-made heatmaps and predictions."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.evaluate import load_ground_truth
from dtnt_pipeline.io.arrow import rows_to_table
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.schemas import goals as G
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.schemas.predictions import predictions_table
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.viz import figures, load, scene
from dtnt_pipeline.workdir import GOALS, HEATMAPS, WorkDir
from tests.support import invoke, write_stage

# (lateral, longitudinal) endpoint offsets in the sample's frame, growing linearly along the future
OFFSETS = {
    "nms": ([(3.0, 0.0), (0.0, 1.5), (-2.5, 0.0)], [0.5, 0.3, 0.2]),
    "optimize": ([(0.5, 0.0), (6.0, -3.0), (-6.0, -3.0)], [0.4, 0.3, 0.3]),
}


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk; asserts the PNG signature."""
    head = Path(path).read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    assert head[12:16] == b"IHDR"
    width, height = struct.unpack(">II", head[16:24])
    return width, height


def expected_px(size_in: tuple[float, float]) -> tuple[int, int]:
    return round(size_in[0] * figures.DPI), round(size_in[1] * figures.DPI)


def _write_heatmaps(work: Path) -> None:
    """A heatmap per sample on the map vectors' start points: a bump at the true endpoint."""
    table = read_table(WorkDir(work).vectors, columns=["sample_id", "map_vectors", "target_future"])
    rows = []
    for sid, vectors, future in zip(*(table.column(c).to_pylist() for c in table.column_names), strict=True):
        goals = np.asarray(vectors, dtype=np.float32)[:, :2]
        d = np.hypot(*(goals - np.asarray(future[-1])).T)
        p = np.exp(-(d**2) / 8.0) + 1e-5
        rows.append({H.SAMPLE_ID: sid, H.GOALS: goals, H.PROBS: (p / p.sum()).astype(np.float32),
                     H.NUM_CANDIDATES: len(goals), H.LANES_KEPT: 0})  # fmt: skip
    write_stage(WorkDir(work).heatmaps, HEATMAPS, [rows_to_table(rows, H.ARROW_SCHEMA)])


def _write_predictions(work: Path, selector: str) -> Path:
    """The ground truth with each endpoint offset (reached linearly along the future), in the world frame."""
    gt = load_ground_truth(WorkDir(work).vectors)
    offsets, probs = OFFSETS[selector]
    ramp = np.linspace(1.0 / gt.future_m.shape[1], 1.0, gt.future_m.shape[1])[:, None]
    trajectories = []
    for b in range(len(gt.sample_ids)):
        local = np.stack([gt.future_m[b] + ramp * np.array(o) for o in offsets])
        trajectories.append(to_world(local, gt.origin_m[b, 0], gt.origin_m[b, 1], gt.theta_rad[b]))
    n = len(gt.sample_ids)
    table = predictions_table(list(gt.sample_ids), list(gt.scenario_ids), ["t"] * n, trajectories,
                              [np.array(probs)] * n, [t[:, -1] for t in trajectories], selector)  # fmt: skip
    path = work / f"{selector}.parquet"
    pq.write_table(table, path)
    return path


@pytest.fixture(scope="module")
def work(av1_source: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("viz")
    inputs = (str(av1_source / "forecasting_sample"),)
    config = PreprocessConfig("argoverse1", inputs, str(av1_source / "map_files"))
    run_preprocess(config, out, RunOptions(progress=False))
    _write_heatmaps(out)
    for selector in OFFSETS:
        _write_predictions(out, selector)
    return out


@pytest.fixture(scope="module")
def ids(work: Path) -> list[str]:
    return load.all_sample_ids(WorkDir(work).vectors)


# ----------------------------------------------------------------------------------------------------------
# Loading


def test_scene_rows_and_predictions_in_the_sample_frame(work: Path, ids: list[str]) -> None:
    s = load.load_scene(work, ids[1])
    assert s.sample_id == ids[1] and s.history_m.shape == (20, 2) and s.future_m.shape == (30, 2)
    np.testing.assert_allclose(s.history_m[-1], 0.0, atol=1e-9)
    assert s.heatmap is not None and s.heatmap.goals.shape == (len(s.heatmap.probs), 2)
    assert s.candidates is None  # no goals stage here
    selection = load.load_selections([work / "nms.parquet"], [s])[0]["nms"]
    assert selection.trajectories is not None and selection.trajectories.shape == (3, 30, 2)
    np.testing.assert_allclose(selection.trajectories[1, -1], s.future_m[-1] + [0.0, 1.5], atol=1e-6)
    metrics = scene.selection_metrics(s, selection)
    assert metrics is not None
    assert metrics["minFDE"] == pytest.approx(1.5) and metrics["miss"] == 0.0
    assert scene.metrics_text(metrics).startswith("minFDE 1.50 m · minADE")


def test_goals_only_selection_is_scored_on_its_endpoint(work: Path, ids: list[str]) -> None:
    s = load.load_scene(work, ids[0], heatmaps=False)
    goals = s.future_m[-1] + np.array([[3.0, 0.0], [0.0, -2.5]])
    metrics = scene.selection_metrics(s, load.Selection(goals=goals, probabilities=np.array([0.6, 0.4])))
    assert metrics is not None and metrics["minFDE"] == pytest.approx(2.5) and metrics["miss"] == 1.0
    assert np.isnan(metrics["minADE"]) and "minADE" not in scene.metrics_text(metrics)


def test_goal_candidates_come_from_the_goals_stage(work: Path, ids: list[str], tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    (WorkDir(data).vectors).symlink_to(WorkDir(work).vectors)
    goals = np.array([[0.0, 5.0], [1.0, 6.0]], dtype=np.float32)
    row = {G.SAMPLE_ID: ids[2], G.NUM_GOALS: 2, G.GOALS: goals, G.GOAL_LANE: np.zeros(2, np.int32),
           G.GOAL_COVER_COUNT: np.ones(2, np.int32), G.GOAL_COVER_LANES: np.zeros(2, np.int32), G.GOAL_LABEL: 0,
           G.GOAL_LABEL_DIST_M: 0.0, G.LANE_LABEL: 0, G.LANE_LABEL_DIST_M: 0.0, G.ENDPOINT_IN_REGION: True}  # fmt: skip
    write_stage(WorkDir(data).goals, GOALS, [rows_to_table([row], G.ARROW_SCHEMA)])
    s = load.load_scene(data, ids[2])
    assert s.heatmap is None and s.candidates is not None
    np.testing.assert_array_equal(s.candidates, goals)
    out = figures.save_figure(figures.plot_scene(s), tmp_path / "c.png")
    assert png_size(out) == expected_px(figures.SCENE_SIZE_IN)


def test_missing_sample_id_is_a_clear_error(work: Path, ids: list[str]) -> None:
    with pytest.raises(StageError, match=r"sample ID nope not found in .*vectors; e\.g\. argoverse1/") as info:
        load.load_scene(work, "nope")
    assert ids[0] in str(info.value)
    code, output = invoke(["plot", "--data", str(work), "--sample-id", "nope", "--out", str(work / "x.png")])
    assert code == 1 and "error: sample ID nope not found" in output
    assert not (work / "x.png").exists()


def test_required_heatmaps_and_unknown_selectors_are_errors(work: Path, ids: list[str], tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    (WorkDir(data).vectors).symlink_to(WorkDir(work).vectors)
    with pytest.raises(StageError, match="no heatmaps: run `dtnt pseudo-label`"):
        load.load_scene(data, ids[0], heatmaps=True)
    args = ["plot", "--data", str(work), "--sample-id", ids[0], "--out", str(tmp_path / "x.png")]
    code, output = invoke([*args, "--predictions", str(work / "nms.parquet"), "--compare", "nms,setpred"])
    assert code == 1 and "error: selector setpred not in the predictions (they hold: nms)" in output
    nms = str(work / "nms.parquet")
    code, output = invoke([*args, "--predictions", nms, "--predictions", nms])
    assert code == 1 and "selector 'nms' appears twice" in output
    code, output = invoke([*args, "--random", "2"])
    assert code == 1 and "exactly one of --sample-id and --random" in output


def test_random_ids_are_deterministic_by_seed(work: Path, ids: list[str]) -> None:
    first = load.random_sample_ids(WorkDir(work).vectors, 3, seed=7)
    assert first == load.random_sample_ids(WorkDir(work).vectors, 3, seed=7) and len(set(first)) == 3
    assert set(first) <= set(ids)
    assert sorted(load.random_sample_ids(WorkDir(work).vectors, 99, seed=0)) == sorted(ids)


# ----------------------------------------------------------------------------------------------------------
# Drawing helpers


def test_polylines_split_vectors_by_polyline() -> None:
    vectors = np.array([[0, 0, 1, 0], [1, 0, 2, 0], [5, 5, 5, 6]], dtype=np.float32)
    lines = scene.polylines(vectors, np.array([0, 0, 3]))
    assert [line.tolist() for line in lines] == [[[0, 0], [1, 0], [2, 0]], [[5, 5], [5, 6]]]
    assert scene.nice_length_m(60.0) == 10.0 and scene.nice_length_m(3.0) == 1.0


def test_view_fits_the_trajectories_inside_the_map_window(work: Path, ids: list[str]) -> None:
    for sid in ids:
        s = load.load_scene(work, sid, heatmaps=False)
        selection = load.load_selections([work / "optimize.parquet"], [s])[0]["optimize"]
        box = scene.view_box(s, [selection])
        window = scene.map_window(s)
        assert selection.trajectories is not None
        pts = np.concatenate([s.history_m, s.future_m, selection.trajectories.reshape(-1, 2)])
        assert (pts[:, 0] > box.xmin).all() and (pts[:, 0] < box.xmax).all()
        assert (pts[:, 1] > box.ymin).all() and (pts[:, 1] < box.ymax).all()
        pad = scene.MARKER_PAD_M
        assert box.xmin >= min(window.xmin, pts[:, 0].min() - pad) - 1e-9
        assert box.ymax <= max(window.ymax, pts[:, 1].max() + pad) + 1e-9


# ----------------------------------------------------------------------------------------------------------
# Figures through the CLI


def test_plot_scene_with_heatmap_and_predictions(work: Path, ids: list[str], tmp_path: Path) -> None:
    out = tmp_path / "fig.png"
    code, output = invoke(["plot", "--data", str(work), "--sample-id", ids[0], "--predictions",
                           str(work / "nms.parquet"), "--heatmaps", "--out", str(out)])  # fmt: skip
    assert code == 0, output
    assert png_size(out) == expected_px(figures.SCENE_SIZE_IN)


def test_plot_compare_orders_panels_from_several_files(work: Path, ids: list[str], tmp_path: Path) -> None:
    out = tmp_path / "compare.png"
    code, output = invoke(["plot", "--data", str(work), "--sample-id", ids[3], "--predictions",
                           str(work / "nms.parquet"), "--predictions", str(work / "optimize.parquet"),
                           "--compare", "optimize,nms", "--out", str(out)])  # fmt: skip
    assert code == 0, output
    assert png_size(out) == expected_px(figures.comparison_size_in(2))
    s = load.load_scene(work, ids[3])
    found = load.load_selections([work / "nms.parquet", work / "optimize.parquet"], [s])[0]
    assert list(load.pick_selections(found, ("optimize", "nms"))) == ["optimize", "nms"]
    fig = figures.plot_comparison(s, load.pick_selections(found, ("optimize", "nms")))
    assert [ax.get_title().split("\n")[0] for ax in fig.axes[:2]] == ["optimize", "nms"]


def test_plot_random_grid(work: Path, tmp_path: Path) -> None:
    out = tmp_path / "grid.png"
    code, output = invoke(["plot", "--data", str(work), "--random", "4", "--seed", "0", "--predictions",
                           str(work / "optimize.parquet"), "--out", str(out)])  # fmt: skip
    assert code == 0, output
    assert figures.grid_shape(4) == (2, 2) and figures.grid_shape(5) == (2, 3) and figures.grid_shape(16) == (4, 4)
    assert png_size(out) == expected_px(figures.grid_size_in(4))


# ----------------------------------------------------------------------------------------------------------
# Report and training charts


def test_fde_histogram(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    fde = {"nms": rng.gamma(2.0, 0.8, 200), "optimize": np.r_[rng.gamma(2.0, 0.6, 200), np.nan], "empty": []}
    out = tmp_path / "hist.png"
    figures.plot_fde_histogram(fde, out)
    assert png_size(out) == expected_px(figures.CHART_SIZE_IN)


def test_mr_vs_budget(tmp_path: Path) -> None:
    out = tmp_path / "mr.png"
    budgets = [20, 50, 100, 200, 500]
    figures.plot_mr_vs_budget(budgets, {"optimize": [0.076, 0.072, 0.07, 0.069, 0.069], "NMS": [0.101]}, out)
    assert png_size(out) == expected_px(figures.CHART_SIZE_IN)
    with pytest.raises(ValueError, match="2 miss rates for 5 budgets"):
        figures.plot_mr_vs_budget(budgets, {"bad": [0.1, 0.2]})


def test_loss_curves(tmp_path: Path) -> None:
    path = tmp_path / "metrics.jsonl"
    lines = [{"epoch": e, "loss": 3.0 / (e + 1), "goal_loss": 1.0 / (e + 1), "val_loss": 3.5 / (e + 1),
              "lr": 1e-3, "note": "text", "best": True} for e in range(5)]  # fmt: skip
    lines.append({"step": 7, "loss": 9.0})  # no epoch: skipped
    path.write_text("\n".join(json.dumps(r) for r in lines) + "\n\n")
    epochs, columns = figures.read_metrics_jsonl(path)
    assert epochs.tolist() == [0, 1, 2, 3, 4] and sorted(columns) == ["goal_loss", "loss", "lr", "val_loss"]
    panels = figures.loss_panels(list(columns))
    assert panels == {"goal_loss": ["goal_loss"], "loss": ["loss", "val_loss"], "lr": ["lr"]}
    out = tmp_path / "loss.png"
    figures.plot_loss_curves(path, out)
    assert png_size(out) == expected_px(figures.loss_curves_size_in(3))
    path.write_text('{"epoch": 0, "loss": 1}\nnot json\n')
    with pytest.raises(StageError, match=r"metrics.jsonl:2: not JSON"):
        figures.plot_loss_curves(path, out)


def test_best_and_worst(work: Path, ids: list[str], tmp_path: Path) -> None:
    fde = figures.per_sample_min_fde(work, work / "optimize.parquet")
    assert sorted(fde) == sorted(ids) and all(v == pytest.approx(0.5) for v in fde.values())
    paths = figures.plot_best_worst(work, work / "optimize.parquet", tmp_path / "bw", n=2)
    assert [p.name for p in paths] == ["best.png", "worst.png"]
    assert all(png_size(p) == expected_px(figures.grid_size_in(2)) for p in paths)
