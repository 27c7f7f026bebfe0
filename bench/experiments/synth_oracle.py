"""How hard a `dtnt synth` set's futures are, from its truth draws alone (no model needed).

Usage: python -m bench.experiments.synth_oracle --truth synth_val/truth.parquet [--time-ms 100] [--limit 500]
    [--json OUT]
Prints: the share of multimodal targets (two likely endpoints whose bearings differ by > 25 degrees, see
synth/modes.py), the along-track spread of the most frequent route's endpoints, and the oracle: the optimiser
(the one `bench/experiments/quality.py` and `dtnt pseudo-label` use) run on the truth draws themselves, its
expected MR / minFDE over those draws (the best any 6 goals can do on this distribution).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from bench.common import oracle_goal_sets
from dtnt_pipeline.io.arrow import ragged
from dtnt_pipeline.metrics.expected import expected_goal_metrics
from dtnt_pipeline.synth.modes import along_track_spread_m, is_multimodal


def main() -> None:
    """Parse arguments, compute and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--truth", type=Path, required=True)
    parser.add_argument("--time-ms", type=float, default=100.0)
    parser.add_argument("--limit", type=int, default=0, help="first N scenarios only (0: all)")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    table = pq.read_table(args.truth, columns=["future_endpoints", "target_now", "draw_route", "layout"])
    n = len(table) if args.limit <= 0 else min(args.limit, len(table))
    offsets, values = ragged(table.column("future_endpoints"))
    route_off, routes = ragged(table.column("draw_route"))
    now = np.array(table.column("target_now").to_pylist(), float)
    draws = [values[offsets[i] : offsets[i + 1]].astype(np.float64) for i in range(n)]
    multimodal = np.array([is_multimodal(d, now[i]) for i, d in enumerate(draws)])
    spread = np.array([along_track_spread_m(d, routes[route_off[i] : route_off[i + 1]]) for i, d in enumerate(draws)])
    oracle = expected_goal_metrics(oracle_goal_sets(draws, args.time_ms), draws)
    layouts = np.array(table.column("layout").to_pylist()[:n])
    report = {
        "scenarios": n,
        "multimodal_share": float(multimodal.mean()),
        "multimodal_share_by_layout": {k: float(multimodal[layouts == k].mean()) for k in sorted(set(layouts))},
        "along_track_spread_m_p10_p50_p90": [float(x) for x in np.percentile(spread, [10, 50, 90])],
        "oracle_expected_MR": float(np.nanmean(oracle["expected_MR"])),
        "oracle_expected_minFDE_m": float(np.nanmean(oracle["expected_minFDE"])),
    }
    print(json.dumps(report, indent=2))
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
