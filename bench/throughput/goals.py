"""Dense-goal throughput: candidates/s and samples/s per core on the real Argoverse 1 samples.

Usage: python -m bench.throughput.goals [--real-samples ../shared/real_samples] [--rounds 5] [--repeat 5]

Preprocesses the real samples once into a temporary directory, then runs the goal computation in this one
process (one core) many times. Figures per round = samples / CPU seconds (time.process_time, robust to other
jobs on a shared machine) and / wall seconds; the best and median rounds are reported. Also times two shapely
alternatives on the same lanes (the choice was made by measuring) and the polygon region on lanes given
synthetic +/-1.75 m boundaries and on the real Argoverse 2 sample (real boundaries), and reports the share of
endpoints within 3 m of a centerline. Figures go to docs/bench/goals.md by hand.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import shapely

from bench.common import REPO, measured
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.lane_geometry import lanes_from_map_vectors, vector_polyline_points
from dtnt_pipeline.goals.lattice import goal_candidates
from dtnt_pipeline.goals.run import GoalConfig, SampleInput, goals_table, iter_samples, sample_goals
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir


def default_real_samples() -> Path:
    """The nearest shared/real_samples above this file (as tests/conftest.py finds it)."""
    here = REPO
    for base in [here, *here.parents]:
        if (base / "shared" / "real_samples").is_dir():
            return base / "shared" / "real_samples"
    return here / "shared" / "real_samples"


def load_samples(real: Path, fmt: str = "argoverse1") -> tuple[pa.Table, list[SampleInput]]:
    """Preprocess real samples (argoverse1 under real/argoverse1, or argoverse2 from `real` itself) into a
    temporary directory; their vectors table and samples."""
    with tempfile.TemporaryDirectory() as tmp:
        if fmt == "argoverse1":
            av1 = real / "argoverse1"
            config = PreprocessConfig(format=fmt, inputs=(str(av1),), map_dir=str(av1 / "map_files"))
        else:
            config = PreprocessConfig(format=fmt, inputs=(str(real),))
        try:
            run_preprocess(config, Path(tmp), RunOptions(progress=False))
        except StageError as exc:
            raise SystemExit(f"bench: goals: {exc}") from exc
        table = read_table(WorkDir(tmp).vectors)
    samples = list(iter_samples(table))
    if not samples:
        raise SystemExit(f"bench: goals: no {fmt} sample preprocessed from {real}")
    return table, samples


def report_av2(av2_dir: Path, rounds: int, repeat: int) -> None:
    """The three regions on the real Argoverse 2 sample (lanes given with real boundaries), when present."""
    if not av2_dir.is_dir():
        print(f"argoverse2: no sample under {av2_dir}")
        return
    _, samples = load_samples(av2_dir, "argoverse2")
    for region in ("centerline", "polygon", "both"):
        config = GoalConfig(region=region)
        name = f"Argoverse 2 real sample, sample_goals, --region {region}"
        print(rate_line(name, time_rounds(full_rows(samples, config, repeat), rounds), len(samples) * repeat))


def time_rounds(fn: Callable[[], int], rounds: int) -> list[tuple[float, float, int]]:
    """(cpu_s, wall_s, items) of each round of fn (which returns the number of items it processed)."""
    fn()  # warm-up
    out = []
    for _ in range(rounds):
        cpu, wall = time.process_time(), time.perf_counter()
        items = fn()
        out.append((time.process_time() - cpu, time.perf_counter() - wall, items))
    return out


def rate_line(name: str, rounds: list[tuple[float, float, int]], samples: int) -> str:
    """A markdown table row: samples/s (CPU best, CPU median, wall median), ms/sample, candidates/s."""
    cpu = [measured(f"goals: {name} (CPU)", samples * (n > 0), c) for c, _, n in rounds]
    wall = [measured(f"goals: {name}", samples, w) for _, w, _ in rounds]
    cand = [measured(f"goals: {name}, candidates", n, c) for c, _, n in rounds]
    return (
        f"| {name} | {max(cpu):.0f} | {statistics.median(cpu):.0f} | {statistics.median(wall):.0f} | "
        f"{1e3 / statistics.median(cpu):.2f} | {statistics.median(cand) / 1e6:.2f} |"
    )


def candidates_only(samples: list[SampleInput], config: GoalConfig, repeat: int) -> Callable[[], int]:
    """Lanes + candidates of every sample, `repeat` times; returns the number of candidates."""

    def run() -> int:
        total = 0
        for _ in range(repeat):
            for s in samples:
                lanes = lanes_from_map_vectors(
                    s.map_vectors,
                    s.map_vector_polyline,
                    s.map_polyline_kind,
                    s.map_parent_polyline,
                    with_polygons=config.region != "centerline",
                )
                total += goal_candidates(lanes, config.spacing_m, config.radius_m, config.region).num
        return total

    return run


def full_rows(samples: list[SampleInput], config: GoalConfig, repeat: int) -> Callable[[], int]:
    """sample_goals (candidates + labels + row dict) of every sample, `repeat` times."""

    def run() -> int:
        return sum(sample_goals(s, config)["num_goals"] for _ in range(repeat) for s in samples)

    return run


def whole_table(table: pa.Table, config: GoalConfig, repeat: int) -> Callable[[], int]:
    """goals_table (what a worker runs on a shard, Arrow in and out, no file I/O), `repeat` times."""

    def run() -> int:
        total = 0
        for _ in range(repeat):
            out, errors = goals_table(table, config, "bench")
            assert not errors, errors[:2]
            total += sum(out["num_goals"].to_pylist())
        return total

    return run


def _lines(s: SampleInput) -> np.ndarray:
    points, offsets = vector_polyline_points(s.map_vectors, s.map_vector_polyline, len(s.map_polyline_kind))
    lanes = [i for i in np.flatnonzero(s.map_polyline_kind == 0) if offsets[i + 1] - offsets[i] >= 2]
    return np.array([shapely.LineString(points[offsets[i] : offsets[i + 1]]) for i in lanes])


def _bbox_lattice(lines: np.ndarray, spacing: float, radius: float) -> np.ndarray:
    lo, hi = shapely.total_bounds(lines)[:2] - radius, shapely.total_bounds(lines)[2:] + radius
    ii, jj = np.meshgrid(
        np.arange(np.ceil(lo[0] / spacing), np.floor(hi[0] / spacing) + 1),
        np.arange(np.ceil(lo[1] / spacing), np.floor(hi[1] / spacing) + 1),
    )
    return np.column_stack([ii.ravel(), jj.ravel()]) * spacing


def shapely_strtree(
    samples: list[SampleInput], repeat: int, spacing: float = 1.0, radius: float = 3.0
) -> Callable[[], int]:
    """Exact alternative: STRtree dwithin query of the bounding-box lattice, then query_nearest for the lane."""
    lines = [_lines(s) for s in samples]

    def run() -> int:
        total = 0
        for _ in range(repeat):
            for geoms in lines:
                tree = shapely.STRtree(geoms)
                points = shapely.points(_bbox_lattice(geoms, spacing, radius))
                hit = np.unique(tree.query(points, predicate="dwithin", distance=radius)[0])
                tree.query_nearest(points[hit], all_matches=False)
                total += len(hit)
        return total

    return run


def shapely_buffer(
    samples: list[SampleInput], repeat: int, spacing: float = 1.0, radius: float = 3.0
) -> Callable[[], int]:
    """Approximate alternative (polygonal round caps): union buffer, prepared, contains_xy; no lane."""
    lines = [_lines(s) for s in samples]

    def run() -> int:
        total = 0
        for _ in range(repeat):
            for geoms in lines:
                region = shapely.buffer(shapely.multilinestrings(geoms), radius)
                shapely.prepare(region)
                xy = _bbox_lattice(geoms, spacing, radius)
                total += int(shapely.intersects_xy(region, xy[:, 0], xy[:, 1]).sum())
        return total

    return run


def with_boundaries(sample: SampleInput, half_width_m: float = 1.75) -> SampleInput:
    """The sample with synthetic left/right boundaries (kinds 1/2, parent = lane) at +/- half_width_m."""
    kinds, owner = sample.map_polyline_kind, sample.map_vector_polyline
    vec = sample.map_vectors.astype(np.float64)
    lane_vec = kinds[owner] == 0
    d = vec[:, 2:4] - vec[:, 0:2]
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    extra_v, extra_o = [], []
    for side, sign in ((1, 1.0), (2, -1.0)):
        shifted = vec[lane_vec].copy()
        shifted[:, 0:4] += sign * half_width_m * np.tile(normal[lane_vec], 2)
        extra_v.append(shifted)
        extra_o.append(owner[lane_vec] + side * len(kinds))
    num = len(kinds)
    return replace(
        sample,
        map_vectors=np.concatenate([vec, *extra_v]).astype(np.float32),
        map_vector_polyline=np.concatenate([owner, *extra_o]).astype(np.int32),
        map_polyline_kind=np.concatenate([kinds, np.full(num, 1, np.int8), np.full(num, 2, np.int8)]),
        map_parent_polyline=np.concatenate([sample.map_parent_polyline, np.arange(num), np.arange(num)]).astype(
            np.int32
        ),
    )


def endpoint_share(table: pa.Table) -> tuple[float, int, float]:
    """Share of endpoints within 3 m of a centerline, the number of samples and the mean nearest-goal distance."""
    out, _ = goals_table(table, GoalConfig(), "bench")
    inside = np.asarray(out["endpoint_in_region"].to_pylist())
    return float(inside.mean()), out.num_rows, float(np.mean(out["goal_label_dist_m"].to_pylist()))


def report(table: pa.Table, samples: list[SampleInput], rounds: int, repeat: int) -> None:
    """Print the Argoverse 1 figures as markdown table rows."""
    n = len(samples) * repeat
    boundary_samples = [with_boundaries(s) for s in samples]
    rows = [
        ("candidates only, centerline, 1 m / 3 m", candidates_only(samples, GoalConfig(), repeat)),
        ("sample_goals (candidates + labels + row), default", full_rows(samples, GoalConfig(), repeat)),
        ("goals_table (shard function, Arrow in/out), default", whole_table(table, GoalConfig(), repeat)),
        ("candidates only, centerline, 0.5 m / 3 m", candidates_only(samples, GoalConfig(spacing_m=0.5), repeat)),
        (
            "sample_goals, --region polygon, synthetic boundaries",
            full_rows(boundary_samples, GoalConfig(region="polygon"), repeat),
        ),
        (
            "sample_goals, --region both, synthetic boundaries",
            full_rows(boundary_samples, GoalConfig(region="both"), repeat),
        ),
        ("alternative: shapely STRtree dwithin + query_nearest (exact)", shapely_strtree(samples, repeat)),
        (
            "alternative: shapely buffer + prepared intersects_xy (approximate, no lane)",
            shapely_buffer(samples, repeat),
        ),
    ]
    lines = [
        "| computation | samples/s per core (CPU, best) | (CPU, median) | (wall, median) | "
        "ms/sample (CPU, median) | M candidates/s (CPU, median) |",
        "|---|---|---|---|---|---|",
    ]
    for name, fn in rows:
        lines.append(rate_line(name, time_rounds(fn, rounds), n))
        print(lines[-1], flush=True)
    return lines


def main() -> None:
    """Parse arguments, print the figures and optionally write them to a markdown file."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--real-samples", type=Path, default=default_real_samples())
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    table, samples = load_samples(args.real_samples)
    share, num, mean_dist = endpoint_share(table)
    cands = [sample_goals(s, GoalConfig())["num_goals"] for s in samples]
    head = [
        f"{len(samples)} real Argoverse 1 samples, {np.mean(cands):.0f} candidates per sample on average "
        f"(min {min(cands)}, max {max(cands)}), {np.mean([len(s.map_vectors) for s in samples]):.0f} map "
        f"vectors per sample; {args.rounds} rounds of {args.repeat} passes.",
        f"Endpoints within 3 m of a centerline: {share:.1%} of {num} ({mean_dist:.3f} m mean distance from the "
        "endpoint to its nearest goal).",
        f"Load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; Python "
        f"{platform.python_version()}, numpy {np.__version__}, shapely {shapely.__version__}.",
    ]
    print("\n".join(head))
    report(table, samples, args.rounds, args.repeat)
    report_av2(args.real_samples / "argoverse2", args.rounds, args.repeat * 20)


if __name__ == "__main__":
    main()
