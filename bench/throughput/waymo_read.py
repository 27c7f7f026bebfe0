"""Waymo reader throughput: the real one-scenario record written N times into a temporary TFRecord.

Run from the repository root: `python -m bench.throughput.waymo_read [--copies 50] [--rounds 3]`.
Prints records/s and MB/s (file bytes) for each layer: framing + CRCs; + full protobuf decode; the
conversion through the protobuf message API (decode + scenario_from_proto); read_waymo (header parse +
numba wire walk + numpy), per CPU second (time.process_time). Best of `--rounds`. A layer that read a record
count other than --copies, or no record, exits non-zero.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from bench.common import measured
from dtnt_pipeline.raw import waymo_proto
from dtnt_pipeline.raw.scenario import Scenario
from dtnt_pipeline.raw.tfrecord import iter_tfrecord, write_tfrecord
from dtnt_pipeline.raw.waymo import read_waymo, scenario_from_proto


def _default_sample() -> Path:
    here = Path(__file__).resolve()
    for base in here.parents:
        candidate = base / "shared" / "real_samples" / "waymo" / "motion_data_one_scenario.tfrecord"
        if candidate.is_file():
            return candidate
    raise SystemExit("shared/real_samples/waymo/motion_data_one_scenario.tfrecord not found")


def _framing(path: Path) -> int:
    return sum(1 for _ in iter_tfrecord(path))


def _decode(path: Path) -> int:
    return sum(1 for record in iter_tfrecord(path) if waymo_proto.decode_scenario(record.data))


def _message_api(path: Path) -> int:
    return sum(
        1
        for record in iter_tfrecord(path)
        if scenario_from_proto(waymo_proto.decode_scenario(record.data), source_path=str(path))
    )


def _convert(path: Path) -> int:
    return sum(1 for item in read_waymo(str(path)) if isinstance(item, Scenario))


def _best_seconds(run: Callable[[Path], int], path: Path, rounds: int, expected: int) -> float:
    best = float("inf")
    for _ in range(rounds):
        start = time.process_time()
        count = run(path)
        seconds = time.process_time() - start
        if count != expected:
            raise SystemExit(f"bench: waymo_read {run.__name__}: {count} records, expected {expected}")
        measured(f"waymo_read {run.__name__}", count, seconds)
        best = min(best, seconds)
    return best


def main() -> None:
    """Write the temporary file, time each layer, print one line per layer."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sample", type=Path, default=None, help="a Waymo TFRecord (its first record is copied)")
    parser.add_argument("--copies", type=int, default=50, help="records in the temporary file")
    parser.add_argument("--rounds", type=int, default=3, help="timed passes; the best one is reported")
    args = parser.parse_args()
    if args.copies < 1 or args.rounds < 1:
        raise SystemExit("bench: waymo_read: --copies and --rounds must be at least 1")
    sample = args.sample or _default_sample()
    record = next(iter(iter_tfrecord(sample)), None)  # the first record (the real sample holds one)
    if record is None:
        raise SystemExit(f"bench: waymo_read: no record in {sample}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.tfrecord"
        write_tfrecord(path, [record.data] * args.copies)
        megabytes = path.stat().st_size / 1e6
        print(f"{args.copies} records, {megabytes:.1f} MB, best of {args.rounds}")
        layers = [
            ("framing+crc", _framing),
            ("+protobuf decode", _decode),
            ("message API path", _message_api),
            ("read_waymo", _convert),
        ]
        for name, run in layers:
            seconds = _best_seconds(run, path, args.rounds, args.copies)
            print(
                f"{name:18s} {args.copies / seconds:9.1f} records/s {megabytes / seconds:8.1f} MB/s "
                f"{1e3 * seconds / args.copies:7.2f} ms/record"
            )


if __name__ == "__main__":
    main()
