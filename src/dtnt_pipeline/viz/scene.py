"""Drawing primitives on one matplotlib Axes, in a sample's normalised frame (target heading up, +y).

Colours follow the paper's figures: heatmap red, chosen goals and trajectories orange, ground truth green.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PathCollection
from matplotlib.colors import ListedColormap, LogNorm
from matplotlib.lines import Line2D
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from dtnt_pipeline.goals.heatmap import Heatmap
from dtnt_pipeline.metrics.displacement import MISS_THRESHOLD_M, displacement_metrics
from dtnt_pipeline.raw.scenario import PolylineKind
from dtnt_pipeline.viz.load import Scene, Selection

METRICS_K = 6
LANE_COLOR = "0.55"
BOUNDARY_COLOR = "0.75"
EDGE_COLOR = "0.35"
AGENT_COLOR = "#6f8fb3"
TARGET_COLOR = "#1f3f8f"
CANDIDATE_COLOR = "0.6"
HEATMAP_CMAP = ListedColormap(colormaps["Reds"](np.linspace(0.25, 1.0, 192)), name="heatmap_reds")
PREDICTION_COLOR = "#ff8c00"
TRUTH_COLOR = "#2ca02c"
HEATMAP_DYNAMIC_RANGE = 1e-3  # colour scale floor relative to the peak; fainter goals are not drawn
HEATMAP_FIT_FRACTION = 1e-3  # heatmap points at least this fraction of the peak count for the view
MIN_VIEW_HALF_M = 15.0
MARGIN_FRACTION = 0.12
MIN_MARGIN_M = 5.0
MARKER_PAD_M = 2.0  # least room kept around the points a view fits, even where the map window ends
MAX_LEGEND_ENTRIES = 11  # five map styles, agents, target, candidates, heatmap, prediction, ground truth
NICE_LENGTHS_M = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)

# zorder per layer, bottom to top (the ground truth over predicted trajectories, under predicted goals)
Z_MAP, Z_CANDIDATES, Z_HEATMAP, Z_AGENTS, Z_TARGET, Z_PREDICTION, Z_TRUTH, Z_GOALS = 1, 2, 3, 4, 5, 6, 7, 8


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in metres."""

    xmin: float
    xmax: float
    ymin: float
    ymax: float


# ----------------------------------------------------------------------------------------------------------
# Polylines


def polylines(vectors: np.ndarray, polyline_index: np.ndarray) -> list[np.ndarray]:
    """Point arrays (n_i + 1, 2) of each polyline of VectorNet vectors (x0, y0, x1, y1, ...) grouped by index.

    The polyline's points are the (x0, y0) of its vectors followed by the (x1, y1) of its last vector.
    """
    if len(vectors) == 0:
        return []
    index = np.asarray(polyline_index)
    starts = np.flatnonzero(np.r_[True, index[1:] != index[:-1]])
    ends = np.r_[starts[1:], len(index)]
    v = np.asarray(vectors, dtype=np.float64)
    return [np.vstack([v[s:e, 0:2], v[e - 1, 2:4]]) for s, e in zip(starts, ends, strict=True)]


def _polyline_owner(polyline_index: np.ndarray) -> np.ndarray:
    """The polyline index of each group returned by `polylines`, in order."""
    index = np.asarray(polyline_index)
    return index[np.flatnonzero(np.r_[True, index[1:] != index[:-1]])] if len(index) else index


# ----------------------------------------------------------------------------------------------------------
# Layers


_MAP_STYLES: dict[int, dict[str, object]] = {
    int(PolylineKind.LANE_CENTERLINE): {"colors": LANE_COLOR, "linewidths": 0.9, "linestyles": "solid"},
    int(PolylineKind.LANE_BOUNDARY_LEFT): {"colors": BOUNDARY_COLOR, "linewidths": 0.7, "linestyles": "dashed"},
    int(PolylineKind.LANE_BOUNDARY_RIGHT): {"colors": BOUNDARY_COLOR, "linewidths": 0.7, "linestyles": "dashed"},
    int(PolylineKind.ROAD_LINE): {"colors": BOUNDARY_COLOR, "linewidths": 0.7, "linestyles": "dotted"},
    int(PolylineKind.ROAD_EDGE): {"colors": EDGE_COLOR, "linewidths": 1.1, "linestyles": "solid"},
    int(PolylineKind.CROSSWALK): {"colors": "0.85", "linewidths": 0.7, "linestyles": "solid"},
}


