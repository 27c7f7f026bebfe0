"""Expected goal-set metrics against a known endpoint distribution (weighted draws of the true endpoint)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dtnt_pipeline.metrics.displacement import MISS_THRESHOLD_M

_DRAW_CHUNK = 1 << 16  # draws per block in expected_goal_metrics (bounds memory at ~chunk * K * 16 bytes)


@dataclass(frozen=True)
class RaggedPoints:
    """Per-sample point sets of varying size: sample b owns ``values[offsets[b]:offsets[b + 1]]``.

    values: (N_total, 2) float64 metres; offsets: (B + 1,) int64, non-decreasing, starting at 0 (a pyarrow
    list column gives both directly: flattened values and its ``offsets``).
    """

    values: np.ndarray
    offsets: np.ndarray

    @classmethod
    def from_list(cls, arrays: Sequence[np.ndarray]) -> RaggedPoints:
        """From B arrays of shape (N_b, 2) metres (N_b may be 0)."""
        parts = [np.asarray(a, dtype=np.float64).reshape(-1, 2) for a in arrays]
        counts = np.array([len(p) for p in parts], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        values = np.concatenate(parts) if parts else np.zeros((0, 2))
        return cls(values=values, offsets=offsets)

    def owner(self) -> np.ndarray:
        """(N_total,) int64 sample index of each point."""
        counts: np.ndarray = np.diff(np.asarray(self.offsets, dtype=np.int64))
        return np.repeat(np.arange(len(counts), dtype=np.int64), counts)


def _as_ragged(draws: RaggedPoints | Sequence[np.ndarray], num_samples: int) -> RaggedPoints:
    """Checked RaggedPoints for num_samples samples with finite (N_total, 2) values."""
    ragged = draws if isinstance(draws, RaggedPoints) else RaggedPoints.from_list(draws)
    values = np.asarray(ragged.values, dtype=np.float64).reshape(-1, 2)
    offsets = np.asarray(ragged.offsets, dtype=np.int64)
    if len(offsets) != num_samples + 1 or offsets[0] != 0 or offsets[-1] != len(values):
        raise ValueError("endpoint_draws must hold one (N_b, 2) set per goal set")
    if np.any(np.diff(offsets) < 0) or not np.isfinite(values).all():
        raise ValueError("endpoint_draws offsets must be non-decreasing and values finite")
    return RaggedPoints(values=values, offsets=offsets)


def _draw_weights(weights: np.ndarray | Sequence[np.ndarray] | None, num_draws: int) -> np.ndarray:
    """(N_total,) non-negative weights, ones when None."""
    if weights is None:
        return np.ones(num_draws)
    if isinstance(weights, np.ndarray):
        w = weights.astype(np.float64).reshape(-1)
    else:
        w = np.concatenate([np.asarray(x, dtype=np.float64).reshape(-1) for x in weights] or [np.zeros(0)])
    if w.shape != (num_draws,) or not np.isfinite(w).all() or np.any(w < 0):
        raise ValueError("draw_weights must be finite, non-negative and match endpoint_draws")
    return w


def _min_goal_distance(goals: np.ndarray, points: np.ndarray, owner: np.ndarray) -> np.ndarray:
    """(N,) distance (m) from each point to the nearest finite goal of its sample (inf if it has none)."""
    out = np.empty(len(points))
    for start in range(0, len(points), _DRAW_CHUNK):
        part = slice(start, start + _DRAW_CHUNK)
        g = goals[owner[part]]  # (n, K, 2)
        d = np.hypot(g[..., 0] - points[part, None, 0], g[..., 1] - points[part, None, 1])
        out[part] = np.where(np.isnan(d), np.inf, d).min(axis=1, initial=np.inf)
    return out


def expected_goal_metrics(
    goal_sets: np.ndarray,
    endpoint_draws: RaggedPoints | Sequence[np.ndarray],
    *,
    miss_threshold_m: float = MISS_THRESHOLD_M,
    draw_weights: np.ndarray | Sequence[np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """Expected miss rate and minFDE of each goal set under a known endpoint distribution (the oracle).

    E[miss] = sum_i w_i [min_k ||g_k - y_i|| > threshold] / sum_i w_i and
    E[minFDE] = sum_i w_i min_k ||g_k - y_i|| / sum_i w_i over the sample's draws y_i (weights 1 for samples
    from truth.parquet, or heatmap probabilities h(c_i)). The miss is strict, as in `displacement_metrics`.

    Args:
        goal_sets: (B, K, 2) float metres; NaN rows pad sets with fewer than K goals.
        endpoint_draws: B sets of (N_b, 2) endpoints, metres, in the goals' frame (list or RaggedPoints).
        miss_threshold_m: miss distance, metres.
        draw_weights: optional non-negative weights, (N_total,) flat or B arrays of (N_b,).

    Returns:
        ``{"expected_MR": (B,), "expected_minFDE": (B,)}`` float64 (fraction, metres); NaN for a sample with
        no finite goal, no draw, or zero total weight.
    """
    goals = np.asarray(goal_sets, dtype=np.float64)
    if goals.ndim != 3 or goals.shape[-1] != 2:
        raise ValueError(f"goal_sets must be (B, K, 2), got {goals.shape}")
    b = goals.shape[0]
    draws = _as_ragged(endpoint_draws, b)
    owner = draws.owner()
    weights = _draw_weights(draw_weights, len(owner))
    has_goal = np.asarray(np.isfinite(goals).all(-1).any(-1))
    dmin = np.where(has_goal[owner], _min_goal_distance(goals, draws.values, owner), 0.0)
    total = np.bincount(owner, weights=weights, minlength=b)
    ok = has_goal & (total > 0)
    denom = np.where(ok, total, 1.0)
    fde = np.bincount(owner, weights=weights * dmin, minlength=b) / denom
    miss = np.bincount(owner, weights=weights * (dmin > miss_threshold_m), minlength=b) / denom
    return {"expected_MR": np.where(ok, miss, np.nan), "expected_minFDE": np.where(ok, fde, np.nan)}
