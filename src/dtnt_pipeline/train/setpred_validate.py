"""Validation of a goal set predictor on cached heatmaps: losses and the expected errors of its sets."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from dtnt_pipeline.dataset.heatmap_sets import HeatmapBatch, HeatmapDataset, heatmap_batches
from dtnt_pipeline.model.setpred_net import GoalSetPredictor, encoder_inputs, head_loss, set_loss
from dtnt_pipeline.runtime.distributed import SINGLE, DistContext, reduce_sums
from dtnt_pipeline.train.configs import SetpredTrainConfig
from dtnt_pipeline.train.setpred_labels import build_targets, match_labels, set_errors

VAL_EPOCH = 2**32 - 1  # the neighbourhood search's generator stream for validation (the same labels every epoch)
TOTALS = ("set", "head", "labelled", "expected_MR", "expected_minFDE", "head_accuracy", "encoded_mass", "samples")
OFFLINE_TOTALS = ("offline_expected_MR", "offline_expected_minFDE", "offline_l1_m", "offline")


def _batch_sums(model: GoalSetPredictor, batch: HeatmapBatch, config: SetpredTrainConfig) -> dict[str, float]:
    """Sums over one batch of the per-sample validation quantities (see `evaluate_setpred`)."""
    inputs = encoder_inputs(batch.goals, batch.probs, batch.mask, model.config)
    prediction = model(inputs)
    sets = prediction.goals.cpu().numpy()
    encoded = (inputs.log_probs.exp() * inputs.mask).sum(1) / batch.probs.sum(1).clamp_min(1e-30)
    objective = config.objective
    source = config.label_source if batch.labels is not None else "neighbourhood"
    targets = build_targets(sets, batch, objective, source, perturbations=config.num_perturbations,
                            search=config.label_search, step_m=config.label_step_at(config.epochs - 1),
                            seed=config.seed, epoch=VAL_EPOCH)  # fmt: skip
    usable = np.isfinite(targets.labels).all(axis=(1, 2))
    best = torch.from_numpy(targets.best_head).to(batch.goals.device)
    rows = np.arange(len(best))
    matched = match_labels(sets[rows, targets.best_head], np.nan_to_num(targets.labels))
    l_set = set_loss(prediction, best, torch.from_numpy(matched).to(batch.goals.device)).cpu().numpy()
    costs = torch.from_numpy(targets.costs).to(batch.goals.device) if targets.costs is not None else None
    l_head = head_loss(prediction, best, costs, config.head_temperature).cpu().numpy()
    chosen = prediction.selected().cpu().numpy()
    miss, fde = set_errors(chosen, batch, objective)
    sums = {"set": float(l_set[usable].sum()), "head": float(l_head.sum()), "labelled": float(usable.sum()),
            "expected_MR": float(miss.sum()), "expected_minFDE": float(fde.sum()),
            "head_accuracy": float((prediction.best_head().cpu().numpy() == targets.best_head).sum()),
            "encoded_mass": float(encoded.sum()), "samples": float(batch.num_samples)}  # fmt: skip
    if batch.labels is not None:
        offline = batch.labels.cpu().numpy()
        has = np.isfinite(offline).all(axis=(1, 2))
        o_miss, o_fde = set_errors(offline, batch, objective)
        dist = np.abs(chosen[has] - match_labels(chosen[has], offline[has])).sum(-1)
        sums.update(offline_expected_MR=float(o_miss[has].sum()), offline_expected_minFDE=float(o_fde[has].sum()),
                    offline_l1_m=float(dist.mean(axis=1).sum()), offline=float(has.sum()))  # fmt: skip
    return sums


def evaluate_setpred(
    model: GoalSetPredictor,
    dataset: HeatmapDataset,
    config: SetpredTrainConfig,
    device: torch.device,
    ctx: DistContext = SINGLE,
) -> dict[str, Any]:
    """Validation record over every sample of `dataset` (in order; deterministic; shared by the ranks of `ctx`).

    Keys: set, head (losses, labels as in training; offline labels only where the data has them), loss,
    expected_MR, expected_minFDE (metres) of the most confident head's set on each heatmap (the optimiser's
    objective), head_accuracy (most confident head == lowest-cost head), encoded_mass (share of the heatmap mass
    among the goals the encoder sees: max_goals, min_prob), samples; with pseudo-labels also
    offline_expected_MR, offline_expected_minFDE (the offline optimum on the same heatmaps) and offline_l1_m
    (mean L1 distance, metres per goal, between the predicted and the offline set after matching).
    """
    was_training = model.training
    model.eval()
    totals = dict.fromkeys(TOTALS + (OFFLINE_TOTALS if dataset.labels is not None else ()), 0.0)
    with torch.no_grad():
        for batch in heatmap_batches(dataset, config.batch_size, dist=ctx):
            for key, value in _batch_sums(model, batch.to(device), config).items():
                totals[key] = totals.get(key, 0.0) + value
    model.train(was_training)
    totals = reduce_sums(ctx, totals)
    samples = int(totals["samples"])
    n = max(samples, 1)
    record: dict[str, Any] = {
        "set": totals.get("set", 0.0) / max(totals.get("labelled", 0.0), 1.0),
        "head": totals.get("head", 0.0) / n,
        **{k: totals.get(k, 0.0) / n for k in ("expected_MR", "expected_minFDE", "head_accuracy", "encoded_mass")},
    }
    record["loss"] = config.set_loss_weight * record["set"] + record["head"]
    if totals.get("offline", 0.0) > 0:
        count = max(totals["offline"], 1.0)
        record.update({k: totals[k] / count for k in ("offline_expected_MR", "offline_expected_minFDE",
                                                      "offline_l1_m")})  # fmt: skip
        record["offline_samples"] = int(totals["offline"])
    record["samples"] = samples
    return record
