"""Figures of `dtnt evaluate --plots DIR`: FDE histograms per selector, MR against the optimiser's budget,
the best and worst samples."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from dtnt_pipeline.dataset.heatmap_stage import HEATMAP_COLUMNS, heatmap_batch, open_heatmap_stage
from dtnt_pipeline.evaluation.evaluate import load_ground_truth
from dtnt_pipeline.io.naming import MANIFEST_FILE
from dtnt_pipeline.predict.nms import nms_select
from dtnt_pipeline.runner.fingerprint import check_fingerprint
from dtnt_pipeline.schemas import predictions as P
from dtnt_pipeline.workdir import HEATMAPS, WorkDir

BUDGETS_MS = (5.0, 20.0, 50.0, 100.0)


def _selector(path: Path) -> str:
    values = pq.read_table(path, columns=[P.SELECTOR]).column(P.SELECTOR).unique().to_pylist()
    return str(values[0]) if len(values) == 1 else path.stem


def mr_against_budget(
    data_dir: Path, *, k: int = 6, budgets_ms: Sequence[float] = BUDGETS_MS, max_samples: int = 200,
    miss_threshold_m: float = 2.0, nms_threshold_m: float = 2.0, seed: int = 0,
) -> dict[str, list[float]]:  # fmt: skip
    """Miss rate of the goal sets chosen on WORK/heatmaps against the true endpoints, per optimiser budget.

    Returns {"optimiser (default)": [MR per budget], "hill-climb": [...], "NMS": [MR]} over the first
    `max_samples` samples with a heatmap and a future (the goals' endpoint error, so no trajectory model is run).
    """
    from dtnt_pipeline.goals.spacing import lattice_spacing_m
    from dtnt_pipeline.optimize.api import optimize_goal_set
    from dtnt_pipeline.optimize.settings import Budget, Objective

    view = open_heatmap_stage(WorkDir(data_dir).heatmaps)
    heat = heatmap_batch(view.read_table(HEATMAP_COLUMNS).slice(0, max_samples), source=view.stage_dir)
    gt = load_ground_truth(WorkDir(data_dir).vectors)
    row_of = {sid: i for i, sid in enumerate(gt.sample_ids)}
    rows, ends = [], []
    for i, sid in enumerate(heat.sample_ids):
        b = row_of[sid]
        valid = np.flatnonzero(gt.valid[b])
        if len(valid) and heat.offsets[i + 1] > heat.offsets[i]:
            rows.append(i)
            ends.append(gt.future_m[b, valid[-1]])
    objective = Objective(k=k, miss_threshold_m=miss_threshold_m, cell_size_m=lattice_spacing_m(data_dir, HEATMAPS))
    curves: dict[str, list[float]] = {"optimiser (default)": [], "hill-climb": []}
    for method, name in (("default", "optimiser (default)"), ("hill-climb", "hill-climb")):
        for budget in budgets_ms:
            misses = []
            for i, end in zip(rows, ends, strict=True):
                goals, probs = heat.heatmap(i)
                result = optimize_goal_set(goals, probs, objective, Budget(time_ms=budget, seed=seed), method=method)
                misses.append(np.linalg.norm(result.goals - end, axis=1).min() > miss_threshold_m)
            curves[name].append(float(np.mean(misses)) if misses else float("nan"))
    nms = []
    for i, end in zip(rows, ends, strict=True):
        cells = slice(heat.offsets[i], heat.offsets[i + 1])  # NMS on the stored float32 values, as before
        goals = heat.flat_goals[cells]
        chosen = nms_select(goals, heat.flat_probs[cells], k=k, threshold_m=nms_threshold_m)
        nms.append(np.linalg.norm(goals[chosen] - end, axis=1).min() > miss_threshold_m)
    curves["NMS"] = [float(np.mean(nms)) if nms else float("nan")]
    return curves


def write_report_plots(data_dir: Path, predictions: Sequence[Path], out_dir: Path) -> list[Path]:
    """fde_histogram.png (one histogram per predictions file, named by its selector), best.png / worst.png of
    the first file, and mr_vs_budget.png when WORK/heatmaps exists. Returns the paths written."""
    from dtnt_pipeline.viz.figures import per_sample_min_fde, plot_best_worst, plot_fde_histogram, plot_mr_vs_budget

    vectors_dir = WorkDir(data_dir).vectors
    for path in predictions[1:]:  # the first is the evaluated file, already checked (and warned about)
        check_fingerprint(Path(path), vectors_dir)
    per_file = [(p, per_sample_min_fde(data_dir, p)) for p in predictions]  # every file checked before drawing
    fde = {_selector(p): np.array(list(values.values())) for p, values in per_file}
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [out_dir / "fde_histogram.png"]
    plot_fde_histogram(fde, written[0])
    written += plot_best_worst(data_dir, predictions[0], out_dir)
    if (WorkDir(data_dir).heatmaps / MANIFEST_FILE).exists():
        plot_mr_vs_budget(list(BUDGETS_MS), mr_against_budget(data_dir), out_dir / "mr_vs_budget.png")
        written.append(out_dir / "mr_vs_budget.png")
    return written
