"""Benchmark of the goal-set optimisers against the exact miss-rate optimum (one core, wall clock).

    taskset -c 0 python -m bench.throughput.optimizer [--count 60] [--heatmaps DIR] [--out docs/bench/optimizer.md]

Heatmaps: `--count` synthetic mixtures (bench/common.py) plus, with `--heatmaps DIR`, every row of the
parquet files under DIR (columns goals: list of [x, y], probs). Reference: the MILP optimum of the hit rate
with goals on the sub-goal points (`dtnt_pipeline.optimize.exact`). Gap = optimum hit rate - method hit
rate, in percentage points (negative: a continuous method beat the discrete optimum). No heatmap, or an
optimisation that made no evaluation (or took no time), exits non-zero.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.common import measured, read_heatmaps, synthetic_heatmaps
from dtnt_pipeline.optimize.api import optimize_goal_set
from dtnt_pipeline.optimize.exact import exact_miss_optimum
from dtnt_pipeline.optimize.objective import prepare_heatmap

PAPER_MS = 800.0  # 8 restarts x 100 ms


@dataclass
class Runs:
    """Per-heatmap numbers of one (method, objective, budget) configuration."""

    values: list[float] = field(default_factory=list)
    evals_per_s: list[float] = field(default_factory=list)
    elapsed_ms: list[float] = field(default_factory=list)


def _warm_up() -> None:
    """Compile (or load) every numba kernel before anything is timed."""
    g = np.stack(np.meshgrid(np.arange(8.0), np.arange(3.0)), axis=-1).reshape(-1, 2)
    p = np.exp(-((g[:, 0] - 3) ** 2) / 4)
    for method in ("default", "hill-climb"):
        for mr in (1.0, 0.0, 0.5):
            optimize_goal_set(g, p, k=3, mr_weight=mr, time_ms=2.0, method=method)
    exact_miss_optimum(*prepare_heatmap(g, p), 3)


def _run(runs: dict, key: tuple, goals, probs, *, mr: float, ms: float, method: str, seed: int) -> float:  # type: ignore[no-untyped-def]
    """One optimisation; its hit rate (%) or cost, rate and time appended to runs[key]."""
    res = optimize_goal_set(goals, probs, mr_weight=mr, time_ms=ms, method=method, seed=seed)
    value = res.expected_hit_rate * 100 if mr == 1.0 else res.expected_cost
    r = runs.setdefault(key, Runs())
    r.values.append(value)
    r.evals_per_s.append(measured(f"optimizer {method}, {ms:g} ms", res.evaluations, res.elapsed_ms / 1000))
    r.elapsed_ms.append(res.elapsed_ms)
    return value


def run_all(heatmaps: list, budgets: list[float], milp_limit_s: float, seed: int) -> dict:  # type: ignore[type-arg]
    """Every configuration on every heatmap; returns the raw numbers."""
    runs: dict = {}
    optimum, proven, milp_s, sizes = [], [], [], []
    for n, (name, goals, probs) in enumerate(heatmaps):
        points, weights = prepare_heatmap(goals, probs)
        ex = exact_miss_optimum(points, weights, 6, time_limit_s=milp_limit_s)
        optimum.append(ex.hit_rate * 100)
        proven.append(ex.optimal)
        milp_s.append(ex.elapsed_s)
        sizes.append(points.shape[0])
        for mr in (1.0, 0.0, 0.5):
            for method in ("hill-climb", "default"):
                for ms in [*budgets, PAPER_MS] if method == "hill-climb" else budgets:
                    _run(runs, (mr, method, ms), goals, probs, mr=mr, ms=ms, method=method, seed=seed)
        print(f"{n + 1}/{len(heatmaps)} {name}: M={points.shape[0]} optimum {optimum[-1]:.3f}%", flush=True)
    return {"runs": runs, "optimum": optimum, "proven": proven, "milp_s": milp_s, "sizes": sizes}


def _fmt(x: float, digits: int = 3) -> str:
    """x with `digits` decimals."""
    return f"{x:.{digits}f}"


def miss_table(data: dict, budgets: list[float]) -> list[str]:  # type: ignore[type-arg]
    """Markdown rows: gap to the optimum (mean, p95), share at/above the optimum, evaluations per second."""
    opt = np.asarray(data["optimum"])
    lines = [
        "| method | budget (ms) | mean gap (pp) | p95 gap (pp) | max gap (pp) | mean hit rate (%) "
        "| goal sets / s | mean time (ms) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for method in ("hill-climb", "default"):
        for ms in [*budgets, PAPER_MS] if method == "hill-climb" else budgets:
            r = data["runs"][(1.0, method, ms)]
            gap = opt - np.asarray(r.values)
            cells = [_fmt(gap.mean()), _fmt(np.percentile(gap, 95)), _fmt(gap.max()), _fmt(np.mean(r.values))]
            rate, took = f"{np.mean(r.evals_per_s):,.0f}", _fmt(np.mean(r.elapsed_ms), 1)
            lines.append(f"| {method} | {ms:g} | {' | '.join(cells)} | {rate} | {took} |")
    return lines


def cost_table(data: dict, budgets: list[float], mr: float, label: str) -> list[str]:  # type: ignore[type-arg]
    """Markdown rows of the mean expected cost for another objective, against the paper's hill climb."""
    ref = np.asarray(data["runs"][(mr, "hill-climb", PAPER_MS)].values)
    lines = [
        f"| method | budget (ms) | mean {label} | mean change vs hill-climb 800 ms | heatmaps no worse |",
        "|---|---|---|---|---|",
    ]
    for method in ("hill-climb", "default"):
        for ms in [*budgets, PAPER_MS] if method == "hill-climb" else budgets:
            v = np.asarray(data["runs"][(mr, method, ms)].values)
            lines.append(
                f"| {method} | {ms:g} | {_fmt(v.mean(), 4)} | {_fmt((v - ref).mean(), 4)} "
                f"| {np.mean(v <= ref + 1e-9) * 100:.0f}% |"
            )
    return lines


