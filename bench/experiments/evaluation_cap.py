"""How many evaluations `--max-evals` really runs, and what the cap costs in quality (issue 25 part 4).

    python -m bench.experiments.evaluation_cap [--count 40] [--seed 0] [--heatmaps DIR]

On synthetic heatmaps (bench/common.py; or real ones from `dtnt pseudo-label`'s WORK/heatmaps with --heatmaps):
the default optimiser (MR objective) at max_evals 6,000 and `optimize.refine_goal_set` (the refined head choice)
from a random start at max_evals 6,000 and 20,000. Prints per setting the largest and the median counted
evaluations, the mean expected miss rate on the heatmap and the CPU ms per sample. Run it with another checkout's
`src` on PYTHONPATH to compare before / after (docs/benchmarks.md, issue 25).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bench.common import read_heatmaps, synthetic_heatmaps
from dtnt_pipeline.optimize.api import optimize_goal_set, refine_goal_set


def measure(heatmaps: list[tuple[str, np.ndarray, np.ndarray]], seed: int) -> list[dict[str, float | str]]:
    """One row per setting: evaluations (max, median), mean E[MR], CPU ms per sample."""
    rng = np.random.default_rng(seed)
    starts = [rng.uniform(-10, 10, (6, 2)) + goals.mean(axis=0) for _, goals, _ in heatmaps]
    settings = [("optimiser, max_evals 6,000", lambda g, p, s: optimize_goal_set(g, p, time_ms=None, max_evals=6000)),
                ("refined, max_evals 6,000", lambda g, p, s: refine_goal_set(s, g, p, max_evals=6000)),
                ("refined, max_evals 20,000", lambda g, p, s: refine_goal_set(s, g, p, max_evals=20_000))]  # fmt: skip
    rows: list[dict[str, float | str]] = []
    for name, run in settings:
        _, g0, p0 = heatmaps[0]
        run(g0, p0, starts[0])  # compile outside the timing
        t0 = time.process_time()
        results = [run(g, p, s) for (_, g, p), s in zip(heatmaps, starts, strict=True)]
        cpu_ms = 1000 * (time.process_time() - t0) / len(heatmaps)
        evals = np.array([r.evaluations for r in results])
        rows.append({"setting": name, "max_evals_counted": int(evals.max()), "median_evals": float(np.median(evals)),
                     "mean_expected_MR": float(np.mean([r.expected_miss_rate for r in results])),
                     "cpu_ms": cpu_ms})  # fmt: skip
    return rows


def main() -> None:
    """Print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--heatmaps", type=Path, default=None, help="WORK/heatmaps of `dtnt pseudo-label` instead.")
    args = p.parse_args()
    heatmaps = read_heatmaps(args.heatmaps, args.count) if args.heatmaps else synthetic_heatmaps(args.count, args.seed)
    print("| setting | counted evaluations, max / median | mean E[MR] | CPU ms / sample |\n|---|---|---|---|")
    for r in measure(heatmaps, args.seed):
        print(f"| {r['setting']} | {r['max_evals_counted']:,} / {r['median_evals']:,.0f} | "
              f"{100 * float(r['mean_expected_MR']):.2f}% | {float(r['cpu_ms']):.1f} |")  # fmt: skip


if __name__ == "__main__":
    main()
