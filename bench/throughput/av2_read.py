"""Benchmark: Argoverse 2 scenarios read per second (parquet + map archive -> Scenario).

Usage: python -m bench.throughput.av2_read [--input DIR_OR_FILE] [--repeat N] [--rounds R]
Reads the scenario(s) N times per round, R rounds, and prints the best and median round as
scenarios per CPU second (time.process_time), plus the time split between the parquet part and the map-archive
part. A round that read no scenario (or took no time) exits non-zero.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from bench.common import REPO, measured
from dtnt_pipeline.raw.argoverse2 import find_inputs, read_argoverse2
from dtnt_pipeline.raw.argoverse2_map import find_map_file, read_av2_map
from dtnt_pipeline.raw.scenario import Scenario


def default_input() -> Path:
    """shared/real_samples/argoverse2 in the nearest folder above the repository that has one."""
    repo = REPO
    for base in [repo, *repo.parents]:
        candidate = base / "shared" / "real_samples" / "argoverse2"
        if candidate.is_dir():
            return candidate
    raise SystemExit("shared/real_samples/argoverse2 not found; pass --input")


def rounds_per_s(what: str, action: Callable[[], int], count: int, rounds: int) -> list[float]:
    """Items (what `action` returns it processed) per CPU second, one figure per round of `count` calls; exits
    non-zero when a round processed nothing."""
    rates = []
    for _ in range(rounds):
        start = time.process_time()
        items = sum(action() for _ in range(count))
        rates.append(measured(what, items, time.process_time() - start))
    return rates


def main() -> None:
    """Parse options, run the benchmark, print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--input", type=Path, default=None)
    parser.add_argument("--repeat", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    paths = find_inputs([args.input or default_input()])
    if not paths:
        raise SystemExit(f"no scenario_*.parquet under {args.input}")
    map_files = [find_map_file(Path(p)) for p in paths]

    def read_all() -> int:
        return sum(isinstance(item, Scenario) for path in paths for item in read_argoverse2(path))

    def read_maps() -> int:
        return sum(read_av2_map(map_file) is not None for map_file in map_files)

    read_all()  # warm the page cache and imports
    full = rounds_per_s("av2_read: scenarios", read_all, args.repeat, args.rounds)
    maps = rounds_per_s("av2_read: map archives", read_maps, args.repeat, args.rounds)
    per_scenario_ms = 1e3 / statistics.median(full)
    map_ms = 1e3 / statistics.median(maps)
    print(f"inputs: {len(paths)} scenario(s), {args.repeat} reads x {args.rounds} rounds")
    best, median = max(full), statistics.median(full)
    print(f"scenarios per CPU second: best {best:.1f}, median {median:.1f}")
    print(f"per scenario: {per_scenario_ms:.2f} ms, of which map archive {map_ms:.2f} ms")


if __name__ == "__main__":
    main()
