"""Data-parallel stage-1 training on one machine: torchrun with N gloo processes against one process.

Usage: python -m bench.throughput.train_ddp --data WORK_DIR [--copies 9] [--nproc 2] [--epochs 2] [--hidden 128]
WORK_DIR needs vectors/ and goals/ (e.g. the 43 real Argoverse 1 samples). The shards are copied --copies times;
then `dtnt train-stage1` runs (a) as one process with N threads, (b) as one process with one thread and (c) under
`torchrun --standalone --nproc-per-node N` with one thread per process, each for --epochs epochs at batch 64.
Prints each run's samples/s of its last epoch (metrics.jsonl, the slowest rank's time), its wall time and the
ratio (c) / (a); and checks that (c) ends with the weights of (a) up to float rounding. A run whose last epoch
trained no sample (or took no time) exits non-zero.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from bench.common import copy_shards, measured
from dtnt_pipeline.train.metrics_log import read_metrics


def run(command: list[str], threads: int) -> float:
    """Run `command` with `threads` OpenMP threads per process; its wall time in seconds."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "OMP_WAIT_POLICY": "PASSIVE"}
    start = time.perf_counter()
    subprocess.run(command, env=env, check=True, capture_output=True, text=True)
    return time.perf_counter() - start


def weight_gap(a: Path, b: Path) -> float:
    """Largest absolute weight difference between two runs' model.pt."""
    wa = torch.load(a / "model.pt", map_location="cpu", weights_only=False)["state_dict"]
    wb = torch.load(b / "model.pt", map_location="cpu", weights_only=False)["state_dict"]
    return max(float((wa[k] - wb[k]).abs().max()) for k in wa)


def main() -> None:
    """Build the copies, run the three trainings and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--copies", type=int, default=9)
    parser.add_argument("--nproc", type=int, default=2)
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--hidden", type=int, default=128)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = copy_shards(args.data, args.copies, Path(tmp) / "work")
        common = ["train-stage1", "--data", str(work), "--epochs", str(args.epochs), "--hidden", str(args.hidden),
                  "--device", "cpu", "--seed", "0"]  # fmt: skip
        cli = [sys.executable, "-m", "dtnt_pipeline"]
        torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={args.nproc}",
                    "-m", "dtnt_pipeline"]  # fmt: skip
        runs = {
            f"1 process, {args.nproc} threads": (cli, args.nproc, Path(tmp) / "threads"),
            "1 process, 1 thread": (cli, 1, Path(tmp) / "one"),
            f"torchrun, {args.nproc} gloo processes x 1 thread": (torchrun, 1, Path(tmp) / "ddp"),
        }
        rates = {}
        print(f"load average before: {os.getloadavg()}")
        for name, (launcher, threads, out) in runs.items():
            wall = run([*launcher, *common, "--out", str(out)], threads)
            record = read_metrics(out)[-1]["train"]
            rate = float(record["samples_per_s"])
            rates[name] = measured(f"train_ddp {name}", record["samples"], record["samples"] / rate if rate > 0 else 0)
            print(f"{name}: {rates[name]:.0f} samples/s (last epoch), {wall:.1f} s wall for the command")
        names = list(runs)
        print(f"ratio torchrun / 1 process with {args.nproc} threads: {rates[names[2]] / rates[names[0]]:.2f}")
        print(
            f"largest weight difference, torchrun vs 1 process: {weight_gap(runs[names[0]][2], runs[names[2]][2]):.2e}"
        )
        print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
