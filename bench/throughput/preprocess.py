"""Preprocess throughput: scenarios per second per core, excluding the one-off city map load.

Usage: python -m bench.throughput.preprocess [--real-samples ../shared/real_samples] [--repeat 20]
Runs the per-shard function the workers run in one process, its streamed rows consumed inside the timing;
"per CPU second" is the per-core figure (robust to other jobs on the machine), wall seconds are shown beside it.
--real-samples is any folder with argoverse1/ (CSVs + map_files/), argoverse2/ and waymo/ (data_samples/ is one);
a format without inputs, or a run that measured no rows, exits non-zero.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from bench.common import REPO, consume_rows, measured
from dtnt_pipeline.raw.argoverse1_map import find_city_maps, parse_city_map
from dtnt_pipeline.runner.shards import ShardTask
from dtnt_pipeline.vectors.run import PreprocessConfig, process_shard


def _time_shard(config: PreprocessConfig, units: list[str], repeat: int) -> tuple[float, float]:
    """(samples per CPU second, samples per wall second) of the shard function over `units` x `repeat`, its
    rows consumed (they stream: the work happens as they are read); exits non-zero when it made no rows."""
    task = ShardTask(index=0, units=tuple(units * repeat), config=config, out_dir="")
    consume_rows(process_shard(ShardTask(index=0, units=tuple(units), config=config, out_dir="")))  # every city map
    wall, cpu = time.perf_counter(), time.process_time()
    out = process_shard(task)
    rows = consume_rows(out)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    skipped = [e for e in out.errors if e.skipped]
    if skipped:
        raise SystemExit(f"bench: preprocess {config.format}: {len(skipped)} inputs skipped, first: {skipped[0]}")
    return measured(f"preprocess {config.format} (CPU)", rows, cpu), measured(f"preprocess {config.format}", rows, wall)


def bench_av1(real: Path, repeat: int) -> None:
    """Argoverse 1: map load time per city and scenarios/s with the whole-city maps."""
    maps = find_city_maps(real / "argoverse1" / "map_files")
    if not maps:
        raise SystemExit(f"bench: argoverse1: no city map under {real / 'argoverse1' / 'map_files'}")
    for city, path in sorted(maps.items()):
        start, cpu = time.perf_counter(), time.process_time()
        parsed = parse_city_map(path)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        lanes = parsed.polylines.num_polylines
        measured(f"argoverse1 map {city}", lanes, cpu)
        print(f"argoverse1 map {city}: {lanes} lanes loaded in {cpu:.2f} s CPU ({wall:.2f} s wall)")
    units = sorted(str(p) for p in (real / "argoverse1").rglob("*.csv"))
    if not units:
        raise SystemExit(f"bench: argoverse1: no *.csv under {real / 'argoverse1'}")
    config = PreprocessConfig(format="argoverse1", inputs=(), map_dir=str(real / "argoverse1" / "map_files"))
    cpu, wall = _time_shard(config, units, repeat)
    print(f"argoverse1: {cpu:.0f} samples (= scenarios) per CPU second ({wall:.0f} per wall second)")


def bench_other(real: Path, fmt: str, pattern: str, repeat: int) -> None:
    """Argoverse 2 / Waymo: scenarios/s per core on the real sample (read repeatedly)."""
    units = sorted(str(p) for p in real.rglob(pattern))
    if not units:
        raise SystemExit(f"bench: {fmt}: no {pattern} under {real}")
    config = PreprocessConfig(format=fmt, inputs=())
    cpu, wall = _time_shard(config, units, repeat)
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
