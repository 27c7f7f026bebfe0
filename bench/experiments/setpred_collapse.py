"""Where the set predictor collapses and what its encoder sees there (issue 25 part 2).

Usage: python -m bench.experiments.setpred_collapse --data VAL_WORK --checkpoint SETPRED_RUN/model.pt
    [--max-evals 6000 | --time-ms 100] [--limit 1000] [--far-m 10] [--json OUT]

On the validation heatmaps (stage 1 run in memory as `dtnt predict` does; the recorded endpoint as the truth; the
normalised frame), a *collapse* is a sample whose selected set (the paper's head choice: the most confident head)
has its best goal more than --far-m (10) m from the truth while the offline optimiser's set (MR objective, seeded
by the sample id) hits it (within 2 m). For the collapses and for all samples it prints:
- the input cap: goals with p >= min_prob, the share of samples over `max_goals`, the heatmap mass the encoder
  sees (inside the cap) and the mass the cap drops, and whether the truth has a heatmap goal within 2 m among
  all goals but none among the encoded ones (a mode cut off by the cap);
- the heads: the winning head (the one of lowest expected cost on the heatmap: the one training labels), whether
  it is the selected one, the selected head's confidence (softmax) and the winning head's, whether any of the
  Hh heads hits the truth, and the heatmap E[MR] of the selected / winning head / optimiser;
- the label training would give there: the neighbourhood label from the winning head (the checkpoint's label
  search and step) and the offline optimum, each's heatmap E[MR], whether it hits the truth, and how far the
  neighbourhood label moved the head's goals (mean metres per goal);
- spread: the largest pairwise distance within the selected set, the optimiser's, and the truth's distance
  from the anchor (the most probable goal).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dtnt_pipeline.goals.heatmap import HeatmapBatch
from dtnt_pipeline.goals.spacing import lattice_spacing_m
from dtnt_pipeline.model.setpred_net import encoder_inputs
from dtnt_pipeline.optimize.settings import Budget, Objective
from dtnt_pipeline.predict.run import Predictor, iter_batches, open_data
from dtnt_pipeline.predict.selectors import Selector, select_optimize
from dtnt_pipeline.train.configs import SetpredTrainConfig
from dtnt_pipeline.train.setpred_labels import build_targets, head_costs, set_errors


def min_dist(sets: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(B,) distance in metres from each point (B, 2) to the nearest goal of its set (B, K, 2)."""
    return np.linalg.norm(sets - point[:, None], axis=-1).min(axis=-1)


def span(sets: np.ndarray) -> np.ndarray:
    """(B,) largest pairwise distance within each set (B, K, 2), metres."""
    return np.linalg.norm(sets[:, :, None] - sets[:, None], axis=-1).max(axis=(1, 2))


def train_config(payload: dict[str, Any], cell_size_m: float) -> SetpredTrainConfig:
    """The checkpoint's training settings (unknown keys ignored), with the goals' cell size."""
    stored = dict(payload.get("train_config") or {})
    known = set(SetpredTrainConfig.__dataclass_fields__)
    values = {k: v for k, v in stored.items() if k in known and k != "objective"}
    nested = stored.get("objective")
    recorded = dict(nested) if isinstance(nested, dict) else stored  # older checkpoints: flat objective fields
    fields = set(Objective.__dataclass_fields__) - {"cell_size_m"}
    objective = Objective(**{k: v for k, v in recorded.items() if k in fields})
    values["objective"] = objective.on_lattice(cell_size_m)
    values.setdefault("device", "cpu")
    return SetpredTrainConfig(**values)


def batch_rows(predictor: Predictor, heat: HeatmapBatch, end: np.ndarray, config: SetpredTrainConfig,
               optimizer: Selector) -> dict[str, np.ndarray]:  # fmt: skip
    """Per-sample figures of one batch (see the module docstring)."""
    model = predictor.setpred
    assert model is not None
    with torch.no_grad():
        inputs = encoder_inputs(heat.goals, heat.probs, heat.mask, model.config)
        pred = model(inputs)
    sets = pred.goals.numpy().astype(np.float64)  # (B, Hh, K, 2)
    conf = pred.confidences().numpy()
    selected = pred.best_head().numpy()
    rows = np.arange(len(selected))
    objective = config.objective
    costs = head_costs(sets, heat, objective)
    winner = costs.argmin(axis=1)
    targets = build_targets(sets, heat, objective, "neighbourhood", perturbations=config.num_perturbations,
                            search=config.label_search, step_m=config.label_step_at(config.epochs - 1),
                            seed=config.seed, epoch=config.epochs - 1)  # fmt: skip
    opt, _ = select_optimize(heat, optimizer)
    opt_np = opt.numpy().astype(np.float64)
    sel = sets[rows, selected]
    probs = np.where(heat.mask.numpy(), heat.probs.numpy(), 0.0).astype(np.float64)
    total = probs.sum(axis=1)
    encoded = (inputs.log_probs.exp().numpy() * inputs.mask.numpy()).sum(axis=1) / np.maximum(total, 1e-30)
    goals = heat.goals.numpy().astype(np.float64)
    near = np.linalg.norm(goals - end[:, None], axis=-1) <= 2.0
    enc_pos = (inputs.anchor[:, None] + inputs.offsets).numpy()
    near_enc = (np.linalg.norm(enc_pos - end[:, None], axis=-1) <= 2.0) & inputs.mask.numpy()
    all_heads = np.linalg.norm(sets - end[:, None, None], axis=-1).min(axis=-1)  # (B, Hh)
    label_move = np.linalg.norm(targets.labels - sets[rows, winner], axis=-1).mean(axis=1)
    return {
        "fde_selected": min_dist(sel, end), "fde_optimiser": min_dist(opt_np, end),
        "goals_above_min_prob": (heat.mask.numpy() & (probs >= model.config.min_prob)).sum(axis=1),
        "encoded_goals": inputs.mask.numpy().sum(axis=1), "encoded_mass": encoded, "mass_dropped_by_cap":
        1.0 - encoded, "truth_cut_off": near.any(axis=1) & ~near_enc.any(axis=1),
        "winner_is_selected": winner == selected, "confidence_selected": conf[rows, selected],
        "confidence_winner": conf[rows, winner], "any_head_hits": (all_heads <= 2.0).any(axis=1),
        "emr_selected": set_errors(sel, heat, objective)[0],
        "emr_winner": set_errors(sets[rows, winner], heat, objective)[0],
        "emr_optimiser": set_errors(opt_np, heat, objective)[0],
        "emr_label": set_errors(targets.labels.astype(np.float64), heat, objective)[0],
        "label_hits": min_dist(targets.labels.astype(np.float64), end) <= 2.0, "label_move_m": label_move,
        "span_selected_m": span(sel), "span_optimiser_m": span(opt_np),
        "truth_from_anchor_m": np.linalg.norm(end - inputs.anchor.numpy(), axis=-1),
    }  # fmt: skip


