"""`dtnt synth`: generate N scenarios in one raw format, with their known future distribution.

Output layout (DIR = config.out_dir)::

    argoverse1: DIR/data/<id>.csv, DIR/map_files/pruned_argoverse_SYN<c>_<90000+c>_vector_map.xml
    argoverse2: DIR/<scenario_id>/scenario_<id>.parquet + log_map_archive_<id>.json
    waymo:      DIR/synthetic.tfrecord-<k>-of-<n>   (one file per chunk of 64 scenarios)
    all:        DIR/truth.parquet (one row per scenario, TRUTH_SCHEMA), DIR/synth.json, DIR/stats.json (--stats)

Scenarios are made in chunks of CHUNK_SIZE (by index), each chunk on one worker; scenario i is seeded from
(seed, i) alone, so the output is byte-identical for any number of workers.
"""

from __future__ import annotations

import io
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dtnt_pipeline.bounds import MAX_TRUTH_DRAWS, check_fields
from dtnt_pipeline.errors import InputError, StageError
from dtnt_pipeline.runner.executor import LocalExecutor
from dtnt_pipeline.synth import naming
from dtnt_pipeline.synth.scenario import Truth, generate
from dtnt_pipeline.synth.sites import NUM_CITIES, make_site, num_sites
from dtnt_pipeline.synth.stats import format_stats, summarise
from dtnt_pipeline.synth.writers import write_file
from dtnt_pipeline.workdir import check_output_path

CHUNK_SIZE = 64
# Bounds on one run (docs/bounds.md): every truth draw is held in memory until truth.parquet is written
# (16 bytes each, plus the route index), so --scenarios x --futures is capped (MAX_TRUTH_DRAWS, check_size);
# --scenarios alone is bounded in the table of dtnt_pipeline.bounds (each scenario's truth and file list stay
# in memory too), checked by SynthConfig and by the option's type.
TRUTH_FILE, MANIFEST_FILE, STATS_FILE = "truth.parquet", "synth.json", "stats.json"
_POINT = pa.list_(pa.float64(), 2)
TRUTH_SCHEMA = pa.schema(
    [
        ("scenario_id", pa.string()),  # as `dtnt preprocess` reports it
        ("dataset", pa.string()),
        ("city", pa.string()),
        ("layout", pa.string()),
        ("site", pa.int32()),
        ("track_id", pa.string()),  # the target
        ("num_futures", pa.int32()),
        ("recorded_draw", pa.int32()),  # the draw written as the scenario's future
        ("future_endpoints", pa.list_(_POINT)),  # (N, 2) world frame, metres
        ("draw_route", pa.list_(pa.int32())),  # (N,) index into the route_* lists
        ("route_probabilities", pa.list_(pa.float64())),  # (C,) exact, given the past
        ("route_lanes", pa.list_(pa.string())),  # (C,) lane ids, space separated
        ("route_decisions", pa.list_(pa.string())),  # (C,) open decisions "branch=option;..."
        ("recorded_route", pa.int32()),
        ("num_plausible_routes", pa.int32()),
        ("speed_now_mps", pa.float64()),
        ("desired_speed_mps", pa.float64()),
        ("num_agents", pa.int32()),
        ("decisions", pa.list_(pa.string())),  # recorded route, decisions open at "now": "branch=option"
        ("target_now", _POINT),  # the target's recorded position at "now", world frame, metres
    ]
)


@dataclass(frozen=True)
class SynthConfig:
    """What `dtnt synth` makes: `num_scenarios` of `format` into `out_dir`, seeded by `seed`, with
    `num_futures` truth draws each; `workers` processes; `stats` writes stats.json; `overwrite` replaces a
    previous synth output in `out_dir`; `chunk_size` scenarios per task (and per Waymo file)."""

    format: str
    num_scenarios: int
    out_dir: str
    seed: int = 0
    num_futures: int = 256
    workers: int = 1
    stats: bool = False
    overwrite: bool = False
    chunk_size: int = CHUNK_SIZE
    map_dir: str = ""  # argoverse1 only: simulate on the real city maps found here (none written)
    map_file: str = ""  # argoverse2 only: simulate on this real log_map_archive_*.json (its window is written)
    max_targets: int = 1  # Waymo: tracks_to_predict per scenario (the target, then fully tracked vehicles)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class SynthSummary:
    """What a run made: scenario count, files written (relative paths, sorted), statistics, wall time."""

    out_dir: Path
    num_scenarios: int
    files: tuple[str, ...]
    stats: dict[str, Any]
    elapsed_s: float


@dataclass(frozen=True)
class ChunkTask:
    """Scenarios [start, stop) of a run (picklable)."""

    fmt: str
    seed: int
    num_futures: int
    n_sites: int
    index: int
    start: int
    stop: int
    num_chunks: int
    out_dir: str
    map_paths: tuple[str, ...] = ()
    max_targets: int = 1


