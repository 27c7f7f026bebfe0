"""Why does the online goal set predictor collapse onto one mode? Measurements on held-out heatmaps (issue 16).

Usage: python -m bench.experiments.setpred_diagnose --data VAL_WORK --checkpoint SETPRED_RUN/model.pt [--time-ms 50]
    [--limit 500] [--json OUT]

Per sample, on the stage-1 heatmap (normalised frame; E[MR] on the heatmap = heatmap mass farther than 2 m from
every goal of a set):
- input cap: heatmap goals above min_prob, the mass beyond the `max_goals` most probable (what the encoder never
  sees), and whether the recorded endpoint has a heatmap goal within 2 m among all goals but none among the
  kept ones (a mode cut off);
- heads: E[MR] of the selected (most confident) head, of the best of the Hh heads (an oracle head choice), of
  the offline optimiser (MR objective) and of NMS (3 m); the share of samples where the best head is within
  0.5 points of the optimiser (the heads hold a good set, the choice misses it) and where none is (the
  regressor itself cannot place one);
- spread: the median largest pairwise distance within the selected head's set against the optimiser's;
  collapses: the selected set's minFDE to the recorded endpoint > 10 m;
- the fix measured: MR / minFDE against the recorded endpoint of the head chosen on the heatmap
  (model/setpred_heads.py, `--head-choice heatmap`) next to the confidence head and the optimiser.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from dtnt_pipeline.goals.spacing import lattice_spacing_m
from dtnt_pipeline.model.setpred_heads import choose_heads
from dtnt_pipeline.optimize.settings import Budget, Objective
from dtnt_pipeline.predict.run import Predictor, iter_batches, open_data
from dtnt_pipeline.predict.selectors import Selector, select_nms, select_optimize


def _heat_mr(goals: torch.Tensor, heat_goals: torch.Tensor, probs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B, S) heatmap mass farther than 2 m from every goal of each of S sets; goals (B, S, K, 2)."""
    d = torch.cdist(heat_goals[:, None].expand(-1, goals.shape[1], -1, -1), goals).min(dim=3).values  # (B, S, N)
    p = torch.where(mask, probs, torch.zeros_like(probs))
    p = p / p.sum(dim=1, keepdim=True).clamp_min(1e-30)
    return ((d > 2.0).float() * p[:, None]).sum(dim=2)


def _span(goals: np.ndarray) -> np.ndarray:
    """(B,) largest pairwise distance within each set (B, K, 2)."""
    return np.linalg.norm(goals[:, :, None] - goals[:, None], axis=3).max(axis=(1, 2))