def summary(v: dict[str, np.ndarray], pick: np.ndarray, max_goals: int) -> dict[str, float]:
    """Means (shares for booleans), medians where noted, of the figures over the samples `pick`."""
    if not pick.any():
        return {"samples": 0}
    out: dict[str, float] = {"samples": int(pick.sum())}
    for key, values in v.items():
        out[key] = float(np.mean(values[pick]))
    out["share_over_cap"] = float((v["goals_above_min_prob"][pick] > max_goals).mean())
    for key in ("span_selected_m", "span_optimiser_m", "truth_from_anchor_m", "goals_above_min_prob"):
        out[key + "_median"] = float(np.median(v[key][pick]))
    return out


def main() -> None:
    """Parse arguments, measure, print JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="Validation work directory (vectors, goals).")
    parser.add_argument("--checkpoint", type=Path, required=True, help="A train-setpred model.pt.")
    parser.add_argument("--max-evals", type=int, default=6000, help="The optimiser's evaluation cap per sample.")
    parser.add_argument("--time-ms", type=float, default=None, help="A time budget instead of --max-evals.")
    parser.add_argument("--limit", type=int, default=1000, help="Samples to measure (the first ones).")
    parser.add_argument("--far-m", type=float, default=10.0, help="A collapse: selected set's best goal this far.")
    parser.add_argument("--json", type=Path, default=None, help="Write the report here too.")
    args = parser.parse_args()
    torch.set_num_threads(1)
    predictor = Predictor.load(args.checkpoint, torch.device("cpu"))
    model = predictor.setpred
    if model is None:
        parser.error("--checkpoint must be a train-setpred model.pt")
    cell = lattice_spacing_m(args.data)
    payload = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
    config = train_config(payload, cell)
    budget = Budget(time_ms=args.time_ms) if args.time_ms else Budget(time_ms=None, max_evals=args.max_evals)
    optimizer = Selector("optimize", Objective(k=model.config.k).on_lattice(cell), budget)
    cfg = predictor.stage1.config
    parts: dict[str, list[np.ndarray]] = {}
    seen = 0
    for item in iter_batches(open_data(predictor, args.data), 64, cfg.future_steps, cfg.layout):
        _, heat = predictor.heatmaps(item.batch)
        has = heat.mask.any(dim=1)
        if not has.all():
            keep = has.nonzero().squeeze(1)
            ids = [heat.sample_ids[i] for i in keep.tolist()]
            heat = HeatmapBatch.from_heatmaps(ids, [heat.heatmap(i) for i in keep.tolist()])
        end = item.batch.endpoint.float()[has].numpy().astype(np.float64)
        for key, values in batch_rows(predictor, heat, end, config, optimizer).items():
            parts.setdefault(key, []).append(np.asarray(values, dtype=np.float64))
        seen += len(end)
        if seen >= args.limit:
            break
    v = {k: np.concatenate(x)[: args.limit] for k, x in parts.items()}
    collapse = (v["fde_selected"] > args.far_m) & (v["fde_optimiser"] <= 2.0)
    report = {
        "checkpoint": str(args.checkpoint), "samples": len(v["fde_selected"]), "far_m": args.far_m,
        "max_goals": model.config.max_goals, "label_search": config.label_search,
        "label_step_m_last_epoch": config.label_step_at(config.epochs - 1),
        "collapses": int(collapse.sum()), "collapses_any_optimiser": int((v["fde_selected"] > args.far_m).sum()),
        "optimiser_far": int((v["fde_optimiser"] > args.far_m).sum()),
        "MR_selected": float((v["fde_selected"] > 2.0).mean()),
        "MR_optimiser": float((v["fde_optimiser"] > 2.0).mean()),
        "collapsed": summary(v, collapse, model.config.max_goals),
        "all": summary(v, np.ones_like(collapse), model.config.max_goals),
    }  # fmt: skip
    print(json.dumps(report, indent=2))
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
