"""Stage-1 quality on synthetic data with known truth: the optimiser's 6 goals on the predicted heatmaps vs the
same optimiser on the true future distribution.

Usage: python -m bench.experiments.quality --data VAL_WORK --truth synth_val/truth.parquet [--stage1-run RUN]
       [--time-ms 100]
VAL_WORK needs vectors/, heatmaps/ and pseudo_labels/ (dtnt pseudo-label with the stage-1 model). Prints, per
sample mean: the pseudo-labels' miss rate against the recorded endpoint, their expected MR / minFDE over the
truth draws, and the oracle (the optimiser run on the truth draws themselves) expected MR / minFDE; and the
last validation record of RUN/metrics.jsonl (goal NLL, top-1 FDE, lane-filter recall).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from bench.common import oracle_goal_sets
from dtnt_pipeline.evaluation.evaluate import load_ground_truth, world_to_sample_frames
from dtnt_pipeline.io.arrow import ragged
from dtnt_pipeline.metrics.expected import expected_goal_metrics
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.workdir import WorkDir


def _truth_draws(truth_path: Path, scenario_ids: np.ndarray, origin: np.ndarray, theta: np.ndarray) -> list:
    truth = pq.read_table(truth_path, columns=["scenario_id", "future_endpoints"])
    row = {sid: i for i, sid in enumerate(truth.column("scenario_id").to_pylist())}
    offsets, values = ragged(truth.column("future_endpoints"))
    draws = []
    for b, sid in enumerate(scenario_ids):
        world = values[offsets[row[sid]] : offsets[row[sid] + 1]]
        draws.append(world_to_sample_frames(world[None], origin[b : b + 1], theta[b : b + 1])[0])
    return draws


def main() -> None:
    """Parse arguments, compute and print the figures (and JSON with --json)."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--truth", type=Path, required=True)
    parser.add_argument("--stage1-run", type=Path, default=None)
    parser.add_argument("--time-ms", type=float, default=100.0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    labels = read_table(WorkDir(args.data).pseudo_labels, columns=["sample_id", "goals"])
    gt = load_ground_truth(WorkDir(args.data).vectors)
    index = {sid: i for i, sid in enumerate(gt.sample_ids)}
    rows = np.array([index[s] for s in labels.column("sample_id").to_pylist()])
    _, goals = ragged(labels.column("goals"))
    goal_sets = goals.reshape(len(rows), -1, 2).astype(np.float64)
    draws = _truth_draws(args.truth, gt.scenario_ids[rows], gt.origin_m[rows], gt.theta_rad[rows])
    last = np.array([np.flatnonzero(v)[-1] for v in gt.valid[rows]])
    endpoint = gt.future_m[rows, last]
    miss = np.linalg.norm(goal_sets - endpoint[:, None], axis=2).min(axis=1) > 2.0
    predicted = expected_goal_metrics(goal_sets, draws)
    oracle = expected_goal_metrics(oracle_goal_sets(draws, args.time_ms), draws)
    report = {
        "samples": len(rows),
        "pseudo_label_MR_vs_recorded_endpoint": float(miss.mean()),
        "pseudo_label_expected_MR_vs_truth": float(np.nanmean(predicted["expected_MR"])),
        "pseudo_label_expected_minFDE_vs_truth_m": float(np.nanmean(predicted["expected_minFDE"])),
        "oracle_expected_MR": float(np.nanmean(oracle["expected_MR"])),
        "oracle_expected_minFDE_m": float(np.nanmean(oracle["expected_minFDE"])),
    }
    if args.stage1_run is not None:
        records = [json.loads(x) for x in (args.stage1_run / "metrics.jsonl").read_text().splitlines() if x]
        report["stage1_val"] = records[-1].get("val", {})
        report["stage1_train_samples_per_s"] = records[-1].get("train", {}).get("samples_per_s")
    print(json.dumps(report, indent=2))
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
