"""Summary statistics of a generated set (`dtnt synth --stats` prints them and writes DIR/stats.json).

Branch frequencies count, for every target, the option taken at the next branching it faces after "now"
(the first decision still open on its recorded route), grouped by layout and decision, next to the stated
probabilities, with a chi-square goodness-of-fit test per group: one independent trial per scenario.
Decisions in the past are not counted (targets are placed just before branch points, which conditions the
route they came by), nor later ones (how many a route has depends on the options taken before).
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
from scipy import stats as scipy_stats

from dtnt_pipeline.synth.layouts import stated_options
from dtnt_pipeline.synth.modes import (
    MIN_BEARING_DEG,
    MIN_DIST_M,
    MIN_SHARE,
    RADIUS_M,
    along_track_spread_m,
    bearing_spread_deg,
)
from dtnt_pipeline.synth.scenario import Truth


def _summary(values: np.ndarray) -> dict[str, float]:
    if len(values) == 0:
        return {}
    q = np.percentile(values, [10, 50, 90])
    return {"mean": float(values.mean()), "p10": float(q[0]), "p50": float(q[1]), "p90": float(q[2])}


def branch_frequencies(truths: list[Truth]) -> dict[str, dict[str, Any]]:
    """Per "layout/branch": decisions n, per option count, share and stated probability, chi-square p."""
    counts: dict[str, Counter[str]] = {}
    for truth in truths:
        for branch, option, _ in truth.decisions[:1]:
            counts.setdefault(f"{truth.layout}/{branch}", Counter())[option] += 1
    out: dict[str, dict[str, Any]] = {}
    for key in sorted(counts):
        layout, branch = key.split("/", 1)
        stated = stated_options(layout, branch)
        seen = counts[key]
        n = sum(seen.values())
        options = sorted(set(stated) | set(seen))
        group: dict[str, Any] = {
            "n": n,
            "options": {o: {"count": seen[o], "share": seen[o] / n, "stated": stated.get(o)} for o in options},
        }
        if stated and n and set(seen) <= set(stated):
            observed = np.array([seen[o] for o in options], float)
            expected = np.array([stated[o] for o in options]) * n
            chi2, p_value = scipy_stats.chisquare(observed, expected)
            group.update(chi2=float(chi2), dof=len(options) - 1, p_value=float(p_value))
        out[key] = group
    return out


def summarise(truths: list[Truth]) -> dict[str, Any]:
    """The statistics dictionary of a set of scenarios (JSON-ready, deterministic)."""
    plausible = np.array([t.num_plausible_routes for t in truths])
    histogram = Counter(int(p) for p in plausible)
    spread = np.array([bearing_spread_deg(t.future_endpoints_m, np.array(t.position_now_m)) for t in truths])
    along = np.array([along_track_spread_m(t.future_endpoints_m, t.draw_route) for t in truths])
    return {
        "scenarios": len(truths),
        "layouts": dict(sorted(Counter(t.layout for t in truths).items())),
        "branch_frequencies": branch_frequencies(truths),
        "multimodal_endpoints": {
            "share": float((spread > MIN_BEARING_DEG).mean()) if len(truths) else 0.0,
            "definition": (
                f"two likely endpoints (each with >= {MIN_SHARE:.0%} of the truth draws within {RADIUS_M:g} m, more "
                f"than {MIN_DIST_M:g} m from the target) whose bearings from the target differ by > "
                f"{MIN_BEARING_DEG:g} degrees"
            ),
            "bearing_spread_deg": _summary(spread),
        },
        "lane_sequences": {
            "share_two_or_more": float((plausible >= 2).mean()) if len(truths) else 0.0,
            "histogram": {str(k): histogram[k] for k in sorted(histogram)},
            "definition": (
                "distinct lane sequences reached by >= 10% of the truth draws (the same road's next segment "
                "counts as another sequence; not a measure of distinct directions)"
            ),
        },
        "along_track_spread_m": _summary(along),
        "route_candidates_mean": float(np.mean([len(t.route_probs) for t in truths])) if truths else 0.0,
        "speed_now_mps": _summary(np.array([t.speed_now_mps for t in truths])),
        "desired_speed_mps": _summary(np.array([t.desired_speed_mps for t in truths])),
        "agents_per_scenario": _summary(np.array([t.num_agents for t in truths], float)),
    }


def format_stats(stats: dict[str, Any]) -> str:
    """A short human-readable rendering of `summarise` output."""
    lines = [f"{stats['scenarios']} scenarios; layouts: " + ", ".join(f"{k} {v}" for k, v in stats["layouts"].items())]
    modes = stats["multimodal_endpoints"]
    lines.append(f"multimodal targets (>= 2 likely endpoints > {MIN_BEARING_DEG:g} deg apart): {modes['share']:.1%}")
    seq = stats["lane_sequences"]
    lines.append(
        f"targets with >= 2 lane sequences (incl. the same road's next segment): {seq['share_two_or_more']:.1%} "
        f"(histogram {seq['histogram']})"
    )
    along = stats["along_track_spread_m"]
    if along:
        lines.append(f"endpoint spread along the track (std, most frequent route): p50 {along['p50']:.2f} m, "
                     f"p90 {along['p90']:.2f} m")  # fmt: skip
    speed = stats["speed_now_mps"]
    if speed:
        lines.append(f"target speed at the last observed step: mean {speed['mean']:.1f} m/s, p10-p90 "
                     f"{speed['p10']:.1f}-{speed['p90']:.1f} m/s")  # fmt: skip
    lines.append("branch frequencies (observed share / stated):")
    for key, group in stats["branch_frequencies"].items():
        parts = [
            f"{o} {v['share']:.2f}/{v['stated']:.2f}" if v["stated"] is not None else f"{o} {v['share']:.2f}/-"
            for o, v in group["options"].items()
        ]
        test = f", chi2 p={group['p_value']:.2f}" if "p_value" in group else ""
        lines.append(f"  {key} (n={group['n']}): " + ", ".join(parts) + test)
    return "\n".join(lines)
