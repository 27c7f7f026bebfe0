"""What the figures draw: artists and their data read back from the Figure, and pixel colours where the
heatmap, the goals and the ground truth must be (a hand-built scene in the normalised frame)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.colors import to_rgba

from dtnt_pipeline.goals.heatmap import Heatmap
from dtnt_pipeline.viz import figures, load, scene

FUTURE = np.column_stack([np.zeros(10), np.arange(1.0, 11.0) * 2.0])  # straight ahead, 20 m in 10 steps


def _scene(with_heatmap: bool = True) -> load.Scene:
    lanes = [np.array([[-2.0, -10.0], [-2.0, 0.0], [-2.0, 30.0]]), np.array([[2.0, -10.0], [2.0, 30.0]])]
    vectors = np.concatenate([np.column_stack([p[:-1], p[1:], np.arange(len(p) - 1)]) for p in lanes])
    owner = np.concatenate([np.full(len(p) - 1, i) for i, p in enumerate(lanes)])
    history = np.column_stack([np.zeros(5), np.arange(-8.0, 1.0, 2.0)])
    other = np.array([[6.0, -5.0], [6.0, -3.0], [6.0, -1.0]])
    agents = np.concatenate([np.column_stack([history[:-1], history[1:], np.zeros((4, 2))]),
                             np.column_stack([other[:-1], other[1:], np.zeros((2, 2))])])  # fmt: skip
    heat = Heatmap(goals=np.array([[0.0, 20.0], [1.0, 20.0], [0.0, 12.0], [9.0, 9.0]]),
                        probs=np.array([0.6, 0.3, 0.1, 1e-6]))  # fmt: skip
    return load.Scene(
        sample_id="synthetic/s/t", origin_m=np.zeros(2), theta_rad=0.0, history_m=history, future_m=FUTURE,
        future_valid=np.ones(10, dtype=bool), agent_vectors=agents, agent_vector_polyline=np.r_[[0] * 4, [1] * 2],
        agent_is_target=np.array([True, False]), map_vectors=vectors, map_vector_polyline=owner,
        map_polyline_kind=np.array([0, 0]), candidates=np.array([[-2.0, 5.0], [2.0, 5.0], [0.0, 25.0]]),
        heatmap=heat if with_heatmap else None,
    )  # fmt: skip


def _selection() -> load.Selection:
    ends = np.array([[-1.0, 20.5], [5.0, 20.0]])  # FDE 1.12 m and 5 m: a hit
    ramp = np.linspace(0.1, 1.0, 10)[:, None]
    trajectories = np.stack([ramp * e for e in ends])
    return load.Selection(goals=ends, probabilities=np.array([0.7, 0.3]), trajectories=trajectories)


def _scatters(ax) -> list[PathCollection]:
    return [c for c in ax.collections if isinstance(c, PathCollection)]


def _pixel(fig, ax, xy: tuple[float, float]) -> np.ndarray:
    """RGB (0-255) of the rendered figure at data point xy of ax."""
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    x, y = ax.transData.transform(xy)
    return image[image.shape[0] - int(np.rint(y)), int(np.rint(x))]


def test_plot_scene_draws_every_layer_with_its_data() -> None:
    s, sel = _scene(), _selection()
    fig = figures.plot_scene(s, sel)
    ax = fig.axes[0]
    # map: one LineCollection per style holding exactly the two lane polylines
    maps = [c for c in ax.collections if isinstance(c, LineCollection)]
    lane_paths = sorted(tuple(map(tuple, seg)) for c in maps for seg in c.get_segments() if len(seg) > 0)
    assert [(-2.0, -10.0), (-2.0, 0.0), (-2.0, 30.0)] in [list(p) for p in lane_paths]
    assert [(2.0, -10.0), (2.0, 30.0)] in [list(p) for p in lane_paths]
    # heatmap: the three goals above peak * 1e-3, least probable first, coloured by probability on a log scale
    heat = [c for c in _scatters(ax) if c.get_array() is not None and len(c.get_offsets()) == 3]
    assert len(heat) == 1
    np.testing.assert_allclose(heat[0].get_offsets(), [[0.0, 12.0], [1.0, 20.0], [0.0, 20.0]])
    np.testing.assert_allclose(heat[0].get_array(), [0.1, 0.3, 0.6])
    assert heat[0].norm.vmin == pytest.approx(0.6e-3) and heat[0].norm.vmax == pytest.approx(0.6)
    assert len(fig.axes) == 2  # the heatmap's colorbar
    # candidates: grey dots at the goal candidates
    grey = [c for c in _scatters(ax) if np.allclose(c.get_facecolor()[0], to_rgba(scene.CANDIDATE_COLOR))]
    np.testing.assert_allclose(grey[0].get_offsets(), s.candidates)
    # selected goals: orange stars, the more probable one larger
    stars = [c for c in _scatters(ax) if np.allclose(c.get_facecolor()[0][:3], to_rgba(scene.PREDICTION_COLOR)[:3])]
    by_goal = {tuple(np.round(c.get_offsets()[0], 6)): c.get_sizes()[0] for c in stars}
    assert set(by_goal) == {(-1.0, 20.5), (5.0, 20.0)} and by_goal[(-1.0, 20.5)] > by_goal[(5.0, 20.0)]
    # trajectories: from the origin along each completion, wider for the more probable one
    orange = [line for line in ax.lines if line.get_color() == scene.PREDICTION_COLOR]
    assert len(orange) == 2
    widths = {}
    for line in orange:
        data = np.column_stack(line.get_data())
        np.testing.assert_allclose(data[0], [0.0, 0.0])
        k = int(np.argmin([np.hypot(*(data[-1] - g)) for g in sel.goals]))
        np.testing.assert_allclose(data[1:], sel.trajectories[k])
        widths[k] = line.get_linewidth()
    assert widths[0] > widths[1]
    # ground truth: green from the origin through the future; the target's history in dark blue
    truth = [line for line in ax.lines if line.get_color() == scene.TRUTH_COLOR]
    np.testing.assert_allclose(np.column_stack(truth[0].get_data()), np.vstack([[0.0, 0.0], FUTURE]))
    target = [line for line in ax.lines if line.get_color() == scene.TARGET_COLOR]
    np.testing.assert_allclose(np.column_stack(target[0].get_data()), s.history_m)
    assert "minFDE 1.12 m" in ax.get_title() and "synthetic/s/t" in ax.get_title()
    # pixels: the heatmap peak is red, the best goal's star orange, the truth's last point green
    r, g, b = _pixel(fig, ax, (1.0, 20.0))
    assert r > g + 60 and r > b + 60
    r, g, b = _pixel(fig, ax, (5.0, 20.0))
    assert r > 200 and 100 < g < 180 and b < 80
    r, g, b = _pixel(fig, ax, (0.0, 19.0))  # on the truth line between two heatmap cells
    assert g > r + 40 and g > b + 40


def test_a_scene_without_heatmap_has_no_colorbar_and_no_red() -> None:
    fig = figures.plot_scene(_scene(with_heatmap=False))
    ax = fig.axes[0]
    assert len(fig.axes) == 1 and not any(c.get_array() is not None for c in _scatters(ax))
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    red = (image[..., 0] > image[..., 1] + 60) & (image[..., 0] > image[..., 2] + 60) & (image[..., 1] < 60)
    assert red.sum() == 0
    assert not any(line.get_color() == scene.PREDICTION_COLOR for line in ax.lines)


def test_comparison_panels_draw_each_selection() -> None:
    s = _scene()
    other = load.Selection(goals=np.array([[-5.0, 10.0]]), probabilities=np.array([1.0]))
    fig = figures.plot_comparison(s, {"A": _selection(), "B": other})
    a, b = fig.axes[:2]
    assert a.get_title().startswith("A\nminFDE 1.12 m") and b.get_title().startswith("B\nminFDE")
    assert a.get_xlim() == b.get_xlim() and a.get_ylim() == b.get_ylim()  # one view box for all panels
    stars_b = [c for c in _scatters(b) if np.allclose(c.get_facecolor()[0][:3], to_rgba(scene.PREDICTION_COLOR)[:3])]
    assert [tuple(c.get_offsets()[0]) for c in stars_b] == [(-5.0, 10.0)]
    fde = np.hypot(5.0, 10.0)
    assert f"minFDE {fde:.2f} m" in b.get_title()


def test_fde_histogram_counts_threshold_and_legend() -> None:
    fig = figures.plot_fde_histogram({"a": np.array([0.55, 0.55, 0.55, 3.05, np.nan]), "b": np.array([1.05])},
                                     miss_threshold_m=2.0)  # fmt: skip
    ax = fig.axes[0]
    patches = ax.patches
    assert len(patches) == 2
    heights = [p.get_xy()[:, 1].max() for p in patches]
    assert heights == [3.0, 1.0]
    a_xy = patches[0].get_xy()
    tall = a_xy[a_xy[:, 1] == 3.0][:, 0]
    assert tall.min() <= 0.55 <= tall.max() and tall.max() - tall.min() == pytest.approx(0.1)  # 40 bins on 0-4 m
    one = a_xy[a_xy[:, 1] == 1.0][:, 0]
    assert one.min() <= 3.05 <= one.max()
    vertical = [line for line in ax.lines if line.get_linestyle() == "--"]
    assert list(vertical[0].get_xdata()) == [2.0, 2.0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["a (n=4, mean 1.18 m, MR 25.0%)", "b (n=1, mean 1.05 m, MR 0.0%)", "miss threshold 2 m"]


def test_mr_vs_budget_draws_the_rates_in_percent() -> None:
    budgets = [20, 50, 100]
    fig = figures.plot_mr_vs_budget(budgets, {"optimize": [0.3, 0.2, 0.1], "NMS": [0.25]})
    ax = fig.axes[0]
    lines = {line.get_label(): line for line in ax.lines}
    np.testing.assert_allclose(lines["optimize"].get_xdata(), budgets)
    np.testing.assert_allclose(lines["optimize"].get_ydata(), [30.0, 20.0, 10.0])
    np.testing.assert_allclose(lines["NMS (25.0%)"].get_ydata(), [25.0] * 3)
    assert lines["NMS (25.0%)"].get_linestyle() == "--" and ax.get_xscale() == "log"


def test_loss_curves_plot_every_logged_value(tmp_path: Path) -> None:
    path = tmp_path / "metrics.jsonl"
    records = [{"epoch": e, "loss": 4.0 - e, "val": {"loss": 5.0 - 2 * e}, "lr": 10.0**-e} for e in range(3)]
    path.write_text("\n".join(json.dumps(r) for r in records) + "\n")
    fig = figures.plot_loss_curves(path)
    drawn = {(ax.get_title(), line.get_label()): line for ax in fig.axes for line in ax.lines}
    found = {label: line.get_ydata().tolist() for (_, label), line in drawn.items()}
    assert [4.0, 3.0, 2.0] in found.values() and [5.0, 3.0, 1.0] in found.values()
    assert [1.0, 0.1, 0.01] in [list(np.round(v, 12)) for v in found.values()]
