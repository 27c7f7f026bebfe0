"""Candidate selection of the Argoverse displacement metrics: input checks, top-k by probability, renormalising.

The conventions are those of metrics/displacement.py (its docstring states them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TopK:
    """The kept candidates of every sample, in kept order (k' = min(k, K))."""

    pred: np.ndarray  # (B, k', T, 2) float64 metres
    probs: np.ndarray  # (B, k') float64, renormalised over present candidates, 0 where absent
    present: np.ndarray  # (B, k') bool
    order: np.ndarray  # (B, k') int64, index of each kept candidate on the input K axis


def validate_inputs(
    pred: np.ndarray, probs: np.ndarray | None, gt: np.ndarray, gt_valid: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """Arrays as float64 / bool with checked shapes; the validity mask also drops non-finite GT points."""
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.ndim != 4 or pred.shape[-1] != 2:
        raise ValueError(f"pred must be (B, K, T, 2), got {pred.shape}")
    b, k, t, _ = pred.shape
    if t == 0:
        raise ValueError("pred and gt need at least one future step")
    if gt.shape != (b, t, 2):
        raise ValueError(f"gt must be {(b, t, 2)}, got {gt.shape}")
    valid = np.isfinite(gt).all(-1)
    if gt_valid is not None:
        gt_valid = np.asarray(gt_valid, dtype=bool)
        if gt_valid.shape != (b, t):
            raise ValueError(f"gt_valid must be {(b, t)}, got {gt_valid.shape}")
        valid &= gt_valid
    if probs is not None:
        probs = np.asarray(probs, dtype=np.float64)
        if probs.shape != (b, k):
            raise ValueError(f"probs must be {(b, k)}, got {probs.shape}")
        if np.any(probs < 0):
            raise ValueError("probs must be non-negative")
    return pred, probs, gt, valid


def renormalise(p: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """(B, k) probabilities summing to 1 over kept entries per row; uniform where a row sums to 0."""
    total = p.sum(axis=1, keepdims=True)
    count = np.maximum(kept.sum(axis=1, keepdims=True), 1)
    uniform = np.where(kept, 1.0 / count, 0.0)
    return np.where(total > 0, p / np.where(total > 0, total, 1.0), uniform)


def select_top_k(pred: np.ndarray, probs: np.ndarray | None, valid: np.ndarray, k: int) -> TopK:
    """Keep the k most probable present candidates (stable), or the first k present ones without probs."""
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    present = (np.isfinite(pred).all(-1) | ~valid[:, None, :]).all(-1)
    raw = np.ones(present.shape) if probs is None else probs
    present &= np.isfinite(raw)
    key = np.where(present, raw, -np.inf)
    order = np.argsort(-key, axis=1, kind="stable")[:, :k]
    kept = np.take_along_axis(present, order, axis=1)
    p = np.where(kept, np.take_along_axis(raw, order, axis=1), 0.0)
    kept_pred = np.take_along_axis(pred, order[:, :, None, None], axis=1)
    return TopK(pred=kept_pred, probs=renormalise(p, kept), present=kept, order=order)
