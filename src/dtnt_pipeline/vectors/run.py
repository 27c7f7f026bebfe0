"""`dtnt preprocess`: raw inputs -> `WORK_DIR/vectors/` shards through the generic stage runner."""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa

from dtnt_pipeline.bounds import check_fields
from dtnt_pipeline.errors import InputError, StageError
from dtnt_pipeline.hashing import stable_hash
from dtnt_pipeline.io.arrow import rows_to_table
from dtnt_pipeline.raw import find_inputs, read_unit
from dtnt_pipeline.raw.scenario import Scenario
from dtnt_pipeline.raw.validate import check_scenario
from dtnt_pipeline.runner.errors_log import ErrorRecord, record_from_exception
from dtnt_pipeline.runner.options import DEFAULTS, RunOptions
from dtnt_pipeline.runner.shards import ShardOutput, ShardTask, StageResult
from dtnt_pipeline.runner.stage import StageRun, run_stage
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.vectors.build import VectorConfig, sample_id, vectorise_sample
from dtnt_pipeline.vectors.check import check_row
from dtnt_pipeline.vectors.duplicates import (
    duplicate_input_record,
    identical_inputs,
    refuse_id_clashes,
    repeated_target_records,
    unique_targets,
)
from dtnt_pipeline.vectors.enums import enum_metadata
from dtnt_pipeline.vectors.plan import DEFAULT_SHARD_ROWS, Run, runs, scenario_units, scenarios_per_shard
from dtnt_pipeline.vectors.window import WINDOW_MARGIN_M, WINDOW_MIN_M, format_horizon_s
from dtnt_pipeline.workdir import WorkDir

STAGE_DIR = S.STAGE
SHARD_SCHEMA = S.ARROW_SCHEMA.with_metadata({**(S.ARROW_SCHEMA.metadata or {}), **enum_metadata()})  # + enum names


@dataclass(frozen=True)
class PreprocessConfig:
    """Everything that decides the vectors output (hashed into the manifest).

    window_half_width_m: a fixed map-window half-width (`--window-m`); None: the horizon rule of
    vectors.window, whose parameters `preprocess` resolves into window_min_m, window_margin_m and
    window_horizon_s (the format's horizon; None for a fixed window) so the manifest records them.
    """

    format: str
    inputs: tuple[str, ...]
    map_dir: str | None = None
    window_half_width_m: float | None = None
    shard_size: int | None = None  # scenarios per shard; None: from shard_rows (vectors/plan.py)
    shard_rows: int = DEFAULT_SHARD_ROWS
    window_min_m: float = WINDOW_MIN_M
    window_margin_m: float = WINDOW_MARGIN_M
    window_horizon_s: float | None = None

    def __post_init__(self) -> None:
        check_fields(self)

    def scenarios_per_shard(self) -> int:
        """Scenarios per output shard: `shard_size` when given, else as many as keep a shard <= shard_rows."""
        return self.shard_size or scenarios_per_shard(self.format, self.shard_rows)


def resolve_window(config: PreprocessConfig) -> PreprocessConfig:
    """`config` with the window rule made explicit: the format's horizon (auto), or none (fixed window)."""
    if config.window_half_width_m is not None:
        return dataclasses.replace(config, window_horizon_s=None)
    if config.window_horizon_s is not None:
        return config
    try:
        return dataclasses.replace(config, window_horizon_s=format_horizon_s(config.format))
    except ValueError as exc:
        raise StageError(str(exc)) from exc


def vector_config(config: PreprocessConfig) -> VectorConfig:
    """The per-sample vectorisation settings of a (resolved) preprocess config."""
    if config.window_half_width_m is not None:
        return VectorConfig(window_half_width_m=config.window_half_width_m)
    return VectorConfig(window_half_width_m=config.window_min_m, window_horizon_s=config.window_horizon_s,
                        window_margin_m=config.window_margin_m)  # fmt: skip


def city_maps_for(config: PreprocessConfig) -> dict[str, str]:
    """City -> map file (Argoverse 1 only); StageError when --map-dir is needed but missing or empty."""
    if config.format != "argoverse1":
        return {}
    from dtnt_pipeline.raw.argoverse1_map import find_city_maps

    if not config.map_dir:
        raise StageError("--map-dir is required for --format argoverse1 (the city vector-map XML files)")
    if not Path(config.map_dir).is_dir():
        raise StageError(f"--map-dir {config.map_dir} is not a directory")
    maps = find_city_maps(Path(config.map_dir))
    if not maps:
        raise StageError(f"--map-dir {config.map_dir} holds no pruned_argoverse_<CITY>_<n>_vector_map.xml file")
    return maps


def _warnings(scenario: Scenario) -> list[ErrorRecord]:
    found = scenario.extra.get("warnings", [])
    assert isinstance(found, list)
    return [
        ErrorRecord(
            stage=STAGE_DIR,
            path=scenario.source_path,
            kind=kind,
            reason=reason,
            scenario_id=scenario.scenario_id,
            skipped=False,
        )
        for kind, reason in found
    ]


def map_warning_records(city_maps: dict[str, str]) -> list[ErrorRecord]:
    """The warnings of every Argoverse 1 city map (a lane dropped, ...), as records of the map file (no
    scenario): written once per run by shard 0 (`_stream_rows`), whichever shards, jobs or workers read the
    map, instead of once per scenario. A map that does not parse is left to the scenarios that need it (each
    is a recorded skip)."""
    from dtnt_pipeline.raw.argoverse1_map import load_city_map

    records = []
    for _, path in sorted(city_maps.items()):
        try:
            warnings = load_city_map(path).warnings
        except InputError:
            continue
        records += [ErrorRecord(stage=STAGE_DIR, path=path, kind=k, reason=r, skipped=False) for k, r in warnings]
    return records


