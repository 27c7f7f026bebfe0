"""Validation metrics of a stage-1 model over a stream of batches."""

from __future__ import annotations

from collections.abc import Iterable

import torch

from dtnt_pipeline.model.batch import Stage1Batch
from dtnt_pipeline.model.inference import heatmap_tensors
from dtnt_pipeline.model.loss import goal_nll, stage1_loss_terms
from dtnt_pipeline.model.precision import autocast
from dtnt_pipeline.model.segments import segment_argmax
from dtnt_pipeline.model.stage1_net import Stage1Model
from dtnt_pipeline.runtime.distributed import SINGLE, DistContext, reduce_sums

TOTALS = ("loss_sum", "lane_sum", "goal_sum", "completion_sum", "goal_nll_sum", "top1_fde_sum", "survived_sum",
          "samples", "labelled", "with_future")  # fmt: skip


def batch_metrics(model: Stage1Model, batch: Stage1Batch, precision: str = "fp32") -> dict[str, torch.Tensor]:
    """Per-batch sums (0-dim tensors on the batch's device): loss parts x samples, goal NLL, top-1 goal FDE (m),
    GT goals surviving lane filtering.

    Goal NLL uses the softmax over all goals (the training objective); top-1 and survival use the
    lane-filtered heatmap of inference (whose selection of the kept goals syncs with the host once per batch).
    Counts: "samples", "labelled" (has a goal label), "with_future".
    """
    with autocast(batch.goals.device, precision):
        ctx = model.encode(batch)
        out = model.heads(ctx, batch)
        heat = heatmap_tensors(model, batch, ctx)
    part_sums, part_counts = stage1_loss_terms(out, batch)
    n = float(batch.num_samples)
    means = part_sums / part_counts.clamp_min(1)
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
    zero = torch.zeros_like(nll)
    return {
        "loss_sum": means.sum() * n, "lane_sum": means[0] * n, "goal_sum": means[1] * n,
        "completion_sum": means[2] * n,
        "goal_nll_sum": torch.where(labelled, nll, zero).sum(),
        "top1_fde_sum": torch.where(has_top, fde.to(zero.dtype), zero).sum(),
        "survived_sum": survived.sum().float(),
        "samples": part_counts.new_tensor(n),
        "labelled": labelled.sum().float(),
        "with_future": has_top.sum().float(),
    }  # fmt: skip


def evaluate(
    model: Stage1Model,
    batches: Iterable[Stage1Batch],
    device: torch.device,
    ctx: DistContext = SINGLE,
    precision: str = "fp32",
) -> dict[str, float]:
    """Validation record: loss parts (per-batch means weighted by batch size), goal_nll (nats),
    top1_fde_m (metres, lane-filtered argmax goal vs the true endpoint), lane_filter_recall (share of labelled
    samples whose true goal survives lane filtering), samples; over the batches of every rank of `ctx`.

    The sums stay on `device` and are read once at the end."""
    was_training = model.training
    model.eval()
    sums = torch.zeros(len(TOTALS), dtype=torch.float64, device=device)
    with torch.no_grad():
        for batch in batches:
            metrics = batch_metrics(model, batch.to(device, non_blocking=True), precision)
            sums += torch.stack([metrics[k] for k in TOTALS]).double()
    model.train(was_training)
    totals = reduce_sums(ctx, dict(zip(TOTALS, sums.tolist(), strict=True)))
    n, labelled, future = (max(totals.get(k, 0.0), 1.0) for k in ("samples", "labelled", "with_future"))
    record = {k: totals.get(f"{k}_sum", 0.0) / n for k in ("loss", "lane", "goal", "completion")}
    record.update(
        goal_nll=totals.get("goal_nll_sum", 0.0) / labelled,
        top1_fde_m=totals.get("top1_fde_sum", 0.0) / future,
        lane_filter_recall=totals.get("survived_sum", 0.0) / labelled,
        samples=int(totals.get("samples", 0.0)),
    )
    return record
