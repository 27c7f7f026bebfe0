"""dtnt synth throughput: wall time of a large Argoverse 1 set, and scenarios per second per core per format.

Usage: python -m bench.throughput.synth [--scenarios 10000] [--workers 2] [--per-format 300] [--out DIR]
The large run goes through `run_synth` exactly as `dtnt synth` does (city maps, CSVs, truth.parquet); the
per-format figures run one process (`--workers 1`), so they are per core (wall and CPU seconds of this process).
Output directories are deleted. A run that wrote no scenario (or no file) exits non-zero.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from bench.common import measured
from dtnt_pipeline.synth.run import SynthConfig, run_synth


def _size_mb(root: Path) -> float:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) / 1e6


def _run(fmt: str, scenarios: int, workers: int, out: Path) -> tuple[float, float, float, float]:
    """(wall s, CPU s of this process, MB written, share of multimodal targets (two likely endpoints > 25 degrees
    apart)); exits non-zero when the run wrote no scenario."""
    start, cpu = time.perf_counter(), time.process_time()
    summary = run_synth(SynthConfig(format=fmt, num_scenarios=scenarios, out_dir=str(out), workers=workers))
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    size = _size_mb(out)
    shutil.rmtree(out)
    measured(f"synth {fmt}", summary.num_scenarios * (size > 0), wall)
    return wall, cpu, size, summary.stats["multimodal_endpoints"]["share"]


def main() -> None:
    """Parse arguments, run the large set and the per-format sets, print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=10_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--per-format", type=int, default=300)
    parser.add_argument("--out", type=Path, default=None, help="scratch directory (default: a temporary one)")
    args = parser.parse_args()
    if args.scenarios < 1 or args.per_format < 1:
        raise SystemExit("bench: synth: --scenarios and --per-format must be at least 1")
    scratch = Path(args.out or tempfile.mkdtemp(prefix="synth_bench_"))
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start")
    wall, _, size, share = _run("argoverse1", args.scenarios, args.workers, scratch / "large")
    print(
        f"argoverse1 x {args.scenarios} with --workers {args.workers}: {wall:.1f} s wall "
        f"({args.scenarios / wall:.0f} scenarios/s), {size:.0f} MB, {share:.0%} multimodal"
    )
    for fmt in ("argoverse1", "argoverse2", "waymo"):
        wall, cpu, size, share = _run(fmt, args.per_format, 1, scratch / fmt)
        print(
            f"{fmt} x {args.per_format}, one process: {args.per_format / wall:.0f} scenarios/s "
            f"({measured(f'synth {fmt} (CPU)', args.per_format, cpu):.0f} per CPU second) "
            f"({1000 * wall / args.per_format:.1f} ms each, first-use costs included), "
            f"{1000 * size / args.per_format:.0f} kB per scenario, {share:.0%} multimodal"
        )
    print(f"machine: load average {os.getloadavg()[0]:.1f} at the end")
    if args.out is None:
        shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    main()