def draw_map(ax: Axes, scene: Scene) -> None:
    """Lane centerlines (grey), lane boundaries (kinds 1 / 2, dashed lighter), road lines, edges, crosswalks."""
    lines = polylines(scene.map_vectors, scene.map_vector_polyline)
    kinds = scene.map_polyline_kind[_polyline_owner(scene.map_vector_polyline)]
    for kind, style in _MAP_STYLES.items():
        picked = [line for line, k in zip(lines, kinds, strict=True) if int(k) == kind]
        if picked:
            ax.add_collection(LineCollection(picked, zorder=Z_MAP, capstyle="round", **style))


def draw_agents(ax: Axes, scene: Scene) -> None:
    """Other agents' observed histories (thin blue, dot at the last position) and the target's (thick, dark)."""
    lines = polylines(scene.agent_vectors, scene.agent_vector_polyline)
    owners = _polyline_owner(scene.agent_vector_polyline)
    is_target = scene.agent_is_target[owners] if len(owners) else np.zeros(0, dtype=bool)
    others = [line for line, t in zip(lines, is_target, strict=True) if not t]
    if others:
        ax.add_collection(LineCollection(others, colors=AGENT_COLOR, linewidths=1.0, alpha=0.8, zorder=Z_AGENTS))
        last = np.array([line[-1] for line in others])
        ax.scatter(last[:, 0], last[:, 1], s=10, color=AGENT_COLOR, zorder=Z_AGENTS, linewidths=0)
    history = scene.history_m
    ax.plot(history[:, 0], history[:, 1], color=TARGET_COLOR, linewidth=2.2, zorder=Z_TARGET, solid_capstyle="round")
    ax.scatter([0.0], [0.0], marker="^", s=40, color=TARGET_COLOR, zorder=Z_TARGET)


def draw_candidates(ax: Axes, candidates: np.ndarray | None) -> None:
    """Goal candidates as small grey dots."""
    if candidates is None or len(candidates) == 0:
        return
    ax.scatter(candidates[:, 0], candidates[:, 1], s=1.5, color=CANDIDATE_COLOR, linewidths=0, zorder=Z_CANDIDATES)


def draw_heatmap(ax: Axes, heatmap: Heatmap | None) -> PathCollection | None:
    """The goal heatmap in red, log colour scale from peak * HEATMAP_DYNAMIC_RANGE (fainter goals are left out)
    to the peak; returns the artist for a colorbar (None when nothing is drawn)."""
    if heatmap is None or not np.isfinite(heatmap.probs).any():
        return None
    peak = float(np.nanmax(heatmap.probs))
    floor = peak * HEATMAP_DYNAMIC_RANGE
    keep = np.isfinite(heatmap.probs) & (heatmap.probs >= floor) & (heatmap.probs > 0)
    if not keep.any():
        return None
    goals, probs = heatmap.goals[keep], heatmap.probs[keep]
    order = np.argsort(probs, kind="stable")  # peaks on top
    return ax.scatter(goals[order, 0], goals[order, 1], c=probs[order], cmap=HEATMAP_CMAP,
                      norm=LogNorm(vmin=floor, vmax=peak), s=7, marker="s", linewidths=0, zorder=Z_HEATMAP)  # fmt: skip


def _strengths(probabilities: np.ndarray) -> np.ndarray:
    """(K,) probabilities scaled to [0, 1] by the largest (NaN -> 0; all equal when none is positive)."""
    p = np.nan_to_num(np.asarray(probabilities, dtype=np.float64), nan=0.0)
    peak = p.max(initial=0.0)
    return p / peak if peak > 0 else np.ones_like(p)


