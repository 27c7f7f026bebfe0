"""`dtnt sample-goals`: `WORK_DIR/vectors/` shards -> `WORK_DIR/goals/` shards via the generic stage runner.

One goals shard per vectors shard: the units are the vectors shard file names (read from the sibling
``vectors/`` directory of the output), one unit per task, so ``goals/part-0000k.parquet`` holds the samples of
``vectors/part-0000k.parquet`` in the same order, less the samples that got an error record (no lane, no
candidate, non-finite map). Loaders join the two by ``sample_id``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from dtnt_pipeline.bounds import MAX_CANDIDATES, check_fields
from dtnt_pipeline.errors import InputError, StageError
from dtnt_pipeline.goals.bounds import check_window, count_text, lane_box_cells
from dtnt_pipeline.goals.labels import sample_labels
from dtnt_pipeline.goals.lane_cover import covering_lanes
from dtnt_pipeline.goals.lane_geometry import LaneGeometry, lanes_from_map_vectors
from dtnt_pipeline.goals.lattice import REGIONS, Candidates, goal_candidates
from dtnt_pipeline.goals.spacing import DEFAULT_SPACING_M
from dtnt_pipeline.hashing import stable_hash
from dtnt_pipeline.io.arrow import ragged, rows_to_table
from dtnt_pipeline.runner.errors_log import ErrorRecord, record_from_exception
from dtnt_pipeline.runner.execution import execution_field
from dtnt_pipeline.runner.manifest import manifest_hash
from dtnt_pipeline.runner.options import DEFAULTS, RunOptions
from dtnt_pipeline.runner.shards import SHARD_PATTERN, ShardOutput, ShardTask, StageResult
from dtnt_pipeline.runner.stage import StageRun, run_stage
from dtnt_pipeline.runner.stage_reader import StageView, read_shard
from dtnt_pipeline.schemas import goals as gs
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.vectors.window import WINDOW_MIN_M, half_width_m
from dtnt_pipeline.workdir import VECTORS, WorkDir

STAGE_DIR = gs.STAGE
UPSTREAM_DIR = vs.STAGE
INPUT_COLUMNS = [
    vs.SAMPLE_ID,
    vs.SCENARIO_ID,
    vs.MAP_VECTORS,
    vs.MAP_VECTOR_POLYLINE,
    vs.MAP_POLYLINE_KIND,
    vs.MAP_PARENT_POLYLINE,
    vs.TARGET_FUTURE,
    vs.TARGET_FUTURE_VALID,
]


@dataclass(frozen=True)
class GoalConfig:
    """Everything that decides the goals output (hashed into the manifest).

    spacing_m: lattice spacing (metres, > 0); radius_m: candidate distance to a centerline (metres, >= 0);
    region: "centerline" (the paper), "polygon" (inside lane polygons, centerline buffer for lanes without
    one) or "both" (union); shard_size: vectors shards per goals shard, always 1 (one goals shard per vectors
    shard, so their names match); max_candidates: the cap on a sample's lattice (goals.bounds; not hashed).
    """

    spacing_m: float = DEFAULT_SPACING_M
    radius_m: float = 3.0
    region: str = "centerline"
    shard_size: int = 1
    max_candidates: int = execution_field(MAX_CANDIDATES)  # a refusal bound (goals.bounds), not an output setting

    def __post_init__(self) -> None:
        check_fields(self)
        if self.region not in REGIONS:
            raise StageError(f"--region must be one of {', '.join(REGIONS)}, got {self.region!r}")
        if self.shard_size != 1:
            raise StageError("goals shards map one to one onto vectors shards: shard_size must be 1")


@dataclass(frozen=True)
class SampleInput:
    """The columns of one vectors row that the goals need (normalised frame, metres).

    map_vectors: (V, 5) float32; map_vector_polyline: (V,) int32; map_polyline_kind: (M,) int8;
    map_parent_polyline: (M,) int32; target_future: (T, 2) float64; target_future_valid: (T,) bool.
    """

    sample_id: str
    scenario_id: str
    map_vectors: np.ndarray
    map_vector_polyline: np.ndarray
    map_polyline_kind: np.ndarray
    map_parent_polyline: np.ndarray
    target_future: np.ndarray
    target_future_valid: np.ndarray


def iter_samples(table: pa.Table) -> Iterator[SampleInput]:
    """The rows of a vectors table (holding at least INPUT_COLUMNS) as SampleInput, in table order."""
    lists = {name: ragged(table[name]) for name in INPUT_COLUMNS[2:]}
    ids = table[vs.SAMPLE_ID].to_pylist()
    scenarios = table[vs.SCENARIO_ID].to_pylist()
    for row, (sid, scenario) in enumerate(zip(ids, scenarios, strict=True)):
        values = {name: vals[off[row] : off[row + 1]] for name, (off, vals) in lists.items()}
        yield SampleInput(sample_id=sid, scenario_id=scenario, **values)


def sample_lanes(sample: SampleInput, config: GoalConfig) -> LaneGeometry:
    """The lanes of a sample; InputError no_lanes without a centerline segment, non_finite for bad points."""
    lanes = lanes_from_map_vectors(
        sample.map_vectors,
        sample.map_vector_polyline,
        sample.map_polyline_kind,
        sample.map_parent_polyline,
        with_polygons=config.region != "centerline",
    )
    if not lanes.num_segments:
        raise InputError(
            "no_lanes",
            f"sample {sample.sample_id} has no lane centerline (a kind-0 map polyline "
            "with at least one vector) in its map window",
            scenario_id=sample.scenario_id,
        )
    if not (np.isfinite(lanes.segments).all() and np.isfinite(lanes.ring_points).all()):
        raise InputError(
            "non_finite",
            f"sample {sample.sample_id} has non-finite lane coordinates",
            scenario_id=sample.scenario_id,
        )
    return lanes


def sample_candidates(sample: SampleInput, config: GoalConfig) -> tuple[LaneGeometry, Candidates]:
    """Lanes and goal candidates of a sample; InputError no_goals when the region holds no lattice point."""
    lanes = sample_lanes(sample, config)
    points = np.concatenate([lanes.segments.reshape(-1, 2), lanes.ring_points.reshape(-1, 2)])
    cells = lane_box_cells(points, config.radius_m, config.spacing_m)
    if cells > config.max_candidates:
        raise InputError(
            "too_large",
            f"sample {sample.sample_id}: its lanes span {count_text(cells)} lattice cells of {config.spacing_m:g} m "
            f"(with the {config.radius_m:g} m radius), above the limit of {config.max_candidates:,} goal candidates "
            "(--max-candidates): use a coarser --spacing-m or raise --max-candidates",
            scenario_id=sample.scenario_id,
        )
    candidates = goal_candidates(lanes, config.spacing_m, config.radius_m, config.region)
    if not candidates.num:
        raise InputError(
            "no_goals",
            f"sample {sample.sample_id}: no {config.spacing_m:g} m lattice point "
            f"lies in the '{config.region}' region (radius {config.radius_m:g} m) of its "
            f"{len(np.unique(lanes.segment_lane))} lanes",
            scenario_id=sample.scenario_id,
        )
    return lanes, candidates


def sample_goals(sample: SampleInput, config: GoalConfig) -> dict[str, Any]:
    """The goals-table row (column name -> value) of one sample; raises InputError (no_lanes, no_goals)."""
    lanes, candidates = sample_candidates(sample, config)
    labels = sample_labels(
        candidates, lanes, sample.target_future, sample.target_future_valid, config.radius_m, config.region
    )
    cover_offsets, cover_lanes = covering_lanes(candidates, lanes, config.radius_m, config.region)
    return {
        gs.SAMPLE_ID: sample.sample_id,
        gs.NUM_GOALS: candidates.num,
        gs.GOALS: candidates.points_m.astype(np.float32),
        gs.GOAL_LANE: candidates.lane,
        gs.GOAL_COVER_COUNT: np.diff(cover_offsets).astype(np.int32),
        gs.GOAL_COVER_LANES: cover_lanes,
        gs.GOAL_LABEL: labels.goal_label,
        gs.GOAL_LABEL_DIST_M: labels.goal_label_dist_m,
        gs.LANE_LABEL: labels.lane_label,
        gs.LANE_LABEL_DIST_M: labels.lane_label_dist_m,
        gs.ENDPOINT_IN_REGION: labels.endpoint_in_region,
    }


def goals_table(table: pa.Table, config: GoalConfig, source: str) -> tuple[pa.Table, list[ErrorRecord]]:
    """Goals rows (gs.ARROW_SCHEMA) of a vectors table, in its row order, and the records of the samples
    dropped; source: the path named in the records."""
    rows: list[dict[str, Any]] = []
    errors: list[ErrorRecord] = []
    for sample in iter_samples(table):
        try:
            rows.append(sample_goals(sample, config))
        except Exception as exc:  # one bad sample must never stop the others
            errors.append(
                record_from_exception(
                    STAGE_DIR, source, exc, scenario_id=sample.scenario_id, sample_id=sample.sample_id
                )
            )
    return rows_to_table(rows, gs.ARROW_SCHEMA), errors


def upstream_dir(out_dir: str | Path) -> Path:
    """The vectors directory beside a goals directory."""
    return Path(out_dir).parent / UPSTREAM_DIR


def process_shard(task: ShardTask) -> ShardOutput:
    """Goals of the one vectors shard named by the task (top-level, so workers can pickle it)."""
    (unit,) = task.units
    path = upstream_dir(task.out_dir) / unit
    table = read_shard(path, INPUT_COLUMNS, command=VECTORS.command)  # verified by run_sample_goals (StageError)
    out, errors = goals_table(table, task.config, str(path))
    return ShardOutput(table=out, errors=errors, num_inputs=table.num_rows)


def vectors_units(vectors: StageView) -> list[str]:
    """The vectors shard names (those its manifest lists, verified), checked to be part-00000 .. part-{n-1} (so
    goals shard names match)."""
    names = [s.name for s in vectors.shards]
    vectors_dir = vectors.stage_dir
    expected = [SHARD_PATTERN.format(index=i) for i in range(len(names))]
    if names != expected:
        missing = sorted(set(expected) - set(names))[:3] or sorted(set(names) - set(expected))[:3]
        raise StageError(
            f"{vectors_dir} holds shards {names[0]} .. {names[-1]} with gaps ({', '.join(missing)} "
            "...): finish every preprocess shard first"
        )
    return names


def largest_window_m(vectors: StageView) -> float:
    """The largest map-window half-width (metres) of the stage's samples, from the rule its manifest records
    (vectors.window): the fixed --window-m, or the speed rule at the fastest target's speed."""
    rule = vectors.manifest.get("config", {})
    if rule.get("window_half_width_m") is not None or rule.get("window_horizon_s") is None:
        fixed = rule.get("window_half_width_m", rule.get("window_min_m"))
        return float(fixed if fixed is not None else WINDOW_MIN_M)
    speeds = vectors.read_table([vs.TARGET_SPEED_MPS]).column(vs.TARGET_SPEED_MPS).to_numpy()
    fastest = float(np.nanmax(speeds)) if len(speeds) and np.isfinite(speeds).any() else 0.0
    return half_width_m(fastest, float(rule["window_min_m"]), float(rule["window_horizon_s"]),
                        float(rule["window_margin_m"]))  # fmt: skip