def targets(data: dict) -> list[tuple[str, bool, str]]:  # type: ignore[type-arg]
    """The issue's targets for method="default" at 20 ms: (name, met, the measured numbers)."""
    opt = np.asarray(data["optimum"])
    d20 = np.asarray(data["runs"][(1.0, "default", 20.0)].values)
    hc = np.asarray(data["runs"][(1.0, "hill-climb", PAPER_MS)].values)
    gap = opt - d20
    as_good = np.mean(d20 >= hc - 1e-9) * 100
    f20 = np.asarray(data["runs"][(0.0, "default", 20.0)].values)
    fhc = np.asarray(data["runs"][(0.0, "hill-climb", PAPER_MS)].values)
    return [
        ("mean gap at 20 ms <= 0.2 pp", gap.mean() <= 0.2, f"{gap.mean():.3f} pp"),
        ("p95 gap at 20 ms <= 1 pp", np.percentile(gap, 95) <= 1.0, f"{np.percentile(gap, 95):.3f} pp"),
        ("hit rate >= hill-climb 800 ms on >= 90% of heatmaps", as_good >= 90, f"{as_good:.0f}%"),
        ("mean minFDE at 20 ms <= hill-climb 800 ms", f20.mean() <= fhc.mean(),
         f"{f20.mean():.4f} m vs {fhc.mean():.4f} m; no worse on {np.mean(f20 <= fhc + 1e-9) * 100:.0f}%"),
    ]  # fmt: skip


def report(data: dict, budgets: list[float], args: argparse.Namespace, source: str) -> str:  # type: ignore[type-arg]
    """The Markdown page."""
    sizes = np.asarray(data["sizes"])
    head = [
        "# Goal-set optimiser benchmark",
        "",
        f"Generated by `python -m bench.throughput.optimizer {' '.join(sys.argv[1:])}` ({source}); pin it to one core "
        "(`taskset -c 0`).",
        f"{len(sizes)} heatmaps, k = 6, miss threshold 2 m, min_prob 1e-3, 3x3 sub-goals: "
        f"M = {int(np.median(sizes))} points median ({sizes.min()}-{sizes.max()}). One core, wall clock "
        "per sample (heatmap preparation included); hill-climb splits its budget over 8 restarts.",
        f"Reference: MILP optimum over the sub-goal points, proven optimal on {sum(data['proven'])}/"
        f"{len(sizes)} (median {np.median(data['milp_s']):.2f} s, max {max(data['milp_s']):.1f} s).",
        "",
        "## Miss rate (mr_weight = 1): gap to the optimum hit rate",
        "",
        *miss_table(data, budgets),
        "",
        "## minFDE (mr_weight = 0): expected minFDE (m)",
        "",
        *cost_table(data, budgets, 0.0, "E[minFDE] (m)"),
        "",
        "## Mixed (mr_weight = 0.5): expected cost",
        "",
        *cost_table(data, budgets, 0.5, "cost"),
        "",
        "## Targets (method=default, 20 ms)",
        "",
        "| target | met | measured |",
        "|---|---|---|",
        *[f"| {n} | {'yes' if ok else 'NO'} | {m} |" for n, ok, m in targets(data)],
        "",
    ]
    return "\n".join(head)


def main() -> None:
    """Command line."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=60, help="synthetic heatmaps")
    ap.add_argument("--seed", type=int, default=0, help="heatmap generator seed (optimiser seed too)")
    ap.add_argument("--heatmaps", type=Path, default=None, help="directory of heatmap parquet files")
    ap.add_argument("--limit", type=int, default=None, help="at most this many heatmaps from --heatmaps")
    ap.add_argument("--budgets", default="5,20,100", help="budgets in ms, comma-separated")
    ap.add_argument("--milp-time-limit", type=float, default=120.0, help="seconds per MILP")
    ap.add_argument("--out", type=Path, default=None, help="write the Markdown report here")
    ap.add_argument("--json", type=Path, default=None, help="write the raw numbers here")
    args = ap.parse_args()
    budgets = [float(b) for b in args.budgets.split(",")]
    heatmaps = synthetic_heatmaps(args.count, seed=args.seed)
    source = f"{args.count} synthetic"
    if args.heatmaps is not None:
        real = read_heatmaps(args.heatmaps, args.limit)
        heatmaps += real
        source += f" + {len(real)} from {args.heatmaps}"
    if not heatmaps:
        raise SystemExit("bench: optimizer: no heatmap (--count 0 and nothing read from --heatmaps)")
    _warm_up()
    t0 = time.perf_counter()
    data = run_all(heatmaps, budgets, args.milp_time_limit, args.seed)
    text = report(data, budgets, args, source)
    print(text)
    print(f"total {time.perf_counter() - t0:.0f} s")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    if args.json is not None:
        raw = {f"{k[0]}|{k[1]}|{k[2]}": v.__dict__ for k, v in data["runs"].items()}
        args.json.write_text(json.dumps({**{k: v for k, v in data.items() if k != "runs"}, "runs": raw}))


if __name__ == "__main__":
    main()
