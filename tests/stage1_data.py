"""Real Argoverse 1 work directories (vectors + goals) for the stage-1 tests, built once per session."""

from __future__ import annotations

from pathlib import Path

from dtnt_pipeline.goals.run import GoalConfig, sample_goals_stage
from dtnt_pipeline.vectors.run import PreprocessConfig, preprocess


def av1_work_dir(base: Path, av1_dir: Path, name: str, limit: int | None = None, shard_size: int = 8) -> Path:
    """BASE/NAME with vectors/ and goals/ of the first `limit` Argoverse 1 CSVs (all when None).

    Reused when it already exists (the session's tmp base is shared by the test modules).
    """
    work = base / name
    if (work / "goals" / "_manifest.json").exists():
        return work
    csvs = sorted(av1_dir.rglob("*.csv"))[:limit]
    config = PreprocessConfig(
        format="argoverse1",
        inputs=tuple(str(p) for p in csvs),
        map_dir=str(av1_dir / "map_files"),
        shard_size=shard_size,
    )
    preprocess(config, work, progress=False)
    sample_goals_stage(GoalConfig(), work, progress=False)
    return work
