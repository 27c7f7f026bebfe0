"""Composite figures: one scene, selectors side by side, random grids, and the report / training plots.

Figures are `matplotlib.figure.Figure` objects on an Agg canvas (no pyplot, no global state). Every
``plot_*`` function returns the Figure and, given ``out``, writes it there atomically (format from the
suffix; PNG sizes are exactly figsize * DPI pixels: no tight bounding box).
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PathCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.evaluate import load_ground_truth, world_to_sample_frames
from dtnt_pipeline.io.atomic import write_bytes_atomic
from dtnt_pipeline.metrics.displacement import MISS_THRESHOLD_M, displacement_metrics
from dtnt_pipeline.predict.check_predictions import read_predictions_table
from dtnt_pipeline.runner.fingerprint import check_fingerprint
from dtnt_pipeline.schemas import predictions as P
from dtnt_pipeline.viz.load import Scene, Selection, load_scenes, load_selections
from dtnt_pipeline.viz.scene import (
    MAX_LEGEND_ENTRIES,
    METRICS_K,
    draw_scene,
    legend_handles,
    metrics_text,
    selection_metrics,
    view_box,
)
from dtnt_pipeline.workdir import WorkDir

DPI = 100
SCENE_SIZE_IN = (8.5, 6.5)
PANEL_SIZE_IN = (5.0, 5.6)  # one --compare panel (title of two lines included)
LEGEND_ENTRY_IN = 1.55  # width of one legend entry under a figure
LEGEND_ROW_IN = 0.24
GRID_CELL_IN = 4.0
CHART_SIZE_IN = (7.0, 4.5)
LOSS_PANEL_IN = (4.2, 3.0)
LOSS_COLUMNS = 3


# ----------------------------------------------------------------------------------------------------------
# Figure plumbing


def new_figure(size_in: tuple[float, float]) -> Figure:
    """A Figure of `size_in` inches at DPI on an Agg canvas, with constrained layout."""
    fig = Figure(figsize=size_in, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_formats() -> tuple[str, ...]:
    """The file suffixes (no dot) a figure can be written as: matplotlib's Agg formats, less pgf (needs LaTeX)."""
    return tuple(sorted(set(FigureCanvasAgg.get_supported_filetypes()) - {"pgf"}))


def figure_format(out: Path) -> str:
    """The format of figure file `out` from its suffix (PNG when there is none); StageError for a suffix
    matplotlib cannot write, before any figure is drawn."""
    fmt = Path(out).suffix.lstrip(".").lower() or "png"
    if fmt not in figure_formats():
        raise StageError(
            f"cannot write figure {out}: '.{fmt}' is not a figure format; name the file with one of "
            f"{', '.join('.' + f for f in figure_formats())} (e.g. {Path(out).with_suffix('.png').name})"
        )
    return fmt


