"""Raw readers: Argoverse 1 (CSV + XML map), Argoverse 2 (parquet + JSON map), Waymo (TFRecord + protobuf).

Each yields `raw.scenario.Scenario` objects (or `InputError`s for bad records inside a multi-record file).
Format modules are imported lazily so that one format's dependencies never load for another.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

from dtnt_pipeline.errors import InputError, StageError
from dtnt_pipeline.raw.scenario import Scenario

FORMATS = ("argoverse1", "argoverse2", "waymo")


def find_inputs(fmt: str, paths: Sequence[Path]) -> list[str]:
    """The input units (files) of format `fmt` under `paths`, sorted."""
    missing = [str(p) for p in paths if not Path(p).exists()]
    if missing:
        raise StageError(f"input path(s) not found: {', '.join(missing)}")
    if fmt == "argoverse1":
        from dtnt_pipeline.raw import argoverse1

        return argoverse1.find_inputs(paths)
    if fmt == "argoverse2":
        from dtnt_pipeline.raw import argoverse2

        return argoverse2.find_inputs(paths)
    if fmt == "waymo":
        from dtnt_pipeline.raw import waymo

        return waymo.find_inputs(paths)
    raise StageError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")


def read_unit(fmt: str, unit: str, city_maps: dict[str, str] | None = None) -> Iterator[Scenario | InputError]:
    """Scenarios of one input unit; whole-unit failures raise InputError, per-record ones are yielded."""
    if fmt == "argoverse1":
        from dtnt_pipeline.raw.argoverse1 import read_argoverse1

        yield from read_argoverse1(unit, city_maps or {})
    elif fmt == "argoverse2":
        from dtnt_pipeline.raw.argoverse2 import read_argoverse2

        yield from read_argoverse2(unit)
    elif fmt == "waymo":
        from dtnt_pipeline.raw.waymo import read_waymo

        yield from read_waymo(unit)
    else:
        raise StageError(f"unknown format {fmt!r}")
