"""Mixed precision (CPU by default): stage-1 training speed and validation figures, predict speed, goal shifts.

Usage: python -m bench.experiments.precision [--out build/precision] [--scenarios 300] [--val-scenarios 100]
       [--epochs 2] [--hidden 128] [--batch-size 32] [--threads 1] [--precisions fp32 bf16] [--device cpu|cuda]

Synthetic Argoverse 1 data (dtnt synth, seeds 7 and 8: a training and a validation set); stage 1 trained from
the same start (seed 0) in each precision; the validation record of the last epoch; then `predict` (NMS
selector, the fp32 checkpoint) in each precision: ms per sample and the largest goal / trajectory difference
from fp32. Prints one JSON line per precision.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

from bench.common import measured
from bench.throughput.gpu_check import dtnt
from dtnt_pipeline.io.naming import MANIFEST_FILE
from dtnt_pipeline.model.stage1_net import Stage1Config
from dtnt_pipeline.predict.run import PredictConfig, predict
from dtnt_pipeline.predict.selectors import Selector
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.train.configs import Stage1TrainConfig as TrainConfig
from dtnt_pipeline.train.metrics_log import read_metrics
from dtnt_pipeline.train.stage1_trainer import train_stage1
from dtnt_pipeline.workdir import WorkDir


def synthetic(out: Path, scenarios: int, seed: int) -> Path:
    """OUT/work-SEED: vectors + goals of `scenarios` synthetic Argoverse 1 scenarios."""
    synth, work = out / f"synth-{seed}", out / f"work-{seed}"
    if not (WorkDir(work).goals / MANIFEST_FILE).exists():
        dtnt("synth", "--format", "argoverse1", "--scenarios", str(scenarios), "--seed", str(seed), "--out",
             str(synth), "--futures", "8", "--overwrite")  # fmt: skip
        dtnt("preprocess", "--format", "argoverse1", "--input", str(synth / "data"), "--map-dir",
             str(synth / "map_files"), "--data", str(work), "--overwrite")  # fmt: skip
        dtnt("sample-goals", "--data", str(work), "--overwrite")
    return work


def main() -> None:
    """Train and predict in each precision; print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("build/precision"))
    parser.add_argument("--scenarios", type=int, default=300)
    parser.add_argument("--val-scenarios", type=int, default=100)
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--hidden", type=int, default=128)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"])
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    train, val = synthetic(args.out, args.scenarios, 7), synthetic(args.out, args.val_scenarios, 8)
    reference: dict[str, np.ndarray] = {}
    for precision in args.precisions:
        run = args.out / f"stage1-{precision}"
        config = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr_step=1, seed=0,
                             device=args.device, precision=precision)  # fmt: skip
        train_stage1(train, run, config, Stage1Config(hidden=args.hidden), val_dir=val, overwrite=True, progress=False)
        records = read_metrics(run)
        measured(f"precision {precision}: train", records[-1]["train"]["samples"], 1.0)  # it trained some sample
        path = args.out / f"predictions-{precision}.parquet"
        fp32_model = args.out / f"stage1-{args.precisions[0]}" / "model.pt"
        start = time.perf_counter()
        config = PredictConfig(Selector("nms"), args.batch_size, args.device, precision=precision)
        result = predict(val, fp32_model, path, config, RunOptions(progress=False))
        elapsed = time.perf_counter() - start
        table = pq.read_table(path).sort_by("sample_id")
        goals = np.asarray(table.column("goals").to_pylist(), dtype=float)
        paths = np.asarray(table.column("trajectories").to_pylist(), dtype=float)
        reference.setdefault("goals", goals)
        reference.setdefault("paths", paths)
        print(json.dumps({
            "precision": precision, "threads": args.threads, "hidden": args.hidden,
            "train_samples": records[-1]["train"]["samples"], "epochs": args.epochs,
            "train_samples_per_s": [r["train"]["samples_per_s"] for r in records],
            "train_loss": [r["train"]["loss"] for r in records],
            "val": {k: records[-1]["val"][k] for k in ("loss", "goal_nll", "top1_fde_m", "lane_filter_recall")},
            "predict_ms_per_sample": 1000.0 / measured(f"precision {precision}: predict", result.samples, elapsed),
            "predict_goal_max_diff_m": float(np.abs(goals - reference["goals"]).max()),
            "predict_goal_median_diff_m": float(np.median(np.linalg.norm(goals - reference["goals"], axis=-1))),
            "predict_path_max_diff_m": float(np.abs(paths - reference["paths"]).max()),
        }))  # fmt: skip


if __name__ == "__main__":
    main()