def save_figure(fig: Figure, out: Path) -> Path:
    """Write `fig` to `out` atomically (format from the suffix, PNG when there is none); returns the path."""
    out = Path(out)
    fmt = figure_format(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    fig.draw_without_rendering()  # a first layout pass: constrained layout settles titles on the second
    fig.savefig(buffer, format=fmt, dpi=DPI)
    write_bytes_atomic(out, buffer.getvalue())
    return out


def _finish(fig: Figure, out: Path | None) -> Figure:
    if out is not None:
        save_figure(fig, out)
    return fig


def grid_shape(n: int) -> tuple[int, int]:
    """(rows, columns) of a near-square grid for n panels: ceil(sqrt(n)) columns."""
    cols = max(1, math.ceil(math.sqrt(n)))
    return max(1, math.ceil(n / cols)), cols


def legend_height_in(width_in: float) -> float:
    """Height (inches) reserved under a figure `width_in` wide for a legend of up to MAX_LEGEND_ENTRIES."""
    columns = max(1, min(MAX_LEGEND_ENTRIES, int(width_in // LEGEND_ENTRY_IN)))
    return LEGEND_ROW_IN * math.ceil(MAX_LEGEND_ENTRIES / columns) + 0.1


def _bottom_legend(fig: Figure, handles: list[Line2D], width_in: float) -> None:
    columns = max(1, min(len(handles), int(width_in // LEGEND_ENTRY_IN)))
    fig.legend(handles=handles, loc="outside lower center", ncol=columns, fontsize=9, frameon=False)


def _heatmap_colorbar(fig: Figure, heat: PathCollection | None, axes: Axes | list[Axes]) -> None:
    if heat is not None:
        fig.colorbar(heat, ax=axes, shrink=0.6, label="heatmap probability (log)")


# ----------------------------------------------------------------------------------------------------------
# Scenes


def plot_scene(scene: Scene, selection: Selection | None = None, out: Path | None = None) -> Figure:
    """One sample: map, agents, candidates, heatmap, selection, ground truth, legend and colorbar.

    Size SCENE_SIZE_IN at DPI. The title holds the sample id and the selection's minFDE / minADE / hit (K=6).
    """
    fig = new_figure(SCENE_SIZE_IN)
    ax = fig.add_subplot()
    heat = draw_scene(ax, scene, selection, fontsize=10)
    fig.legend(
        handles=legend_handles([scene], selection is not None), loc="outside right upper", fontsize=9, frameon=False
    )
    _heatmap_colorbar(fig, heat, ax)
    return _finish(fig, out)


def comparison_size_in(num_panels: int) -> tuple[float, float]:
    """Figure size (inches) of `plot_comparison` with `num_panels` panels."""
    width = PANEL_SIZE_IN[0] * max(num_panels, 1)
    return width, PANEL_SIZE_IN[1] + legend_height_in(width)


def plot_comparison(scene: Scene, selections: Mapping[str, Selection], out: Path | None = None) -> Figure:
    """The same sample once per goal selector, side by side, one view box for all (the paper's NMS figure).

    selections: {panel name: Selection} in panel order, normalised frame. Each panel title holds the name and
    its metrics (K=6); the figure title holds the sample id. Size `comparison_size_in(len(selections))`.
    """
    if not selections:
        raise ValueError("plot_comparison needs at least one selection")
    fig = new_figure(comparison_size_in(len(selections)))
    axes = fig.subplots(1, len(selections), squeeze=False)[0]
    box = view_box(scene, list(selections.values()))
    for ax, (name, selection) in zip(axes, selections.items(), strict=True):
        text = metrics_text(selection_metrics(scene, selection))
        draw_scene(ax, scene, selection, box=box, title=f"{name}\n{text}" if text else name, fontsize=10)
    fig.suptitle(scene.sample_id, fontsize=11)
    _bottom_legend(fig, legend_handles([scene], True), fig.get_figwidth())
    return _finish(fig, out)


def grid_size_in(num_panels: int) -> tuple[float, float]:
    """Figure size (inches) of `plot_grid` with `num_panels` panels."""
    rows, cols = grid_shape(num_panels)
    width = GRID_CELL_IN * cols
    return width, GRID_CELL_IN * rows + legend_height_in(width)


def _short_title(scene: Scene, selection: Selection | None, prefix: str = "") -> str:
    """'dataset/scenario' over 'track' (AV1 track ids are long), plus the metrics line."""
    head, _, track = scene.sample_id.rpartition("/")
    lines = [prefix + (head or track), track if head else ""]
    if selection is not None:
        lines.append(metrics_text(selection_metrics(scene, selection)))
    return "\n".join(line for line in lines if line)


def plot_grid(
    scenes: Sequence[Scene],
    selections: Sequence[Selection | None] | None = None,
    out: Path | None = None,
    prefixes: Sequence[str] | None = None,
) -> Figure:
    """Many samples in a near-square grid (ceil(sqrt(N)) columns), each with its optional selection.

    prefixes: optional text put before each panel's title (e.g. a rank). Size `grid_size_in(len(scenes))`.
    """
    if not scenes:
        raise ValueError("plot_grid needs at least one scene")
    chosen = list(selections) if selections is not None else [None] * len(scenes)
    fig = new_figure(grid_size_in(len(scenes)))
    rows, cols = grid_shape(len(scenes))
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for i, ax in enumerate(axes):
        if i >= len(scenes):
            ax.set_axis_off()
            continue
        title = _short_title(scenes[i], chosen[i], prefixes[i] if prefixes else "")
        draw_scene(ax, scenes[i], chosen[i], title=title, annotate=False, fontsize=8)
    _bottom_legend(fig, legend_handles(scenes, any(s is not None for s in chosen)), fig.get_figwidth())
    return _finish(fig, out)


# ----------------------------------------------------------------------------------------------------------
# Report and training charts


def plot_fde_histogram(
    fde_by_selector: Mapping[str, np.ndarray], out: Path | None = None, miss_threshold_m: float = MISS_THRESHOLD_M
) -> Figure:
    """Histograms (shared bins) of per-sample minFDE (metres) per selector, with the miss threshold marked.

    NaN values (samples not evaluated) are left out; legend entries give n, mean minFDE and MR.
    Size CHART_SIZE_IN.
    """
    values = {name: np.asarray(v, dtype=np.float64) for name, v in fde_by_selector.items()}
    values = {name: v[np.isfinite(v)] for name, v in values.items()}
    pooled = np.concatenate([*values.values(), [0.0, 2 * miss_threshold_m]])
    bins = np.histogram_bin_edges(pooled, bins=40, range=(0.0, float(pooled.max())))
    fig = new_figure(CHART_SIZE_IN)
    ax = fig.add_subplot()
    for name, v in values.items():
        label = (
            f"{name} (n={len(v)}, mean {v.mean():.2f} m, MR {np.mean(v > miss_threshold_m):.1%})" if v.size else name
        )
        ax.hist(v, bins=list(bins), histtype="step", linewidth=1.6, label=label)
    threshold = f"miss threshold {miss_threshold_m:g} m"
    ax.axvline(miss_threshold_m, color="0.3", linestyle="--", linewidth=1, label=threshold)
    ax.set_xlabel("minFDE (m)")
    ax.set_ylabel("samples")
    ax.set_title(f"minFDE per sample (K={METRICS_K})")
    ax.legend(fontsize=8)
    return _finish(fig, out)


def plot_mr_vs_budget(
    budgets_ms: Sequence[float], mr_by_method: Mapping[str, Sequence[float]], out: Path | None = None
) -> Figure:
    """Miss rate (fractions in [0, 1], shown in %) against the optimisation time budget per sample (ms, log x).

    Each method gives one MR per budget; a method with a single value (e.g. NMS, no budget) is drawn as a
    dashed horizontal line. The paper's Table 7 as a curve. Size CHART_SIZE_IN.
    """
    budgets = np.asarray(budgets_ms, dtype=np.float64)
    fig = new_figure(CHART_SIZE_IN)
    ax = fig.add_subplot()
    for name, rates in mr_by_method.items():
        mr = 100 * np.asarray(rates, dtype=np.float64)
        if len(mr) == 1:
            flat = np.full(len(budgets), mr[0])
            ax.plot(budgets, flat, linestyle="--", linewidth=1.2, color="0.4", label=f"{name} ({mr[0]:.1f}%)")
        elif len(mr) == len(budgets):
            ax.plot(budgets, mr, marker="o", linewidth=1.6, label=name)
        else:
            raise ValueError(f"{name}: {len(mr)} miss rates for {len(budgets)} budgets")
    ax.set_xscale("log")
    ax.set_xticks(budgets, [f"{b:g}" for b in budgets])
    ax.minorticks_off()
    ax.set_xlabel("optimisation time per sample (ms)")
    ax.set_ylabel("miss rate (%)")
    ax.set_title("Miss rate vs optimisation budget")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _finish(fig, out)


def read_metrics_jsonl(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(epochs (R,), {field: (R,) float64, NaN where a line lacks it}) from a metrics.jsonl.

    Lines are JSON objects with "epoch"; every other numeric (non-bool) field is kept, nested sections flattened
    ("train" fields keep their names, "val" fields get a "val_" prefix; sample counts are left out). Blank lines
    and lines without an epoch are skipped; a line that is not a JSON object raises StageError.
    """
    records = []
    for number, line in enumerate(Path(path).read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as exc:
            raise StageError(f"{path}:{number}: not JSON ({exc.msg})") from exc
        if not isinstance(record, dict):
            raise StageError(f"{path}:{number}: expected a JSON object")
        if _is_number(record.get("epoch")):
            records.append(_flatten(record))
    fields = sorted({k for r in records for k, v in r.items() if k != "epoch" and _is_number(v)})
    epochs = np.array([float(r["epoch"]) for r in records])
    columns = {f: np.array([float(r[f]) if _is_number(r.get(f)) else np.nan for r in records]) for f in fields}
    return epochs, columns


SKIPPED_FIELDS = ("samples",)  # counts, not curves


def _flatten(record: dict[str, Any]) -> dict[str, Any]:
    """Nested sections become prefixed fields: {"train": {"loss": x}} -> "loss", {"val": {...}} -> "val_loss"."""
    flat: dict[str, Any] = {}
    for key, value in record.items():
        if isinstance(value, dict):
            prefix = "" if key == "train" else f"{key}_"
            flat.update({f"{prefix}{k}": v for k, v in value.items() if k not in SKIPPED_FIELDS})
        elif key not in SKIPPED_FIELDS:
            flat[key] = value
    return flat


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def loss_panels(fields: Sequence[str]) -> dict[str, list[str]]:
    """Fields grouped per panel: 'loss' with 'val_loss', 'goal_loss' with 'val_goal_loss', ... (sorted)."""
    panels: dict[str, list[str]] = {}
    for field in sorted(fields):
        panels.setdefault(field.removeprefix("val_"), []).append(field)
    return {base: sorted(group, key=lambda f: f.startswith("val_")) for base, group in sorted(panels.items())}


def loss_curves_size_in(num_panels: int) -> tuple[float, float]:
    """Figure size (inches) of `plot_loss_curves` with `num_panels` panels."""
    cols = min(max(num_panels, 1), LOSS_COLUMNS)
    rows = max(1, math.ceil(num_panels / LOSS_COLUMNS))
    return LOSS_PANEL_IN[0] * cols, LOSS_PANEL_IN[1] * rows


def _draw_loss_panel(ax: Axes, epochs: np.ndarray, columns: dict[str, np.ndarray], base: str, group: list[str]) -> None:
    for field in group:
        y = columns[field]
        ok = np.isfinite(y)
        style = "--" if field.startswith("val_") else "-"
        ax.plot(epochs[ok], y[ok], style, marker="o", markersize=3, linewidth=1.5, label=field)
    finite = np.concatenate([columns[f][np.isfinite(columns[f])] for f in group])
    if finite.size and finite.min() > 0 and finite.max() / finite.min() > 20:
        ax.set_yscale("log")
    ax.set_title(base, fontsize=10)
    ax.set_xlabel("epoch")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def plot_loss_curves(metrics_jsonl_path: Path, out: Path | None = None) -> Figure:
    """Every numeric field of a metrics.jsonl against epoch, one panel per field with its val_ twin.

    Training fields are solid, ``val_*`` dashed; a panel goes log-scale when its values span over 20x.
    Size `loss_curves_size_in(len(loss_panels(fields)))`. StageError when no line has a numeric field.
    """
    epochs, columns = read_metrics_jsonl(metrics_jsonl_path)
    panels = loss_panels(list(columns))
    if not panels:
        raise StageError(f"{metrics_jsonl_path} has no epoch with a numeric field to plot")
    fig = new_figure(loss_curves_size_in(len(panels)))
    cols = min(len(panels), LOSS_COLUMNS)
    axes = fig.subplots(math.ceil(len(panels) / cols), cols, squeeze=False).ravel()
    for ax, (base, group) in zip(axes, panels.items(), strict=False):
        _draw_loss_panel(ax, epochs, columns, base, group)
    for ax in axes[len(panels) :]:
        ax.set_axis_off()
    fig.suptitle(str(Path(metrics_jsonl_path).name), fontsize=10)
    return _finish(fig, out)


# ----------------------------------------------------------------------------------------------------------
# Best and worst samples


def per_sample_min_fde(data_dir: Path, predictions: Path) -> dict[str, float]:
    """{sample_id: minFDE (K=6, metres)} of every prediction with a future (NaN ones left out)."""
    vectors_dir = WorkDir(data_dir).vectors
    gt = load_ground_truth(vectors_dir)
    check_fingerprint(Path(predictions), vectors_dir, warn=lambda _: None)
    table = read_predictions_table(Path(predictions), [P.SAMPLE_ID, P.TRAJECTORIES, P.PROBABILITIES])
    index = {sid: i for i, sid in enumerate(gt.sample_ids)}
    ids = [s for s in table.column(P.SAMPLE_ID).to_pylist() if s in index]
    if table.num_rows and not ids:
        raise StageError(
            f"predictions file {predictions}: none of its {table.num_rows} samples is in {vectors_dir} (predictions "
            "of another dataset?): give predictions made from this work directory"
        )
    keep = [i for i, s in enumerate(table.column(P.SAMPLE_ID).to_pylist()) if s in index]
    table = table.take(pa.array(keep, type=pa.int64()))
    rows = np.array([index[s] for s in ids], dtype=np.int64)
    pred = world_to_sample_frames(
        P.padded_trajectories(table.column(P.TRAJECTORIES)), gt.origin_m[rows], gt.theta_rad[rows]
    )
    probs = P.padded_vectors(table.column(P.PROBABILITIES))
    per = displacement_metrics(pred, probs, gt.future_m[rows], gt.valid[rows], k=METRICS_K)
    return {s: float(f) for s, f in zip(ids, per["minFDE"], strict=True) if np.isfinite(f)}


def plot_best_worst(data_dir: Path, predictions: Path, out_dir: Path, n: int = 4) -> list[Path]:
    """The n best and n worst samples by minFDE (K=6) as two grids: OUT_DIR/best.png and OUT_DIR/worst.png.

    Each panel's title gives its rank and metrics. Returns the paths written ([] when no sample has a future).
    """
    fde = per_sample_min_fde(Path(data_dir), Path(predictions))
    ranked = sorted(fde, key=lambda s: (fde[s], s))
    if not ranked:
        return []
    groups = {"best": ranked[:n], "worst": ranked[::-1][:n]}
    paths = []
    for name, ids in groups.items():
        scenes = load_scenes(Path(data_dir), ids)
        chosen = [next(iter(s.values()), None) for s in load_selections([Path(predictions)], scenes)]
        prefixes = [f"{name} {i + 1}: " for i in range(len(ids))]
        paths.append(save_figure(plot_grid(scenes, chosen, prefixes=prefixes), Path(out_dir) / f"{name}.png"))
    return paths