def input_fingerprint(vectors_dir: Path, manifest: dict[str, Any], units: list[str]) -> str:
    """Hash of the vectors manifest and of the vectors shards' names and sizes."""
    sizes = [(u, (vectors_dir / u).stat().st_size) for u in units]
    return stable_hash([manifest_hash(manifest), sizes])


def run_sample_goals(
    config: GoalConfig,
    data_dir: Path,
    options: RunOptions = DEFAULTS,
) -> StageResult:
    """Run `dtnt sample-goals` on `data_dir/vectors/` into `data_dir/goals/` and return the counts.

    The result's num_inputs is the number of vectors rows read (samples), not of shards, so its error_rate is
    the share of samples skipped (each shard reports its row count as its inputs).
    """
    vectors_dir = WorkDir(data_dir).vectors
    vectors = VECTORS.open(vectors_dir, INPUT_COLUMNS)  # before --overwrite removes anything
    manifest = vectors.manifest
    units = vectors_units(vectors)
    check_window(config.spacing_m, config.radius_m, largest_window_m(vectors), config.max_candidates)
    run = StageRun(
        stage=gs.STAGE,
        schema_version=gs.SCHEMA_VERSION,
        out_dir=WorkDir(data_dir).goals,
        units=units,
        process=process_shard,
        config=config,
        schema=gs.ARROW_SCHEMA,
        shard_size=config.shard_size,
        input_fingerprint=input_fingerprint(vectors_dir, manifest, units),
        upstream={vs.STAGE: manifest_hash(manifest)},
        shard_index=options.shard_index,
        num_shards=options.num_shards,
    )
    return run_stage(run, options)