def draw_selection(ax: Axes, selection: Selection | None, annotate: bool = True) -> None:
    """Chosen goals (orange stars) and completed trajectories (orange), line width and alpha by probability.

    annotate writes each goal's probability beside it.
    """
    if selection is None:
        return
    strength = _strengths(selection.probabilities)
    for k in np.argsort(strength, kind="stable"):
        alpha = 0.35 + 0.65 * strength[k]
        if selection.trajectories is not None:
            path = np.vstack([[0.0, 0.0], selection.trajectories[k]])
            ax.plot(path[:, 0], path[:, 1], color=PREDICTION_COLOR, linewidth=0.8 + 2.2 * strength[k], alpha=alpha,
                    zorder=Z_PREDICTION, solid_capstyle="round")  # fmt: skip
        goal = selection.goals[k]
        ax.scatter([goal[0]], [goal[1]], marker="*", s=60 + 90 * strength[k], color=PREDICTION_COLOR,
                   edgecolors="0.2", linewidths=0.5, zorder=Z_GOALS)  # fmt: skip
        if annotate and np.isfinite(selection.probabilities[k]):
            ax.annotate(f"{selection.probabilities[k]:.2f}", goal, xytext=(4, 4), textcoords="offset points",
                        fontsize=7, color="0.15", zorder=Z_GOALS)  # fmt: skip


def draw_ground_truth(ax: Axes, scene: Scene) -> None:
    """The ground-truth future (green) from the last observed position, with a marker at its last valid point."""
    future = np.where(scene.future_valid[:, None], scene.future_m, np.nan)
    if not np.isfinite(future).any():
        return
    path = np.vstack([[0.0, 0.0], future])
    ax.plot(path[:, 0], path[:, 1], color=TRUTH_COLOR, linewidth=1.8, zorder=Z_TRUTH, solid_capstyle="round")
    end = future[np.isfinite(future).all(axis=1)][-1]
    ax.scatter([end[0]], [end[1]], marker="o", s=36, color=TRUTH_COLOR, edgecolors="white", linewidths=0.8,
               zorder=Z_TRUTH + 0.5)  # fmt: skip


def nice_length_m(span_m: float) -> float:
    """A round scale-bar length near a fifth of `span_m` metres."""
    target = span_m / 5.0
    fitting = [n for n in NICE_LENGTHS_M if n <= target]
    return fitting[-1] if fitting else NICE_LENGTHS_M[0]


def draw_scale_bar(ax: Axes, fontsize: float = 8) -> None:
    """A scale bar in metres at the lower left (call after the limits are set)."""
    xmin, xmax = ax.get_xlim()
    length = nice_length_m(xmax - xmin)
    bar = AnchoredSizeBar(ax.transData, length, f"{length:g} m", "lower left", pad=0.3, borderpad=0.4, sep=3,
                          frameon=True, size_vertical=0, color="black", fontproperties={"size": fontsize})  # fmt: skip
    bar.size_bar.get_children()[0].set_linewidth(2.0)
    bar.patch.set(facecolor="white", alpha=0.75, edgecolor="none")
    ax.add_artist(bar)


_MAP_LABELS = {
    int(PolylineKind.LANE_CENTERLINE): "lane centerline",
    int(PolylineKind.LANE_BOUNDARY_LEFT): "lane boundary",
    int(PolylineKind.LANE_BOUNDARY_RIGHT): "lane boundary",
    int(PolylineKind.ROAD_LINE): "road line",
    int(PolylineKind.ROAD_EDGE): "road edge",
    int(PolylineKind.CROSSWALK): "crosswalk",
}


def _map_handles(kinds: np.ndarray) -> list[Line2D]:
    """One legend proxy per map-polyline style present (left and right boundaries share one)."""
    handles: dict[str, Line2D] = {}
    for kind in sorted({int(k) for k in np.unique(kinds)} & set(_MAP_STYLES)):
        style, label = _MAP_STYLES[kind], _MAP_LABELS[kind]
        handles.setdefault(label, Line2D([], [], color=str(style["colors"]), lw=1.2, ls=str(style["linestyles"]),
                                         label=label))  # fmt: skip
    return list(handles.values())