def _scenario_rows(scenario: Scenario, vcfg: VectorConfig) -> tuple[list[dict[str, Any]], list[ErrorRecord]]:
    checked = check_scenario(scenario)
    scenario = checked.scenario
    rows, errors = [], _warnings(scenario)
    targets, repeated = unique_targets(scenario)
    errors.extend(repeated_target_records(scenario, repeated, STAGE_DIR))
    for target in targets:
        track_id = str(scenario.tracks.track_ids[target])
        try:
            if target in checked.target_errors:
                raise checked.target_errors[target]
            row = vectorise_sample(scenario, int(target), vcfg)
            check_row(row)
            rows.append(row)
        except InputError as exc:
            sid = sample_id(scenario.dataset, scenario.scenario_id, track_id)
            errors.append(
                record_from_exception(
                    STAGE_DIR, scenario.source_path, exc, scenario_id=scenario.scenario_id, sample_id=sid
                )
            )
    return rows, errors


def _read_run(config: PreprocessConfig, run: Run, city_maps: dict[str, str]) -> Iterator[Scenario | InputError]:
    if config.format == "waymo" and run.count:
        from dtnt_pipeline.raw.waymo import read_waymo

        return read_waymo(run.path, run.start, run.count)
    return read_unit(config.format, run.path, city_maps)


STREAM_ROWS = 64  # samples per streamed table: one Arrow conversion per column per 64 rows, not per scenario


def _stream_rows(task: ShardTask, output: ShardOutput, copies: dict[str, str]) -> Iterator[pa.Table]:
    """Tables of the shard's samples in unit order, one per STREAM_ROWS rows (at most, plus one scenario's):
    converting each scenario's row alone cost a fifth of the stage (33 columns' Arrow overhead per row); the
    writer groups rows into its own row groups whatever the tables' sizes. Records and input counts go to
    `output`.

    copies: input file -> the earlier identical file (`duplicates.identical_inputs`); such a file is only
    recorded, by the shard that holds its first scenario.
    """
    config: PreprocessConfig = task.config
    city_maps = city_maps_for(config)
    vcfg = vector_config(resolve_window(config))
    seen: set[ErrorRecord] = set()  # a city map's warnings repeat for each of its scenarios

    def record(error: ErrorRecord) -> None:
        if error not in seen:
            seen.add(error)
            output.errors.append(error)

    if task.index == 0:  # one deterministic writer of the map warnings, across processes and jobs
        for error in map_warning_records(city_maps):
            record(error)
    pending: list[dict[str, Any]] = []
    for run in runs(task.units):
        if run.path in copies:
            if run.start[0] == 0:
                record(duplicate_input_record(run.path, copies[run.path], STAGE_DIR))
            continue
        attempted = 0  # scenarios attempted: one per file, one per record of a multi-scenario file
        try:
            for item in _read_run(config, run, city_maps):
                attempted += 1
                if isinstance(item, InputError):
                    record(record_from_exception(STAGE_DIR, run.path, item))
                    continue
                rows, errors = _scenario_rows(item, vcfg)
                for error in errors:
                    record(error)
                pending.extend(rows)
                if len(pending) >= STREAM_ROWS:
                    yield rows_to_table(pending, S.ARROW_SCHEMA)
                    pending = []
        except Exception as exc:  # one bad input must never stop the others
            record(record_from_exception(STAGE_DIR, run.path, exc, scenario_id=Path(run.path).stem))
        output.num_inputs += max(attempted, run.count, 1)
    if pending:
        yield rows_to_table(pending, S.ARROW_SCHEMA)


def process_shard(task: ShardTask, copies: dict[str, str] | None = None) -> ShardOutput:
    """Read, normalise and vectorise every input of one shard (top-level, so workers can pickle it); the rows
    stream into the shard one scenario at a time (`ShardOutput.batches`).

    copies: input file -> the earlier identical file (`duplicates.identical_inputs`); such a file is only recorded.
    """
    output = ShardOutput(table=S.ARROW_SCHEMA.empty_table())
    output.batches = _stream_rows(task, output, copies or {})
    return output


def _with_copies(copies: dict[str, str]) -> Any:
    """process_shard, told which units are copies of earlier ones (when there are any)."""
    return functools.partial(process_shard, copies=copies) if copies else process_shard


def input_fingerprint(units: list[str]) -> str:
    """Hash of the input files' names and sizes (and the map files', for Argoverse 1)."""
    return stable_hash([(u, os.path.getsize(u)) for u in units])


def run_preprocess(
    config: PreprocessConfig,
    data_dir: Path,
    options: RunOptions = DEFAULTS,
) -> StageResult:
    """Run `dtnt preprocess` into `data_dir/vectors/` and return the counts."""
    config = resolve_window(config)
    files = find_inputs(config.format, [Path(p) for p in config.inputs])
    if not files:
        raise StageError(f"no {config.format} input files found under {', '.join(config.inputs)}")
    maps = city_maps_for(config)
    fingerprint = input_fingerprint(files + sorted(maps.values()))
    units = scenario_units(config.format, files)
    run = StageRun(
        stage=S.STAGE,
        schema_version=S.SCHEMA_VERSION,
        out_dir=WorkDir(data_dir).vectors,
        units=units,
        process=_with_copies(identical_inputs(files)),
        config=config,
        schema=SHARD_SCHEMA,
        shard_size=config.scenarios_per_shard(),
        input_fingerprint=fingerprint,
        shard_index=options.shard_index,
        num_shards=options.num_shards,
    )
    result = run_stage(run, options)
    if result.complete:
        refuse_id_clashes(run.out_dir)
    return result
