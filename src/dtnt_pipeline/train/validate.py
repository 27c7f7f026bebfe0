"""Validation metrics of a stage-1 model over a stream of batches."""

from __future__ import annotations

from collections.abc import Iterable

import torch

from dtnt_pipeline.model.batch import Stage1Batch
from dtnt_pipeline.model.inference import heatmap_tensors
from dtnt_pipeline.model.loss import goal_nll, stage1_loss
from dtnt_pipeline.model.segments import segment_argmax
from dtnt_pipeline.model.stage1_net import Stage1Model
from dtnt_pipeline.runtime.distributed import SINGLE, DistContext, reduce_sums

TOTALS = ("loss_sum", "lane_sum", "goal_sum", "completion_sum", "goal_nll_sum", "top1_fde_sum", "survived_sum",
          "samples", "labelled", "with_future")  # fmt: skip


def batch_metrics(model: Stage1Model, batch: Stage1Batch) -> dict[str, torch.Tensor]:
    """Per-batch sums: loss parts x samples, goal NLL, top-1 goal FDE (m), GT goals surviving lane filtering.

    Goal NLL uses the softmax over all goals (the training objective); top-1 and survival use the
    lane-filtered heatmap of inference. Counts: "samples", "labelled" (has a goal label), "with_future".
    """
    ctx = model.encode(batch)
    out = model.heads(ctx, batch)
    parts = stage1_loss(out, batch).as_floats()
    heat = heatmap_tensors(model, batch, ctx)
    labelled = (batch.goal_label >= 0) & (batch.goal_offsets.diff() > 0)
    nll = goal_nll(out.goal_logits, batch)
    best = segment_argmax(heat.probs, batch.goal_sample, batch.num_samples)
    has_top = batch.has_future & (best >= 0)
    if len(batch.goals):
        label_row = (batch.goal_offsets[:-1] + batch.goal_label.clamp_min(0)).clamp_max(len(batch.goals) - 1)
        survived = heat.kept[label_row] & labelled
        fde = torch.linalg.norm(batch.goals[best.clamp_min(0)] - batch.endpoint, dim=1)
    else:
        survived, fde = labelled, torch.zeros_like(nll)
    n = float(batch.num_samples)
    sums = {f"{k}_sum": torch.tensor(v * n) for k, v in parts.items()}
    return {
        **sums,
        "goal_nll_sum": nll[labelled].sum().cpu(),
        "top1_fde_sum": fde[has_top].sum().cpu(),
        "survived_sum": survived.sum().float().cpu(),
        "samples": torch.tensor(n),
        "labelled": labelled.sum().float().cpu(),
        "with_future": has_top.sum().float().cpu(),
    }


def evaluate(
    model: Stage1Model, batches: Iterable[Stage1Batch], device: torch.device, ctx: DistContext = SINGLE
) -> dict[str, float]:
    """Validation record: loss parts (per-batch means weighted by batch size), goal_nll (nats),
    top1_fde_m (metres, lane-filtered argmax goal vs the true endpoint), lane_filter_recall (share of labelled
    samples whose true goal survives lane filtering), samples; over the batches of every rank of `ctx`."""
    was_training = model.training
    model.eval()
    totals = dict.fromkeys(TOTALS, 0.0)
    with torch.no_grad():
        for batch in batches:
            for key, value in batch_metrics(model, batch.to(device)).items():
                totals[key] += float(value)
    model.train(was_training)
    totals = reduce_sums(ctx, totals)
    n, labelled, future = (max(totals.get(k, 0.0), 1.0) for k in ("samples", "labelled", "with_future"))
    record = {k: totals.get(f"{k}_sum", 0.0) / n for k in ("loss", "lane", "goal", "completion")}
    record.update(
        goal_nll=totals.get("goal_nll_sum", 0.0) / labelled,
        top1_fde_m=totals.get("top1_fde_sum", 0.0) / future,
        lane_filter_recall=totals.get("survived_sum", 0.0) / labelled,
        samples=int(totals.get("samples", 0.0)),
    )
    return record