def legend_handles(scenes: Sequence[Scene], with_prediction: bool) -> list[Line2D]:
    """Legend proxies for the layers present in any of `scenes` (at most MAX_LEGEND_ENTRIES), in draw order."""
    handles = _map_handles(np.concatenate([s.map_polyline_kind for s in scenes]))
    if any((~s.agent_is_target).any() for s in scenes):
        handles.append(Line2D([], [], color=AGENT_COLOR, lw=1, marker="o", ms=3, label="other agents"))
    handles.append(Line2D([], [], color=TARGET_COLOR, lw=2, marker="^", ms=5, label="target history"))
    if any(s.candidates is not None for s in scenes):
        handles.append(Line2D([], [], color=CANDIDATE_COLOR, lw=0, marker="o", ms=2, label="goal candidates"))
    if any(s.heatmap is not None for s in scenes):
        handles.append(Line2D([], [], color="#cb181d", lw=0, marker="s", ms=4, label="heatmap"))
    if with_prediction:
        handles.append(Line2D([], [], color=PREDICTION_COLOR, lw=2, marker="*", ms=9, label="prediction"))
    if any(s.future_valid.any() for s in scenes):
        handles.append(Line2D([], [], color=TRUTH_COLOR, lw=2, marker="o", ms=5, label="ground truth"))
    return handles


# ----------------------------------------------------------------------------------------------------------
# View


def _finite(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return pts[np.isfinite(pts).all(axis=1)]


def _focus_points(scene: Scene, selections: Sequence[Selection]) -> np.ndarray:
    """Points the view must show: origin, target history, valid future, predictions, heatmap mass."""
    parts = [np.zeros((1, 2)), _finite(scene.history_m), _finite(scene.future_m[scene.future_valid])]
    for selection in selections:
        parts.append(_finite(selection.goals))
        if selection.trajectories is not None:
            parts.append(_finite(selection.trajectories))
    if scene.heatmap is not None and scene.heatmap.probs.size:
        probs = np.nan_to_num(scene.heatmap.probs, nan=0.0)
        parts.append(_finite(scene.heatmap.goals[probs >= probs.max() * HEATMAP_FIT_FRACTION]))
    return np.concatenate(parts)


def map_window(scene: Scene) -> Box:
    """The map area in the sample's frame: the map vectors' extent inside the bounding box of the rotated
    world-axis-aligned preprocessing window."""
    c, s = abs(np.cos(scene.theta_rad)), abs(np.sin(scene.theta_rad))
    half = scene.window_half_width_m * (c + s)
    pts = _finite(scene.map_vectors[:, :4].reshape(-1, 2)) if len(scene.map_vectors) else np.zeros((0, 2))
    if len(pts) == 0:
        return Box(-half, half, -half, half)
    lo, hi = np.maximum(pts.min(axis=0), -half), np.minimum(pts.max(axis=0), half)
    return Box(float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))


def _fit_interval(center: float, half: float, lo: float, hi: float) -> tuple[float, float]:
    """[center - half, center + half] shifted into [lo, hi], shrunk only when it is wider than that."""
    if hi - lo <= 2 * half:
        return lo, hi
    start = min(max(center - half, lo), hi - 2 * half)
    return start, start + 2 * half


