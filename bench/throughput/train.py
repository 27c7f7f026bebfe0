"""Stage-1 throughput: training and inference samples per second on real Argoverse 1 samples (repeated).

Usage: python -m bench.throughput.train --data WORK_DIR [--threads 1 2] [--batch-size 64] [--hidden 128] [--steps 6]
       [--e2e-copies N]
WORK_DIR needs vectors/ and goals/ (dtnt preprocess + dtnt sample-goals). Batches are the real samples
repeated to batch size. Reports, per thread count: collate (Arrow -> tensors), a training step (forward,
backward, Adam) and inference (predict_heatmaps: encoder, lane filtering, goal scoring of the kept goals),
each as samples/s (median of --steps timed repeats after one warm-up), plus the goals per sample scored and
the trainers' finite-value check of one step (train/finite.check_step: the loss and every gradient's norm, one
host sync) in CPU ms per step and as a share of the training step.
A data folder without samples, or a timing of no work, exits non-zero.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from bench.common import copy_shards, measured
from dtnt_pipeline.dataset.pairs import open_dataset, read_pair
from dtnt_pipeline.model.batch import Stage1Batch, collate
from dtnt_pipeline.model.inference import heatmap_tensors, predict_heatmaps
from dtnt_pipeline.model.loss import stage1_loss
from dtnt_pipeline.model.stage1_net import Stage1Config, Stage1Model
from dtnt_pipeline.train.configs import Stage1TrainConfig
from dtnt_pipeline.train.finite import check_step
from dtnt_pipeline.train.stage1_trainer import train_stage1


def _median_rate(what: str, fn: Callable[[], object], samples: int, steps: int) -> tuple[float, float]:
    """(samples/s wall clock, CPU ms per sample), medians of `steps` timed calls after a warm-up; exits non-zero
    when nothing was measured."""
    fn()
    wall, cpu = [], []
    for _ in range(steps):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    per_cpu_s = measured(f"train {what} (CPU)", samples, statistics.median(cpu))
    return measured(f"train {what}", samples, statistics.median(wall)), 1000 / per_cpu_s


def _tables(data: Path) -> tuple[pa.Table, pa.Table]:
    pairs = [read_pair(v, g) for v, g in open_dataset(data).pairs]
    return pa.concat_tables([v for v, _ in pairs]), pa.concat_tables([g for _, g in pairs])


def bench(
    data: Path, threads: int, batch_size: int, hidden: int, steps: int, chunk: int = 256
) -> dict[str, tuple[float, float]]:
    """(samples/s, CPU ms/sample) of collate, training step and inference with `threads` intra-op threads."""
    torch.set_num_threads(threads)
    vectors, goals = _tables(data)
    if vectors.num_rows == 0 or batch_size < 1:
        raise SystemExit(f"bench: train: no samples in {data} (or --batch-size below 1)")
    rows = np.arange(batch_size) % vectors.num_rows
    vb, gb = vectors.take(rows), goals.take(rows)
    config = Stage1Config(hidden=hidden, goal_chunk=chunk)
    batch: Stage1Batch = collate(vb, gb, config.future_steps, config.layout)
    torch.manual_seed(0)
    model = Stage1Model(config)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3, fused=True)

    def train_step() -> None:
        parts = stage1_loss(model(batch), batch)
        optimizer.zero_grad(set_to_none=True)
        parts.total.backward()
        optimizer.step()

    for _ in range(20):  # a little training, so lane scores (and thus lane filtering) are not uniform
        train_step()
    result = {
        "collate": _median_rate(
            "collate", lambda: collate(vb, gb, config.future_steps, config.layout), batch_size, steps
        ),
        "train": _median_rate("step", train_step, batch_size, steps),
    }
    parts = stage1_loss(model(batch), batch)  # gradients in place, as when the trainer checks a step
    optimizer.zero_grad(set_to_none=True)
    parts.total.backward()
    result["finite_check"] = _median_rate(
        "finite check", lambda: check_step(parts.total, model, batch.sample_ids, 0), batch_size, steps
    )
    model.eval()
    result["inference"] = _median_rate("inference", lambda: predict_heatmaps(model, batch), batch_size, steps)
    kept = heatmap_tensors(model, batch).kept
    result["goals"] = (len(batch.goals) / batch_size, float(kept.sum()) / batch_size)
    return result


def end_to_end(data: Path, threads: int, copies: int, batch_size: int, hidden: int) -> float:
    """samples/s of one `train_stage1` epoch (shard reading, join, shuffle, collate, steps) on `copies` copies
    of the data's shards."""
    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        work = copy_shards(data, copies, Path(tmp) / "work")
        config = Stage1TrainConfig(epochs=1, batch_size=batch_size, device="cpu")
        result = train_stage1(work, Path(tmp) / "run", config, Stage1Config(hidden=hidden), progress=False)
        record = result.last_record["train"]
        rate = float(record["samples_per_s"])
        return measured("train_stage1 epoch", int(record["samples"]), record["samples"] / rate if rate > 0 else 0.0)


def main() -> None:
    """Print one line per thread count."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--hidden", type=int, default=128)
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--chunk", type=int, default=256, help="goal_chunk of the model config")
    parser.add_argument("--e2e-copies", type=int, default=0, help="also time a train_stage1 epoch on N copies")
    args = parser.parse_args()
    for threads in args.threads:
        load = os.getloadavg()[0]
        r = bench(args.data, threads, args.batch_size, args.hidden, args.steps, args.chunk)
        parts = [f"{k} {r[k][0]:.0f} samples/s ({r[k][1]:.1f} CPU ms/sample)" for k in ("train", "inference")]
        check_ms = r["finite_check"][1] * args.batch_size
        parts.append(f"finite check {check_ms:.2f} CPU ms/step ({r['finite_check'][1] / r['train'][1]:.1%} of a step)")
        print(
            f"threads {threads}: {', '.join(parts)}, collate {r['collate'][0]:.0f} samples/s; "
            f"{r['goals'][0]:.0f} goals/sample, {r['goals'][1]:.0f} kept by lane filtering after 20 training "
            f"steps; load average {load:.1f} before, {os.getloadavg()[0]:.1f} after"
        )
        if args.e2e_copies:
            rate = end_to_end(args.data, threads, args.e2e_copies, args.batch_size, args.hidden)
            print(f"threads {threads}: train_stage1 epoch end to end {rate:.0f} samples/s")


if __name__ == "__main__":
    main()