def main() -> None:
    """Parse arguments, measure, print JSON."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--time-ms", type=float, default=50.0)
    parser.add_argument("--limit", type=int, default=500)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    predictor = Predictor.load(args.checkpoint, torch.device("cpu"))
    model = predictor.setpred
    assert model is not None, "--checkpoint must be a train-setpred model.pt"
    cap = model.config.max_goals
    cfg = predictor.stage1.config
    rows: dict[str, list[np.ndarray]] = {}

    def add(name: str, values: np.ndarray | torch.Tensor) -> None:
        rows.setdefault(name, []).append(np.asarray(values, dtype=np.float64))

    objective = Objective(k=model.config.k, cell_size_m=lattice_spacing_m(args.data))
    optimizer = Selector("optimize", objective, Budget(time_ms=args.time_ms))
    seen = 0
    for item in iter_batches(open_data(predictor, args.data), 64, cfg.future_steps, cfg.layout):
        batch = item.batch
        _, heat = predictor.heatmaps(batch)
        has = heat.mask.any(dim=1)
        end = batch.endpoint.float()
        with torch.no_grad():
            pred = model.predict(heat.goals, heat.probs, heat.mask)
        heads = _heat_mr(pred.goals, heat.goals, heat.probs, heat.mask)  # (B, Hh)
        sel = pred.selected()
        opt, _ = select_optimize(heat, optimizer)
        nms, _ = select_nms(heat, Selector("nms", objective, nms_threshold_m=3.0))
        others = _heat_mr(torch.stack([sel, opt, nms], 1), heat.goals, heat.probs, heat.mask)
        p = torch.where(heat.mask, heat.probs, torch.zeros_like(heat.probs))
        order = torch.sort(p, dim=1, descending=True).indices
        rank = torch.empty_like(order).scatter_(1, order, torch.arange(order.shape[1]).expand_as(order))
        kept = heat.mask & (rank < cap)
        near = torch.cdist(heat.goals, end[:, None]).squeeze(2) <= 2.0
        add("goals_above_min_prob", heat.mask.sum(1)[has])
        add("mass_beyond_cap", (p * (~kept).float()).sum(1)[has] / p.sum(1)[has].clamp_min(1e-30))
        add("endpoint_cut_off", ((near & heat.mask).any(1) & ~(near & kept).any(1))[has])
        add("emr_selected", others[:, 0][has])
        add("emr_best_head", heads.min(1).values[has])
        add("emr_optimiser", others[:, 1][has])
        add("emr_nms3", others[:, 2][has])
        add("selected_is_best_head", (heads.argmin(1) == pred.logits.argmax(1))[has])
        add("span_selected_m", _span(sel.numpy())[has.numpy()])
        add("span_optimiser_m", _span(opt.numpy())[has.numpy()])
        fde_sel = torch.linalg.norm(sel - end[:, None], dim=2).min(1).values
        fde_opt = torch.linalg.norm(opt - end[:, None], dim=2).min(1).values
        chosen = choose_heads(pred, heat.goals, heat.probs, heat.mask, "heatmap")
        fde_heat = torch.linalg.norm(chosen - end[:, None], dim=2).min(1).values
        add("miss_heatmap_heads", (fde_heat > 2.0)[has])
        add("minFDE_selected", fde_sel[has])
        add("minFDE_heatmap_heads", fde_heat[has])
        add("minFDE_optimiser", fde_opt[has])
        add("span_heatmap_heads_m", _span(chosen.numpy())[has.numpy()])
        add("collapse_selected", (fde_sel > 10.0)[has])
        add("collapse_optimiser", (fde_opt > 10.0)[has])
        add("miss_selected", (fde_sel > 2.0)[has])
        add("miss_optimiser", (fde_opt > 2.0)[has])
        seen += int(has.sum())
        if seen >= args.limit:
            break
    v = {k: np.concatenate(x) for k, x in rows.items()}
    gap_best = v["emr_best_head"] - v["emr_optimiser"]
    gap_sel = v["emr_selected"] - v["emr_optimiser"]
    report = {
        "samples": len(v["emr_selected"]),
        "max_goals": cap,
        "goals_above_min_prob_p50_p90": [float(x) for x in np.percentile(v["goals_above_min_prob"], [50, 90])],
        "share_over_cap": float((v["goals_above_min_prob"] > cap).mean()),
        "mass_beyond_cap_mean": float(v["mass_beyond_cap"].mean()),
        "endpoint_mode_cut_off_share": float(v["endpoint_cut_off"].mean()),
        "heatmap_EMR": {k: float(v[k].mean()) for k in ("emr_selected", "emr_best_head", "emr_optimiser", "emr_nms3")},
        "selected_is_best_head_share": float(v["selected_is_best_head"].mean()),
        "share_selected_worse_than_optimiser_by_5pp": float((gap_sel > 0.05).mean()),
        "of_those_best_head_within_0.5pp": float((gap_best[gap_sel > 0.05] <= 0.005).mean()) if (gap_sel > 0.05).any()
        else 0.0,
        "span_m_median_selected_vs_optimiser": [float(np.median(v["span_selected_m"])),
                                                float(np.median(v["span_optimiser_m"]))],
        "MR_recorded_selected_heatmap_heads_optimiser": [float(v[k].mean()) for k in
                                                          ("miss_selected", "miss_heatmap_heads", "miss_optimiser")],
        "minFDE_selected_heatmap_heads_optimiser": [float(v[k].mean()) for k in
                                                    ("minFDE_selected", "minFDE_heatmap_heads", "minFDE_optimiser")],
        "span_m_median_heatmap_heads": float(np.median(v["span_heatmap_heads_m"])),
        "collapses_over_10m_selected_vs_optimiser": [int(v["collapse_selected"].sum()),
                                                     int(v["collapse_optimiser"].sum())],
    }  # fmt: skip
    print(json.dumps(report, indent=2))
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