def generate_chunk(task: ChunkTask) -> tuple[int, list[Truth], list[str]]:
    """Generate and write one chunk; returns (chunk index, truths in scenario order, files written)."""
    from dtnt_pipeline.synth.writers import argoverse1, argoverse2, waymo

    out = Path(task.out_dir)
    synths = [
        generate(task.seed, i, task.fmt, task.n_sites, task.num_futures, task.map_paths)
        for i in range(task.start, task.stop)
    ]
    if task.fmt == "argoverse1":
        paths = [argoverse1.write_scenario(s, out) for s in synths]
    elif task.fmt == "argoverse2":
        paths = [
            argoverse2.write_scenario(s, out, i) for s, i in zip(synths, range(task.start, task.stop), strict=True)
        ]
    else:
        path = out / waymo.file_name(task.index, task.num_chunks)
        paths = [waymo.write_records(path, synths, task.max_targets)]
    return task.index, [s.truth for s in synths], [str(p.relative_to(out)) for p in paths]


def _nested(arrays: list[np.ndarray], inner: pa.DataType, width: int = 0) -> pa.Array:
    """A list column from per-row numpy arrays ((n,) or (n, width) for fixed-size-list items)."""
    offsets = np.zeros(len(arrays) + 1, dtype=np.int32)
    np.cumsum([len(a) for a in arrays], out=offsets[1:])
    flat = pa.array(np.concatenate(arrays).ravel() if arrays else np.zeros(0), type=inner)
    values = pa.FixedSizeListArray.from_arrays(flat, width) if width else flat
    return pa.ListArray.from_arrays(pa.array(offsets), values)


def truth_table(truths: list[Truth]) -> pa.Table:
    """truth.parquet's table (TRUTH_SCHEMA), one row per scenario in the given order."""
    scalar = {
        "scenario_id": [t.scenario_id for t in truths],
        "dataset": [t.dataset for t in truths],
        "city": [t.city for t in truths],
        "layout": [t.layout for t in truths],
        "site": [t.site for t in truths],
        "track_id": [t.track_id for t in truths],
        "num_futures": [len(t.future_endpoints_m) for t in truths],
        "recorded_draw": [t.recorded_draw for t in truths],
        "route_lanes": [t.route_lanes for t in truths],
        "route_decisions": [t.route_decisions for t in truths],
        "recorded_route": [t.recorded_route for t in truths],
        "num_plausible_routes": [t.num_plausible_routes for t in truths],
        "speed_now_mps": [t.speed_now_mps for t in truths],
        "desired_speed_mps": [t.desired_speed_mps for t in truths],
        "num_agents": [t.num_agents for t in truths],
        "decisions": [[f"{b}={o}" for b, o, _ in t.decisions] for t in truths],
    }
    columns = {name: pa.array(values, type=TRUTH_SCHEMA.field(name).type) for name, values in scalar.items()}
    columns["target_now"] = pa.array([list(t.position_now_m) for t in truths], type=_POINT)
    columns["future_endpoints"] = _nested([t.future_endpoints_m for t in truths], pa.float64(), 2)
    columns["draw_route"] = _nested([t.draw_route for t in truths], pa.int32())
    columns["route_probabilities"] = _nested([t.route_probs for t in truths], pa.float64())
    return pa.table({name: columns[name] for name in TRUTH_SCHEMA.names}, schema=TRUTH_SCHEMA)


def _prepare(config: SynthConfig) -> Path:
    if config.format not in naming.FORMATS:
        raise StageError(f"unknown format {config.format!r}; choose one of {', '.join(naming.FORMATS)}")
    if min(config.num_scenarios, config.num_futures, config.workers, config.chunk_size, config.max_targets) < 1:
        raise StageError("--scenarios, --futures, --workers and the chunk size must be at least 1")
    check_size(config)
    out = Path(config.out_dir)
    check_output_path(out)  # a stage folder's manifest.json would pass for a synth output under --overwrite
    if out.exists() and any(out.iterdir()):
        if not (out / MANIFEST_FILE).exists():
            raise StageError(
                f"{out} is not empty and holds no {MANIFEST_FILE} (not a dtnt synth output); refusing to touch it"
            )
        if not config.overwrite:
            raise StageError(f"{out} already holds a dtnt synth output; pass --overwrite to replace it")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    write_file(out / MANIFEST_FILE, (json.dumps(_manifest(config, 0, False), indent=2, sort_keys=True) + "\n").encode())
    return out