def view_box(scene: Scene, selections: Sequence[Selection] = ()) -> Box:
    """A square view fitting the target history, future, predictions and heatmap with a margin, clipped to
    the map window (it stays square unless the window is narrower); the clip never comes closer than
    MARKER_PAD_M to a fitted point, so predictions that leave the map stay visible."""
    pts = _focus_points(scene, selections)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    center = (lo + hi) / 2
    half = float(max((hi - lo).max() / 2, MIN_VIEW_HALF_M))
    half += max(MIN_MARGIN_M, MARGIN_FRACTION * half)
    clip = map_window(scene)
    if clip.xmax - clip.xmin < 1.0 or clip.ymax - clip.ymin < 1.0:
        return Box(center[0] - half, center[0] + half, center[1] - half, center[1] + half)
    pad = MARKER_PAD_M  # focus points outside the window stay visible, markers whole
    xs = _fit_interval(float(center[0]), half, min(clip.xmin, lo[0] - pad), max(clip.xmax, hi[0] + pad))
    ys = _fit_interval(float(center[1]), half, min(clip.ymin, lo[1] - pad), max(clip.ymax, hi[1] + pad))
    return Box(xs[0], xs[1], ys[0], ys[1])


def set_view(ax: Axes, box: Box) -> None:
    """Limits, equal aspect, no ticks (the scale bar gives metres)."""
    ax.set_xlim(box.xmin, box.xmax)
    ax.set_ylim(box.ymin, box.ymax)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])


# ----------------------------------------------------------------------------------------------------------
# Metrics and the whole panel


def selection_metrics(scene: Scene, selection: Selection, k: int = METRICS_K) -> dict[str, float] | None:
    """minFDE, minADE (NaN for goals only), miss (1.0 / 0.0 at 2 m) for the top k, or None without a future.

    Trajectories are scored with `displacement_metrics`; a goals-only selection is scored on its goals
    against the last valid ground-truth point.
    """
    valid = scene.future_valid & np.isfinite(scene.future_m).all(axis=1)
    if not valid.any():
        return None
    trajectories = selection.trajectories
    if trajectories is not None and trajectories.shape[1] == len(scene.future_m):
        pred, gt, gt_valid, has_ade = trajectories[None], scene.future_m[None], valid[None], True
    else:
        last = np.flatnonzero(valid)[-1]
        pred, gt, gt_valid, has_ade = selection.goals[None, :, None], scene.future_m[None, last : last + 1], None, False
    per = displacement_metrics(pred, selection.probabilities[None], gt, gt_valid, k=k)
    if not per["evaluated"][0]:
        return None
    ade = float(per["minADE"][0]) if has_ade else float("nan")
    return {"minFDE": float(per["minFDE"][0]), "minADE": ade, "miss": float(per["miss"][0])}


def metrics_text(metrics: dict[str, float] | None, k: int = METRICS_K) -> str:
    """One line: 'minFDE 1.23 m · minADE 0.56 m · hit (2 m, K=6)' (empty when there are no metrics)."""
    if metrics is None:
        return ""
    parts = [f"minFDE {metrics['minFDE']:.2f} m"]
    if np.isfinite(metrics["minADE"]):
        parts.append(f"minADE {metrics['minADE']:.2f} m")
    parts.append(f"{'miss' if metrics['miss'] else 'hit'} ({MISS_THRESHOLD_M:g} m, K={k})")
    return " · ".join(parts)


def draw_scene(
    ax: Axes,
    scene: Scene,
    selection: Selection | None = None,
    *,
    box: Box | None = None,
    title: str | None = None,
    annotate: bool = True,
    fontsize: float = 9,
) -> PathCollection | None:
    """One panel: map, candidates, heatmap, agents, ground truth, selection, scale bar and a title.

    The title defaults to the sample id over the selection's metrics. Returns the heatmap artist (or None).
    """
    draw_map(ax, scene)
    draw_candidates(ax, scene.candidates)
    heat = draw_heatmap(ax, scene.heatmap)
    draw_agents(ax, scene)
    draw_ground_truth(ax, scene)
    draw_selection(ax, selection, annotate=annotate)
    set_view(ax, box or view_box(scene, [selection] if selection is not None else []))
    draw_scale_bar(ax, fontsize=fontsize - 1)
    if title is None:
        title = scene.sample_id
        if selection is not None:
            title += "\n" + metrics_text(selection_metrics(scene, selection))
    ax.set_title(title, fontsize=fontsize)
    return heat
