"""`dtnt predict` end to end on a whole work directory: samples per second with 1, 2, ... worker processes.

Usage: python -m bench.throughput.predict_e2e --data WORK_DIR --checkpoint SETPRED_RUN/model.pt [--workers 1 2]
       [--selector setpred] [--batch-size 64] [--repeat 2]
Runs predict.run.predict (shard reading, collate, stage 1, goal selection, completion, world frame,
Parquet writing) over every sample of WORK_DIR, once per worker count (local executor, the machine's cores
shared between the workers: threads_per_worker), after one warm-up run; prints wall-clock samples/s (best of
--repeat), the ratio to one worker, and checks that every run wrote the same table. Wall clock, not CPU time:
the figure is that of several processes. A run that wrote no prediction exits non-zero.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq

from bench.common import measured
from dtnt_pipeline.predict.run import PredictConfig, predict
from dtnt_pipeline.predict.selectors import Selector
from dtnt_pipeline.runner.executor import LocalExecutor
from dtnt_pipeline.runner.options import RunOptions


def timed_predict(data: Path, checkpoint: Path, out: Path, config: PredictConfig, workers: int) -> float:
    """Wall-clock seconds of one predict run with `workers` local processes (1: in this process)."""
    start = time.perf_counter()
    options = RunOptions(executor=LocalExecutor(workers), workers=workers, overwrite=True, progress=False)
    predict(data, checkpoint, out, config, options)  # overwrite: each repeat predicts, none resumes
    return time.perf_counter() - start


def main() -> None:
    """Time each worker count and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--selector", default="setpred")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--repeat", type=int, default=2)
    args = parser.parse_args()
    config = PredictConfig(Selector(args.selector), batch_size=args.batch_size, device="cpu")
    print(f"load average before: {os.getloadavg()}, torch threads in this process: default")
    with tempfile.TemporaryDirectory() as tmp:
        reference = Path(tmp) / "warm-up.parquet"
        timed_predict(args.data, args.checkpoint, reference, config, 1)
        samples = pq.read_metadata(reference).num_rows
        expected = pq.read_table(reference)
        base = None
        for workers in args.workers:
            out = Path(tmp) / f"w{workers}.parquet"
            best = min(timed_predict(args.data, args.checkpoint, out, config, workers) for _ in range(args.repeat))
            assert pq.read_table(out).equals(expected), "predictions differ between worker counts"
            rate = measured(f"predict_e2e, {workers} worker(s)", samples, best)
            base = base or rate
            print(f"workers {workers}: {rate:.0f} samples/s wall ({samples} samples in {best:.1f} s), "
                  f"x{rate / base:.2f} of the first")  # fmt: skip
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