def check_size(config: SynthConfig) -> None:
    """StageError, before any work, when --scenarios x --futures exceeds MAX_TRUTH_DRAWS (held in memory)."""
    draws = config.num_scenarios * config.num_futures
    if draws > MAX_TRUTH_DRAWS:
        raise StageError(
            f"--scenarios {config.num_scenarios:,} x --futures {config.num_futures:,} = {draws:,} truth draws, "
            f"above the limit of {MAX_TRUTH_DRAWS:,} per run (about {MAX_TRUTH_DRAWS * 24 / 1e9:.0f} GB held in "
            f"memory): lower --futures (at most {MAX_TRUTH_DRAWS // config.num_scenarios:,} here) or --scenarios"
        )


def _readable_maps(paths: tuple[str, ...]) -> tuple[str, ...]:
    """`paths` when every map parses and has a junction; StageError naming the first bad map otherwise."""
    from dtnt_pipeline.synth.realmap import junction_centres

    for path in paths:
        try:
            junction_centres(path)
        except InputError as exc:
            reason = exc.message.rstrip(".")
            where = "" if path in reason else f"{path}: "
            raise StageError(f"{where}{reason}; fix or replace that map file (dtnt synth reads it whole)") from exc
    return paths


def _map_paths(config: SynthConfig) -> tuple[str, ...]:
    """The real maps of the run (empty: synthetic maps); raises StageError for a bad --map-dir / --map-file."""
    from dtnt_pipeline.synth.realmap import find_av2_map, find_map

    if config.map_dir and config.format != "argoverse1":
        raise StageError("--map-dir takes Argoverse 1 city maps and goes with --format argoverse1")
    if config.map_file and config.format != "argoverse2":
        raise StageError("--map-file takes an Argoverse 2 map archive and goes with --format argoverse2")
    if config.map_dir:
        return _readable_maps(tuple(str(Path(p).resolve()) for p in find_map(Path(config.map_dir))))
    return _readable_maps(tuple(find_av2_map(Path(config.map_file)))) if config.map_file else ()


def _tasks(config: SynthConfig, out: Path) -> list[ChunkTask]:
    starts = list(range(0, config.num_scenarios, config.chunk_size))
    n_sites = num_sites(config.num_scenarios)
    maps = _map_paths(config)
    return [
        ChunkTask(
            config.format,
            config.seed,
            config.num_futures,
            n_sites,
            k,
            s,
            min(s + config.chunk_size, config.num_scenarios),
            len(starts),
            str(out),
            maps,
            config.max_targets,
        )
        for k, s in enumerate(starts)
    ]


def _manifest(config: SynthConfig, files: int, complete: bool) -> dict[str, Any]:
    tb = naming.TIME_BASES[config.format]
    layout = (
        {"scenarios_per_file": config.chunk_size, "max_targets": config.max_targets} if config.format == "waymo" else {}
    )
    return {
        **layout,
        "tool": "dtnt synth",
        "format": config.format,
        "scenarios": config.num_scenarios,
        "seed": config.seed,
        "futures": config.num_futures,
        "sites": num_sites(config.num_scenarios),
        "time_base": {"num_steps": tb.num_steps, "num_observed_steps": tb.num_observed, "dt_s": tb.dt_s},
        "scenario_files": files,
        "truth": TRUTH_FILE,
        "complete": complete,
        **({"map_dir": str(Path(config.map_dir).resolve())} if config.map_dir else {}),
        **({"map_file": str(Path(config.map_file).resolve())} if config.map_file else {}),
    }


def run_synth(config: SynthConfig) -> SynthSummary:
    """Generate, write and summarise; raises StageError for a bad config or a non-empty foreign DIR."""
    started = time.perf_counter()
    check_size(config)
    _map_paths(config)  # a bad --map-dir fails before anything is written
    out = _prepare(config)
    files: list[str] = []
    if config.format == "argoverse1" and not config.map_dir:
        from dtnt_pipeline.synth.writers import argoverse1

        sites = [make_site(config.seed, j) for j in range(num_sites(config.num_scenarios))]
        files += [str(p.relative_to(out)) for p in argoverse1.write_city_maps(sites, out, NUM_CITIES)]
    results = sorted(LocalExecutor(config.workers).map(generate_chunk, _tasks(config, out)), key=lambda r: r[0])
    truths = [t for _, chunk, _ in results for t in chunk]
    files += [f for _, _, chunk_files in results for f in chunk_files]
    buffer = io.BytesIO()
    pq.write_table(truth_table(truths), buffer, compression="zstd")
    write_file(out / TRUTH_FILE, buffer.getvalue())
    stats = summarise(truths)
    if config.stats:
        write_file(out / STATS_FILE, (json.dumps(stats, indent=2, sort_keys=True) + "\n").encode())
    write_file(
        out / MANIFEST_FILE, (json.dumps(_manifest(config, len(files), True), indent=2, sort_keys=True) + "\n").encode()
    )
    return SynthSummary(out, len(truths), tuple(sorted(files)), stats, time.perf_counter() - started)


__all__ = ["TRUTH_SCHEMA", "SynthConfig", "SynthSummary", "format_stats", "run_synth", "truth_table"]
