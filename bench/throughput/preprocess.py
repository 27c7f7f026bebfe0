"""Preprocess throughput: scenarios per second per core, excluding the one-off city map load.

Usage: python -m bench.throughput.preprocess [--real-samples ../shared/real_samples] [--repeat 20]
Runs the per-shard function the workers run in one process; "per CPU second" is the per-core figure (robust
to other jobs on the machine), wall seconds are shown beside it.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from bench.common import REPO
from dtnt_pipeline.io.stage import ShardTask
from dtnt_pipeline.raw.argoverse1_map import find_city_maps, parse_city_map
from dtnt_pipeline.vectors.run import PreprocessConfig, process_shard


def _time_shard(config: PreprocessConfig, units: list[str], repeat: int) -> tuple[float, float]:
    """(samples per CPU second, samples per wall second) of the shard function over `units` x `repeat`."""
    task = ShardTask(index=0, units=tuple(units * repeat), config=config, out_dir="")
    warm = process_shard(ShardTask(index=0, units=tuple(units), config=config, out_dir=""))  # every city map
    list(warm.batches or [])
    wall, cpu = time.perf_counter(), time.process_time()
    out = process_shard(task)
    rows = sum(t.num_rows for t in out.batches) if out.batches is not None else out.table.num_rows  # streamed
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    skipped = [e for e in out.errors if e.skipped]
    assert not skipped, skipped[:3]
    return rows / cpu, rows / wall


def bench_av1(real: Path, repeat: int) -> None:
    """Argoverse 1: map load time per city and scenarios/s with the whole-city maps."""
    maps = find_city_maps(real / "argoverse1" / "map_files")
    for city, path in sorted(maps.items()):
        start = time.perf_counter()
        parsed = parse_city_map(path)
        print(
            f"argoverse1 map {city}: {parsed.polylines.num_polylines} lanes loaded in "
            f"{time.perf_counter() - start:.2f} s"
        )
    units = sorted(str(p) for p in (real / "argoverse1").rglob("*.csv"))
    config = PreprocessConfig(format="argoverse1", inputs=(), map_dir=str(real / "argoverse1" / "map_files"))
    cpu, wall = _time_shard(config, units, repeat)
    print(f"argoverse1: {cpu:.0f} samples (= scenarios) per CPU second ({wall:.0f} per wall second)")


def bench_other(real: Path, fmt: str, pattern: str, repeat: int) -> None:
    """Argoverse 2 / Waymo: scenarios/s per core on the real sample (read repeatedly)."""
    units = sorted(str(p) for p in real.rglob(pattern))
    if not units:
        print(f"{fmt}: no sample found")
        return
    config = PreprocessConfig(format=fmt, inputs=())
    try:
        cpu, wall = _time_shard(config, units, repeat)
    except (ImportError, AssertionError) as exc:
        print(f"{fmt}: not measured ({exc})")
        return
    print(f"{fmt}: {cpu:.1f} samples per CPU second ({wall:.1f} per wall second)")


def main() -> None:
    """Parse arguments and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--real-samples", type=Path, default=REPO.parent / "shared" / "real_samples")
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    bench_av1(args.real_samples, args.repeat)
    bench_other(args.real_samples / "argoverse2", "argoverse2", "scenario_*.parquet", args.repeat)
    bench_other(args.real_samples / "waymo", "waymo", "*.tfrecord*", max(1, args.repeat // 4))


if __name__ == "__main__":
    main()
