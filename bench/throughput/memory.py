"""Peak resident memory of the stages as the dataset grows (target: flat, under 1.5 GB for preprocess).

Usage: python -m bench.throughput.memory [--sizes 2000 20000] [--workers 2] [--real-samples ../shared/real_samples]
       [--stages preprocess sample-goals train-stage1] [--train-hidden 128]

Builds a dataset of N Argoverse 1 scenarios in a temp directory (symlinks to the 43 real sample CSVs under
distinct names, so nothing is copied), then runs in a child process each of `dtnt preprocess`, `dtnt
sample-goals` (--workers W) and one epoch of `dtnt train-stage1` (batch 64, one thread) on it, sampling the
whole process tree (the command and its joblib workers) with psutil every 0.1 s. Three figures per run:
  tree peak   the largest sum of RSS over the tree at one instant (what the machine must hold);
  sum of HWM  the sum of each process's own peak RSS (VmHWM): an upper bound on the tree peak;
  max process the largest single process's peak RSS (what resource.getrusage's ru_maxrss reports).
A stage that fails, or writes no rows (no model for train-stage1), exits non-zero.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import psutil
import pyarrow.parquet as pq

from bench.common import REPO
from dtnt_pipeline.runner.manifest import read_manifest
from dtnt_pipeline.workdir import WorkDir

MIB = 1024 * 1024


@dataclass
class Figures:
    """What one run measured."""

    tree_peak_b: int = 0
    hwm_by_pid: dict[int, int] | None = None
    elapsed_s: float = 0.0

    @property
    def hwm_sum_b(self) -> int:
        """Sum of every process's own peak RSS."""
        return sum((self.hwm_by_pid or {}).values())

    @property
    def max_process_b(self) -> int:
        """Largest single-process peak RSS."""
        return max((self.hwm_by_pid or {0: 0}).values())


def _high_water_mark_b(proc: psutil.Process) -> int:
    """VmHWM (peak RSS) of a live process, from /proc (Linux); its current RSS elsewhere."""
    try:
        for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return int(proc.memory_info().rss)


def _sample(root: psutil.Process, figures: Figures) -> None:
    """Add one sample of the tree under `root` to `figures`."""
    assert figures.hwm_by_pid is not None
    total = 0
    for proc in [root, *root.children(recursive=True)]:
        try:
            total += proc.memory_info().rss
            figures.hwm_by_pid[proc.pid] = max(figures.hwm_by_pid.get(proc.pid, 0), _high_water_mark_b(proc))
        except psutil.Error:
            continue  # exited between listing and reading
    figures.tree_peak_b = max(figures.tree_peak_b, total)


def measure(command: list[str], env: dict[str, str]) -> Figures:
    """Run `command`, sampling its process tree until it exits; raise when it fails."""
    figures = Figures(hwm_by_pid={})
    start = time.perf_counter()
    child = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    root = psutil.Process(child.pid)
    while child.poll() is None:
        _sample(root, figures)
        time.sleep(0.1)
    figures.elapsed_s = time.perf_counter() - start
    output = child.stdout.read() if child.stdout else ""
    if child.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({child.returncode}):\n{output}")
    print(output.strip().splitlines()[-1] if output.strip() else "")
    return figures


def make_dataset(real_av1: Path, size: int, dest: Path) -> None:
    """`size` scenario CSVs in `dest`: symlinks to the real samples, cycled, under distinct names."""
    sources = sorted(real_av1.rglob("*.csv"))
    if not sources:
        raise SystemExit(f"no Argoverse 1 CSV under {real_av1}: pass --real-samples")
    dest.mkdir(parents=True)
    for i in range(size):
        source = sources[i % len(sources)]
        (dest / f"{i:06d}_{source.stem}.csv").symlink_to(source)


def stage_command(stage: str, real_av1: Path, inputs: Path, work: Path, workers: int, hidden: int) -> list[str]:
    """The command line of one stage over the dataset in `inputs` / `work`, run with this interpreter."""
    cli = [sys.executable, "-c", "from dtnt_pipeline.cli import main; main()"]
    if stage == "preprocess":
        return [*cli, "preprocess", "--format", "argoverse1", "--input", str(inputs), "--map-dir",
                str(real_av1 / "map_files"), "--data", str(work), "--workers", str(workers)]  # fmt: skip
    if stage == "sample-goals":
        return [*cli, "sample-goals", "--data", str(work), "--workers", str(workers)]
    if stage == "train-stage1":
        return [*cli, "train-stage1", "--data", str(work), "--out", str(work / "run"), "--epochs", "1",
                "--hidden", str(hidden), "--device", "cpu"]  # fmt: skip
    raise SystemExit(f"unknown stage {stage!r}")


def check_output(stage: str, work: Path) -> None:
    """Exit non-zero unless `stage` wrote work under WORK: rows in its stage folder (predictions.parquet for
    predict), or a model (WORK/run/model.pt) for train-stage1."""
    folders = {"preprocess": WorkDir(work).vectors, "sample-goals": WorkDir(work).goals,
               "pseudo-label": WorkDir(work).pseudo_labels}  # fmt: skip
    if stage == "train-stage1":
        done = (work / "run" / "model.pt").is_file()
    elif stage == "predict":
        done = (work / "predictions.parquet").is_file() and pq.read_metadata(work / "predictions.parquet").num_rows > 0
    else:
        manifest = read_manifest(folders[stage])
        done = manifest is not None and manifest["counts"]["rows"] > 0
    if not done:
        raise SystemExit(f"bench: memory: {stage} wrote no rows under {work}: nothing was measured")


def bench_stages(real_av1: Path, size: int, workers: int, stages: list[str], hidden: int) -> dict[str, Figures]:
    """Measure each stage in turn over `size` scenarios (each stage reads the previous one's output)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE",
           "PYTHONPATH": str(REPO / "src")}  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="dtnt-memory-") as tmp:
        make_dataset(real_av1, size, Path(tmp) / "in")
        work = Path(tmp) / "work"
        figures = {}
        for stage in stages:
            figures[stage] = measure(stage_command(stage, real_av1, Path(tmp) / "in", work, workers, hidden), env)
            check_output(stage, work)
        return figures


def main() -> None:
    """Parse arguments, run every size and print a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    here = Path(__file__).resolve()
    found = [p / "shared" / "real_samples" for p in here.parents if (p / "shared" / "real_samples").is_dir()]
    default_real = found[0] if found else Path("shared/real_samples")
    parser.add_argument("--real-samples", type=Path, default=default_real)
    parser.add_argument("--sizes", type=int, nargs="+", default=[2000, 20000])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--stages", nargs="+", default=["preprocess", "sample-goals", "train-stage1"])
    parser.add_argument("--train-hidden", type=int, default=128)
    args = parser.parse_args()
    if min(args.sizes) < 1:
        raise SystemExit("bench: memory: --sizes must be at least 1")
    rows = []
    for size in args.sizes:
        figures = bench_stages(args.real_samples / "argoverse1", size, args.workers, args.stages, args.train_hidden)
        for stage, fig in figures.items():
            workers = 1 if stage == "train-stage1" else args.workers
            rows.append(
                f"| {stage} | {size} | {workers} | {fig.tree_peak_b / MIB:.0f} | {fig.hwm_sum_b / MIB:.0f} | "
                f"{fig.max_process_b / MIB:.0f} | {fig.elapsed_s:.0f} | {size / fig.elapsed_s:.0f} |"
            )
            print(rows[-1], flush=True)
    print("| stage | scenarios | workers | tree peak MiB | sum of HWM MiB | max process MiB | wall s | scen/s |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
