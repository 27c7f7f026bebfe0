"""Online prediction at batch 1 on one core: CPU time per sample at p50 / p90 / max, end-to-end wall beside it.

Usage: python -m bench.throughput.predict_online [--real-samples ../shared/real_samples] [--repeat 3]
       [--train-epochs 4] [--hidden 128] [--limit N]

Preprocesses the real Argoverse 1 samples (and their dense goals) into a temporary directory, trains a stage 1
(hidden 128, paper size) for --train-epochs on them, so that lane filtering keeps few lanes as a trained model's
does (0: untrained, the worst case: most lanes kept), and builds the paper-size goal set predictor (12 heads,
K = 6, at most 512 encoded goals; its speed does not depend on its weights). Then, with one torch thread, each
sample alone (batch 1), --repeat times: collate, stage 1 (encoder, lane filter, heatmap), the default goal
selection (`Selector("setpred")`: the set predictor with the paper's confidence head choice, and the goal
probabilities), completion of the 6 trajectories and the world transform. Per sample: CPU time of the whole path
(time.process_time: one core's time, whatever else runs on a shared machine) and its wall time (time.perf_counter,
the end-to-end latency a caller sees, which includes waiting for the CPU on a loaded machine). Prints the
percentiles, the steps' medians and whether p90 CPU is under the 15 ms target (docs/benchmarks.md, predict).
No samples, or a timing of no work, exits non-zero.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import torch

from bench.common import measured
from bench.throughput.predict import build_work, default_real_samples, load_rows, predictor_for, run_once
from dtnt_pipeline.model.setpred_checkpoint import stage1_from_payload
from dtnt_pipeline.model.stage1_net import Stage1Config, Stage1Model
from dtnt_pipeline.predict.run import Predictor
from dtnt_pipeline.predict.selectors import Selector
from dtnt_pipeline.train.configs import Stage1TrainConfig
from dtnt_pipeline.train.stage1_trainer import train_stage1

TARGET_P90_MS = 15.0
STEPS = ("collate", "stage1", "select", "complete", "world")


def per_sample(
    predictor: Predictor, rows: tuple[pa.Table, pa.Table], frames: dict[str, Any], selector: Selector, repeat: int
) -> list[dict[str, float]]:
    """Seconds per sample at batch 1 (every sample, `repeat` times): each step's CPU time, and the whole path's
    CPU (`cpu`) and wall (`wall`) time."""
    vectors, goals = rows
    runs = []
    for _ in range(repeat):
        for i in range(vectors.num_rows):
            wall, cpu = time.perf_counter(), time.process_time()
            steps = run_once(predictor, (vectors.slice(i, 1), goals.slice(i, 1)), frames, selector)
            steps["cpu"], steps["wall"] = time.process_time() - cpu, time.perf_counter() - wall
            runs.append(steps)
    return runs


def summary(runs: list[dict[str, float]]) -> dict[str, float]:
    """Milliseconds: p50 / p90 / max of the whole path's CPU and wall time, and each step's median CPU time."""
    out = {}
    for key in ("cpu", "wall"):
        values = 1000.0 * np.array([r[key] for r in runs])
        out |= {f"{key}_p50": float(np.percentile(values, 50)), f"{key}_p90": float(np.percentile(values, 90)),
                f"{key}_max": float(values.max())}  # fmt: skip
    return out | {step: 1000.0 * float(np.median([r[step] for r in runs])) for step in STEPS}


def stage1_model(work: Path, tmp: Path, epochs: int, hidden: int) -> Stage1Model:
    """A stage 1 of width `hidden`: untrained (epochs 0), else trained `epochs` on the work directory's samples."""
    torch.manual_seed(0)
    if epochs == 0:
        return Stage1Model(Stage1Config(hidden=hidden))
    config = Stage1TrainConfig(epochs=epochs, batch_size=8, lr_step=3, device="cpu")
    train_stage1(work, tmp / "stage1", config, Stage1Config(hidden=hidden), progress=False)
    return stage1_from_payload(torch.load(tmp / "stage1" / "model.pt", weights_only=True))


def main() -> None:
    """Build the data and models, time every sample at batch 1, print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--real-samples", type=Path, default=default_real_samples())
    parser.add_argument("--repeat", type=int, default=3, help="passes over the samples")
    parser.add_argument("--train-epochs", type=int, default=4, help="stage-1 training epochs (0: untrained)")
    parser.add_argument("--hidden", type=int, default=128, help="stage-1 width (128: the paper's)")
    parser.add_argument("--limit", type=int, default=0, help="time only the first N samples (0: all)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp) / "work"
        build_work(args.real_samples, work)
        vectors, goals, frames = load_rows(work)
        if args.limit > 0:
            vectors, goals = vectors.slice(0, args.limit), goals.slice(0, args.limit)
        if vectors.num_rows == 0 or args.repeat < 1:
            raise SystemExit(f"bench: predict_online: no sample from {args.real_samples} (or --repeat < 1)")
        stage1 = stage1_model(work, Path(tmp), args.train_epochs, args.hidden)
        predictor, selector = predictor_for(stage1), Selector("setpred")
        per_sample(predictor, (vectors.slice(0, 1), goals.slice(0, 1)), frames, selector, 1)  # warm-up
        runs = per_sample(predictor, (vectors, goals), frames, selector, args.repeat)
    measured("predict_online, batch 1 (CPU)", len(runs), sum(r["cpu"] for r in runs))
    measured("predict_online, batch 1 (wall)", len(runs), sum(r["wall"] for r in runs))
    s = summary(runs)
    print(f"torch {torch.__version__}, 1 thread; {vectors.num_rows} samples x {args.repeat}; stage 1 hidden "
          f"{args.hidden}, {args.train_epochs} training epochs; load average {load:.1f} before, "
          f"{os.getloadavg()[0]:.1f} after")  # fmt: skip
    print(f"{selector.label}, batch 1, ms per sample: CPU p50 {s['cpu_p50']:.2f}, p90 {s['cpu_p90']:.2f}, max "
          f"{s['cpu_max']:.2f}; end to end (wall) p50 {s['wall_p50']:.2f}, p90 {s['wall_p90']:.2f}, max "
          f"{s['wall_max']:.2f}")  # fmt: skip
    print("steps, median CPU ms: " + ", ".join(f"{step} {s[step]:.2f}" for step in STEPS))
    verdict = "met" if s["cpu_p90"] < TARGET_P90_MS else "NOT met"
    print(f"target p90 CPU < {TARGET_P90_MS:g} ms: {verdict}")


if __name__ == "__main__":
    main()
