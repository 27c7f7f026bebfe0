"""Peak resident memory of the stages on Waymo-shaped input: 1 file of S scenarios against F such files.

Usage: python -m bench.throughput.memory_waymo [--scenarios-per-file 500] [--files 1 8] [--workers 1 2]
       [--shard-rows 1024] [--stages preprocess sample-goals pseudo-label predict] [--keep DIR] [--source FILE]

Makes one synthetic Waymo TFRecord file (`dtnt synth --format waymo --scenarios-per-file S --max-targets 8`;
its scenarios list up to 8 tracks_to_predict) and, for each F, a dataset of F copies of it under distinct
names (the reader does not care that scenario ids repeat; nothing is generated twice). Then, for each F and
each worker count W, it runs in child processes `dtnt preprocess --format waymo`, `dtnt sample-goals`, `dtnt
pseudo-label` (with a 1-epoch, hidden-16 stage-1 model trained once on the 1-file set, `--max-evals 200`) and
`dtnt predict --selector nms` on that output, sampling the process tree with psutil every 0.1 s
(bench/throughput/memory.py `measure`). Per-worker figures: `max process` is the largest single process's
peak RSS (each worker's own footprint); `tree peak` is what the machine holds at once. Flat = the same peaks
for 1 and F files.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.common import REPO
from bench.throughput import memory

CLI = [sys.executable, "-c", "from dtnt_pipeline.cli import main; main()"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE", "PYTHONPATH": str(REPO / "src")}


def run(args: list[str]) -> None:
    """Run a dtnt command (not measured); raise when it fails."""
    done = subprocess.run([*CLI, *args], env=ENV, capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"dtnt {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}")


def make_inputs(root: Path, scenarios: int, counts: list[int], source: Path | None) -> dict[int, Path]:
    """One synthetic file (or `source`), then a folder of F copies of it for every F in `counts`."""
    if source is None:
        raw = root / "raw"
        run(["synth", "--format", "waymo", "--scenarios", str(scenarios), "--scenarios-per-file", str(scenarios),
             "--max-targets", "8", "--futures", "4", "--out", str(raw)])  # fmt: skip
        (source,) = sorted(raw.glob("synthetic.tfrecord-*"))
    folders = {}
    for count in counts:
        folder = root / f"in{count}"
        folder.mkdir(exist_ok=True)  # a kept root is reused: later stages can run in a second invocation
        for i in range(count):
            if not (folder / f"copy{i:02d}.tfrecord-00000-of-00001").exists():
                shutil.copyfile(source, folder / f"copy{i:02d}.tfrecord-00000-of-00001")
        folders[count] = folder
    return folders


def stage_args(stage: str, inputs: Path, work: Path, workers: int, shard_rows: int, model: Path) -> list[str]:
    """The command line of one measured stage."""
    if stage == "preprocess":
        return ["preprocess", "--format", "waymo", "--input", str(inputs), "--data", str(work), "--workers",
                str(workers), "--shard-rows", str(shard_rows)]  # fmt: skip
    if stage == "sample-goals":
        return ["sample-goals", "--data", str(work), "--workers", str(workers)]
    if stage == "pseudo-label":
        return ["pseudo-label", "--data", str(work), "--checkpoint", str(model), "--max-evals", "200", "--device",
                "cpu", "--workers", str(workers)]  # fmt: skip
    if stage == "predict":
        return ["predict", "--data", str(work), "--checkpoint", str(model), "--selector", "nms", "--out",
                str(work / "predictions.parquet"), "--device", "cpu", "--workers", str(workers)]  # fmt: skip
    raise SystemExit(f"unknown stage {stage!r}")


def main() -> None:
    """Parse arguments, measure every (files, workers, stage) and print a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenarios-per-file", type=int, default=500)
    parser.add_argument("--files", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--shard-rows", type=int, default=1024)
    parser.add_argument("--stages", nargs="+", default=["preprocess", "sample-goals", "pseudo-label", "predict"])
    parser.add_argument("--keep", type=Path, default=None, help="Work in this folder and keep it.")
    parser.add_argument("--source", type=Path, default=None, help="An existing synthetic TFRecord file to copy.")
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="dtnt-memory-waymo-"))
    root.mkdir(parents=True, exist_ok=True)
    folders = make_inputs(root, args.scenarios_per_file, args.files, args.source)
    model = root / "stage1" / "model.pt"
    rows = []
    for files in args.files:
        for workers in args.workers:
            work = root / f"work{files}-w{workers}"
            for stage in args.stages:
                if stage == "pseudo-label" and not model.exists():  # one tiny model, trained on the 1-file set
                    run(["train-stage1", "--data", str(work), "--out", str(model.parent), "--epochs", "1",
                         "--hidden", "16", "--batch-size", "16", "--device", "cpu"])  # fmt: skip
                fig = memory.measure([*CLI, *stage_args(stage, folders[files], work, workers, args.shard_rows,
                                                        model)], ENV)  # fmt: skip
                memory.check_output(stage, work)
                rows.append(f"| {stage} | {files} | {files * args.scenarios_per_file} | {workers} | "
                            f"{fig.tree_peak_b / memory.MIB:.0f} | {fig.max_process_b / memory.MIB:.0f} | "
                            f"{fig.elapsed_s:.0f} |")  # fmt: skip
                print(rows[-1], flush=True)
    print("| stage | files | scenarios | workers | tree peak MiB | max process MiB | wall s |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    if args.keep is None:
        shutil.rmtree(root)


if __name__ == "__main__":
    main()
