"""Real Argoverse 1 work directories (vectors + goals) for the stage-1 tests, built once per session."""

from __future__ import annotations

from pathlib import Path

from dtnt_pipeline.goals.run import GoalConfig, run_sample_goals
from dtnt_pipeline.io.options import RunOptions
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir


def av1_work_dir(base: Path, av1_dir: Path, name: str, limit: int | None = None, shard_size: int = 8) -> Path:
    """BASE/NAME with vectors/ and goals/ of the first `limit` Argoverse 1 CSVs (all when None).

    Reused when it already exists (the session's tmp base is shared by the test modules).
    """
    work = base / name
    if (WorkDir(work).goals / "manifest.json").exists():
        return work
    csvs = sorted(av1_dir.rglob("*.csv"))[:limit]
    config = PreprocessConfig(
        format="argoverse1",
        inputs=tuple(str(p) for p in csvs),
        map_dir=str(av1_dir / "map_files"),
        shard_size=shard_size,
    )
    run_preprocess(config, work, RunOptions(progress=False))
    run_sample_goals(GoalConfig(), work, RunOptions(progress=False))
    return work
