"""Input units of `dtnt preprocess` at scenario granularity, so output shards are bounded by samples.

A unit is one scenario: a file path for the one-scenario-per-file formats (Argoverse 1 and 2), and
`PATH#INDEX@OFFSET` for record INDEX of a Waymo TFRecord file (OFFSET: the record's first byte). The runner
cuts the sorted units into shards of `scenarios_per_shard` scenarios, so one input file may feed several shards
and a shard may hold parts of several files, the same for any number of workers or jobs. With at most
`MAX_TARGETS[format]` samples per scenario, a shard holds at most `--shard-rows` samples.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

# The most samples (prediction targets) one scenario yields: Argoverse has one target per scenario, Waymo Open
# Motion lists up to 8 `tracks_to_predict`.
MAX_TARGETS = {"argoverse1": 1, "argoverse2": 1, "waymo": 8}
DEFAULT_SHARD_ROWS = 1024


@dataclass(frozen=True)
class Run:
    """Consecutive units of one file: `count` scenarios from record `start` = (index, byte offset)."""

    path: str
    start: tuple[int, int]
    count: int


def scenarios_per_shard(fmt: str, shard_rows: int) -> int:
    """Scenarios per shard so that a shard holds at most `shard_rows` samples."""
    return max(1, shard_rows // MAX_TARGETS.get(fmt, 1))


def scenario_units(fmt: str, files: Sequence[str]) -> list[str]:
    """The units (one per scenario) of the sorted input files, in file then record order."""
    if fmt != "waymo":
        return list(files)
    from dtnt_pipeline.raw.tfrecord_index import record_offsets

    units: list[str] = []
    for path in files:
        try:
            offsets = record_offsets(path)
        except OSError:
            offsets = [0]  # the reader reports why the file cannot be read
        units.extend(f"{path}#{index}@{offset}" for index, offset in enumerate(offsets))
    return units


def unit_path(unit: str) -> str:
    """The file a unit reads."""
    path, sep, rest = unit.rpartition("#")
    return path if sep and "@" in rest else unit


def unit_files(units: Sequence[str]) -> list[str]:
    """The distinct files of `units`, in order."""
    return list(dict.fromkeys(unit_path(u) for u in units))


def runs(units: Sequence[str]) -> Iterator[Run]:
    """Group a shard's units into runs of consecutive records of one file (whole files for Argoverse)."""
    current: Run | None = None
    for unit in units:
        path, sep, rest = unit.rpartition("#")
        if not (sep and "@" in rest):
            if current is not None:
                yield current
                current = None
            yield Run(unit, (0, 0), 0)
            continue
        index, offset = (int(x) for x in rest.split("@"))
        if current is not None and current.path == path and current.start[0] + current.count == index:
            current = Run(path, current.start, current.count + 1)
            continue
        if current is not None:
            yield current
        current = Run(path, (index, offset), 1)
    if current is not None:
        yield current
