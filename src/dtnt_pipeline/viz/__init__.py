"""Figures (matplotlib, Agg canvas, no pyplot): scenes, heatmaps, goal sets, and report / training charts."""

from dtnt_pipeline.goals.heatmap import Heatmap
from dtnt_pipeline.viz.figures import (
    plot_best_worst,
    plot_comparison,
    plot_fde_histogram,
    plot_grid,
    plot_loss_curves,
    plot_mr_vs_budget,
    plot_scene,
)
from dtnt_pipeline.viz.load import Scene, Selection, load_scene, load_scenes, load_selections

__all__ = [
    "Heatmap",
    "Scene",
    "Selection",
    "load_scene",
    "load_scenes",
    "load_selections",
    "plot_best_worst",
    "plot_comparison",
    "plot_fde_histogram",
    "plot_grid",
    "plot_loss_curves",
    "plot_mr_vs_budget",
    "plot_scene",
]
