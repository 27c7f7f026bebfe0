"""Helpers shared by the benchmarks: the repository paths, synthetic goal heatmaps, copies of stage shards.

Synthetic goal heatmaps (the optimiser and set-predictor benchmarks): mixtures of elongated blobs along curved lanes.

A sample: 2 to 4 lanes leaving the origin heading +y (straight, turning, drifting), each 40-70 m long;
goal candidates on a 1 m lattice within 3 m of a lane; 1 to 6 Gaussian modes centred on lanes and
elongated along them; logits = log(density) + noise, softmax with a random temperature.
Also a reader for real heatmaps: parquet files with list columns `goals` ([x, y] per goal) and `probs`.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from dtnt_pipeline.io.naming import MANIFEST_FILE
from dtnt_pipeline.runner.manifest import manifest_hash
from dtnt_pipeline.workdir import GOALS, VECTORS

REPO = Path(__file__).resolve().parents[1]  # the repository root


def _lane(rng: np.random.Generator) -> np.ndarray:
    """(L, 2) centreline points every 0.5 m: heading +y, curvature and a slow drift, random length."""
    length = rng.uniform(40.0, 70.0)
    s = np.arange(0.0, length, 0.5)
    start_turn = rng.uniform(0.0, 25.0)
    curvature = rng.choice([0.0, rng.uniform(-0.08, 0.08)], p=[0.35, 0.65])
    heading = np.pi / 2 + curvature * np.clip(s - start_turn, 0.0, 25.0) + rng.normal(0, 0.02)
    step = np.stack([np.cos(heading), np.sin(heading)], axis=1) * 0.5
    offset = np.array([rng.choice([-3.5, 0.0, 0.0, 3.5]), 0.0])
    return offset + np.cumsum(step, axis=0) - step[0]


def _lattice(lanes: list[np.ndarray], radius_m: float = 3.0) -> np.ndarray:
    """(N, 2) 1 m lattice points within radius_m of any lane point."""
    allp = np.concatenate(lanes)
    lo = np.floor(allp.min(axis=0) - radius_m)
    hi = np.ceil(allp.max(axis=0) + radius_m)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    near = np.zeros(grid.shape[0], dtype=bool)
    for p in allp[::2]:
        near |= ((grid - p) ** 2).sum(axis=1) <= radius_m**2
    return grid[near]


def _mode_density(grid: np.ndarray, lane: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Density (N,) of one blob on `lane`, elongated along the lane tangent."""
    at = rng.integers(len(lane) // 4, len(lane) - 1)
    tangent = lane[at + 1] - lane[at]
    tangent /= np.linalg.norm(tangent)
    normal = np.array([-tangent[1], tangent[0]])
    centre = lane[at] + normal * rng.normal(0.0, 0.4)
    sig_long, sig_lat = rng.uniform(1.0, 6.0), rng.uniform(0.4, 1.5)
    rel = grid - centre
    u, v = rel @ tangent, rel @ normal
    return np.exp(-0.5 * ((u / sig_long) ** 2 + (v / sig_lat) ** 2)) / (sig_long * sig_lat)


def synthetic_heatmap(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One synthetic heatmap: goals (N, 2) metres on a 1 m lattice, probs (N,) summing to 1."""
    lanes = [_lane(rng) for _ in range(rng.integers(2, 5))]
    grid = _lattice(lanes)
    n_modes = int(rng.integers(1, 7))
    pis = rng.dirichlet(np.full(n_modes, 1.5))
    density = sum(pi * _mode_density(grid, lanes[int(rng.integers(len(lanes)))], rng) for pi in pis)  # type: ignore[misc]
    logits = np.log(np.asarray(density) + 1e-9) + rng.normal(0.0, 0.3, size=grid.shape[0])
    logits /= rng.uniform(0.7, 1.5)
    probs = np.exp(logits - logits.max())
    return grid.astype(np.float64), probs / probs.sum()


def synthetic_heatmaps(count: int, seed: int = 0) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """`count` synthetic heatmaps named synth-000..., reproducible from `seed`."""
    rng = np.random.default_rng(seed)
    return [(f"synth-{i:03d}", *synthetic_heatmap(rng)) for i in range(count)]


def read_heatmaps(directory: Path, limit: int | None = None) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Heatmaps from every *.parquet under `directory` (columns goals: list of [x, y], probs: list)."""
    import pyarrow.parquet as pq

    out: list[tuple[str, np.ndarray, np.ndarray]] = []
    for path in sorted(Path(directory).rglob("*.parquet")):
        table = pq.read_table(path, columns=["goals", "probs"]).to_pydict()
        for row, (goals, probs) in enumerate(zip(table["goals"], table["probs"], strict=True)):
            out.append((f"{path.stem}-{row}", np.asarray(goals, dtype=np.float64).reshape(-1, 2),
                        np.asarray(probs, dtype=np.float64)))  # fmt: skip
            if limit is not None and len(out) >= limit:
                return out
    return out


def copy_shards(data: Path, copies: int, work: Path) -> Path:
    """WORK with `copies` copies of DATA's vectors and goals shards (samples repeat). The manifests list every
    copy (the same record under its new name; consumers read only listed shards) and goals names the copied
    vectors manifest as its upstream."""
    upstream: dict[str, str] = {}
    for stage in (VECTORS.name, GOALS.name):
        (work / stage).mkdir(parents=True)
        manifest = json.loads((data / stage / MANIFEST_FILE).read_text())
        entries = []
        for i in range(copies):
            for j, entry in enumerate(manifest["shards"]):
                name = f"part-{i * len(manifest['shards']) + j:05d}.parquet"
                shutil.copy(data / stage / entry["name"], work / stage / name)
                entries.append({**entry, "name": name})
        counts = {k: v * copies for k, v in manifest.get("counts", {}).items()}
        manifest = {**manifest, "shards": entries, "counts": counts}
        manifest["upstream"] = {**manifest.get("upstream", {}), **upstream}
        (work / stage / MANIFEST_FILE).write_text(json.dumps(manifest))
        upstream = {VECTORS.name: manifest_hash(manifest)}
    return work


def default_real_samples() -> Path:
    """The nearest shared/real_samples above the repository (as tests/conftest.py finds it)."""
    for base in [REPO, *REPO.parents]:
        if (base / "shared" / "real_samples").is_dir():
            return base / "shared" / "real_samples"
    return REPO / "shared" / "real_samples"


def oracle_goal_sets(draws: list[np.ndarray], time_ms: float, k: int = 6) -> np.ndarray:
    """(B, k, 2) the optimiser's goals on each sample's truth draws themselves (equal weights, no sub-goals):
    the best any k goals do on the true distribution, as quality.py and synth_oracle.py report it."""
    from dtnt_pipeline.optimize.api import optimize_goal_set

    return np.stack([
        optimize_goal_set(d, np.full(len(d), 1.0 / len(d)), k=k, time_ms=time_ms, min_prob=0.0, subdivide=1).goals
        for d in draws
    ])  # fmt: skip


def measured(what: str, count: float, seconds: float) -> float:
    """count / seconds for a figure of `what`; exits non-zero (a message naming `what`) when the bench measured no
    work: no items processed (e.g. no inputs, or a lazy result timed without being consumed) or no time spent."""
    if not (count > 0 and seconds > 0 and np.isfinite(count) and np.isfinite(seconds)):
        raise SystemExit(
            f"bench: {what}: measured no work ({count} items in {seconds:.3g} s): check the inputs and that the "
            "timed call consumes what it returns"
        )
    return count / seconds


def consume_rows(output: object) -> int:
    """Rows of a stage's shard function output (io ShardOutput: `table`, and `batches` when the rows stream): the
    streamed batches are read here, so the work they hold is done inside the caller's timing."""
    rows = int(output.table.num_rows)  # type: ignore[attr-defined]
    for batch in getattr(output, "batches", None) or ():
        rows += int(batch.num_rows)
    return rows
