"""Greedy non-maximum suppression of goal candidates (the NMS baseline of the paper's ablation).

Rule: take the most probable remaining goal, suppress every remaining goal closer than ``threshold_m`` to it
(strictly closer: the paper regards "two points with a distance less than the threshold" as the same point,
so a goal exactly at the threshold survives), repeat. When fewer than k goals are picked before none
remain, the rest is filled with the most probable goals not yet selected (suppressed ones), in descending
probability. Equal probabilities are broken by the lower index, both in the greedy pass and in the fill.
Each of the k steps is vectorised over samples and goals; there is no per-goal Python loop.
"""

from __future__ import annotations

import numpy as np


def _available(goals: np.ndarray, probs: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """(B, N) bool: goal is usable (valid, finite point, finite probability)."""
    avail = np.isfinite(goals).all(-1) & np.isfinite(probs)
    if valid is not None:
        avail &= np.asarray(valid, dtype=bool)
    return avail


def _greedy_pass(
    goals: np.ndarray, score: np.ndarray, avail: np.ndarray, k: int, threshold_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Greedy NMS picks: (B, k) int64 indices (-1 after the candidates run out) and (B, N) taken mask."""
    b, n = score.shape
    rows = np.arange(b)
    selected = np.full((b, k), -1, dtype=np.int64)
    taken = np.zeros((b, n), dtype=bool)
    alive = avail.copy()
    for step in range(k):
        has = np.asarray(alive.any(axis=1))
        if not has.any():
            break
        j = np.argmax(np.where(alive, score, -np.inf), axis=1)  # first maximum: lower index wins ties
        selected[has, step] = j[has]
        taken[rows[has], j[has]] = True
        centre = goals[rows, j]  # (B, 2)
        near = np.hypot(goals[..., 0] - centre[:, :1], goals[..., 1] - centre[:, 1:]) < threshold_m
        alive &= ~(near & has[:, None])
        alive[rows[has], j[has]] = False
    return selected, taken


def _fill(selected: np.ndarray, score: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """Fill the -1 tail of each row with the most probable candidates, descending (stable)."""
    k = selected.shape[1]
    count = (selected >= 0).sum(axis=1)
    order = np.argsort(-np.where(candidates, score, -np.inf), axis=1, kind="stable")
    rank = np.arange(k)[None, :] - count[:, None]  # position among the fill goals
    use = (rank >= 0) & (rank < candidates.sum(axis=1)[:, None])
    filler = np.take_along_axis(order, np.clip(rank, 0, max(order.shape[1] - 1, 0)), axis=1)
    return np.where(use, filler, selected)


def nms_select_batch(
    goals: np.ndarray,
    probs: np.ndarray,
    *,
    k: int,
    threshold_m: float,
    valid: np.ndarray | None = None,
) -> np.ndarray:
    """Greedy NMS for a batch (rule in the module docstring).

    Args:
        goals: (B, N, 2) float goal positions, metres; rows with NaN are ignored.
        probs: (B, N) float goal probabilities (any monotone score); NaN entries are ignored.
        k: goals to select per sample.
        threshold_m: suppression radius, metres (goals strictly closer than this are suppressed).
        valid: optional (B, N) bool, False for padding.

    Returns:
        (B, k) int64 indices on the N axis in selection order (greedy picks, then fill); -1 where a sample
        has fewer than k usable goals.
    """
    goals = np.asarray(goals, dtype=np.float64)
    probs = np.asarray(probs, dtype=np.float64)
    if goals.ndim != 3 or goals.shape[-1] != 2 or probs.shape != goals.shape[:2]:
        raise ValueError(f"goals must be (B, N, 2) and probs (B, N), got {goals.shape} and {probs.shape}")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    avail = _available(goals, probs, valid)
    score = np.where(avail, probs, -np.inf)
    selected, taken = _greedy_pass(goals, score, avail, k, threshold_m)
    if goals.shape[1] == 0:
        return selected
    return _fill(selected, score, avail & ~taken)


def nms_select(goals: np.ndarray, probs: np.ndarray, *, k: int, threshold_m: float) -> np.ndarray:
    """Greedy NMS for one sample (rule in the module docstring).

    Args:
        goals: (N, 2) float goal positions, metres.
        probs: (N,) float goal probabilities.
        k: goals to select.
        threshold_m: suppression radius, metres.

    Returns:
        (k,) int64 indices into goals in selection order; shorter, (M,), only when M < k goals are usable.
    """
    picked = nms_select_batch(np.asarray(goals)[None], np.asarray(probs)[None], k=k, threshold_m=threshold_m)
    return picked[0][picked[0] >= 0]
