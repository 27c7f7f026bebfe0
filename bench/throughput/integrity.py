"""What the stage integrity checks cost (issue 24 part 1), beside the stages they guard.

Makes a synthetic Argoverse 1 work directory (`--scenarios` scenarios), then times: preprocess and sample-goals
(whose shard writer hashes every byte while writing), the SHA-256 of their shards alone (the hashing part of the
write), `open_stage` with and without the content hash (what every consumer pays when it opens a stage), and a
resume of each stage (every shard reused after its stamp, record and hash are checked).

    python -m bench.throughput.integrity --scenarios 200 --out /tmp/integrity
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dtnt_pipeline.goals.run import GoalConfig, run_sample_goals
from dtnt_pipeline.io.integrity import file_content_hash
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.synth.run import SynthConfig, run_synth
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import GOALS, VECTORS, WorkDir

QUIET = RunOptions(progress=False)


def _best(fn: Callable[[], Any], repeat: int) -> float:
    """The fastest of `repeat` timed calls, seconds."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    """Print one JSON object of timings (seconds) and sizes."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scenarios", type=int, default=200)
    parser.add_argument("--out", type=Path, default=Path("/tmp/dtnt-integrity"))
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)
    raw, work = args.out / "raw", args.out / "work"
    run_synth(SynthConfig(format="argoverse1", num_scenarios=args.scenarios, out_dir=str(raw), seed=0))
    config = PreprocessConfig("argoverse1", (str(raw / "data"),), map_dir=str(raw / "map_files"), shard_size=64)
    start = time.perf_counter()
    run_preprocess(config, work, QUIET)
    preprocess_s = time.perf_counter() - start
    start = time.perf_counter()
    run_sample_goals(GoalConfig(), work, QUIET)
    goals_s = time.perf_counter() - start
    out: dict[str, Any] = {"scenarios": args.scenarios, "preprocess_s": preprocess_s, "sample_goals_s": goals_s}
    for stage, folder in ((VECTORS, WorkDir(work).vectors), (GOALS, WorkDir(work).goals)):
        shards = sorted(folder.glob("part-*.parquet"))
        out[f"{stage.name}_bytes"] = sum(p.stat().st_size for p in shards)
        out[f"{stage.name}_hash_s"] = _best(lambda s=shards: [file_content_hash(p) for p in s], args.repeat)
        out[f"{stage.name}_open_s"] = _best(lambda f=folder, s=stage: s.open(f, verify_hash=False), args.repeat)
        out[f"{stage.name}_open_hash_s"] = _best(lambda f=folder, s=stage: s.open(f), args.repeat)
    out["preprocess_resume_s"] = _best(lambda: run_preprocess(config, work, QUIET), args.repeat)
    out["sample_goals_resume_s"] = _best(lambda: run_sample_goals(GoalConfig(), work, QUIET), args.repeat)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
