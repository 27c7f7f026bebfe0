"""Online refinement of a predicted goal set on its heatmap: best-improvement swaps onto the heatmap's cells.

Start: the K goals the set predictor chose (head chosen on the heatmap, model/setpred_heads.py). The objective
is the offline optimiser's MR objective on the same points (optimize/objective.prepare_heatmap: each cell with
normalised probability >= 1e-3 split into 3 x 3 sub-goals): the weight farther than `radius_m` from every goal.
Each pass evaluates every move "goal k -> option m" at once and makes the single best one if it lowers that
weight, so it never rises. Options: first the `options` most probable kept cells (their centres), then, for a
few passes, each goal's 8 neighbours one sub-goal step away. Shapes: B samples, P points (9 per kept cell), K
goals, M options; one pass is a (K, P) x (P, M) product per sample, memory (B, P, M), M bounded by `options`.

Issue 16: the learned heads alone stay ~1.3x the optimiser's miss rate at 10,000 training scenarios; this closes
part of the rest online (docs/benchmarks.md, issue 16 section 3d).
"""

from __future__ import annotations

import torch


def sub_points(
    heat_goals: torch.Tensor, probs: torch.Tensor, mask: torch.Tensor, *, min_prob: float, subdivide: int,
    cell_size_m: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:  # fmt: skip
    """The optimiser's heatmap points (optimize/objective.prepare_heatmap, batched): points (B, C * S^2, 2)
    metres, the S x S sub-goals of each kept cell (normalised probability >= min_prob; the most probable cell
    always kept), and weights (B, C * S^2) summing to 1; C is the most cells a sample of the batch keeps, and a
    sample with fewer has points of weight 0 after its own. Also the kept cells (B, C, 2) metres, most
    probable first, and which are real (B, C) bool."""
    p = torch.where(mask, probs, torch.zeros_like(probs)).to(heat_goals.dtype)
    p = p / p.sum(dim=1, keepdim=True).clamp_min(1e-30)
    keep = mask & (p >= min_prob)
    keep[torch.arange(len(p), device=p.device), p.argmax(dim=1)] |= mask.any(dim=1)
    step = cell_size_m / subdivide
    ticks = (torch.arange(subdivide, dtype=heat_goals.dtype, device=heat_goals.device) - (subdivide - 1) / 2) * step
    offsets = torch.stack(torch.meshgrid(ticks, ticks, indexing="ij"), dim=-1).reshape(-1, 2)  # (S^2, 2)
    width = max(int(keep.sum(dim=1).max()), 1) if keep.numel() else 1  # the cells kept, at most, per sample
    order = torch.where(keep, p, torch.full_like(p, -1.0)).argsort(dim=1, descending=True)[:, :width]
    cells = heat_goals.gather(1, order[..., None].expand(-1, -1, 2))
    cell_p = torch.where(keep.gather(1, order), p.gather(1, order), torch.zeros_like(order, dtype=p.dtype))
    points = (cells[:, :, None, :] + offsets).flatten(1, 2)
    weights = cell_p.repeat_interleave(len(offsets), dim=1)
    return points, weights / weights.sum(dim=1, keepdim=True).clamp_min(1e-30), cells, cell_p > 0


def _within(a: torch.Tensor, b: torch.Tensor, radius_m: float) -> torch.Tensor:
    """(B, P, M) bool: point a[:, p] at most radius_m from b[:, m]; a (B, P, 2), b (B, M, 2) metres.

    Squared differences, compared with radius_m^2: exact where the distance is (a goal exactly at the radius
    from a lattice point, common here, counts as hit, as in the optimiser), with no |a|^2 + |b|^2 - 2ab
    cancellation (torch.cdist's shortcut) and faster than cdist's direct mode at these sizes."""
    dx = a[:, :, None, 0] - b[:, None, :, 0]
    dy = a[:, :, None, 1] - b[:, None, :, 1]
    return dx * dx + dy * dy <= radius_m * radius_m


def _coverage(goals: torch.Tensor, points: torch.Tensor, weights: torch.Tensor, radius_m: float) -> tuple[
    torch.Tensor, torch.Tensor
]:  # fmt: skip
    """The missed weight (B,) of goals (B, K, 2), and per goal (B, P, K) the weight of each point that no
    other goal covers (what removing goal k leaves missed, besides what is missed already)."""
    dtype = points.dtype
    cover = _within(points, goals, radius_m).to(dtype)  # (B, P, K)
    count = cover.sum(dim=2, keepdim=True)
    current = (weights * (count[..., 0] == 0).to(dtype)).sum(dim=1)
    return current, (count - cover == 0).to(dtype) * weights[..., None]


def _apply(
    goals: torch.Tensor, miss: torch.Tensor, current: torch.Tensor, options: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Make the best move of miss (B, K, M) (goal k -> options (B, K or 1, M, 2)) where it beats current (B,);
    the new goals (B, K, 2) and which samples changed (B,)."""
    best, where = miss.flatten(1).min(dim=1)
    better = best < current - 1e-9
    m = miss.shape[2]
    rows = torch.arange(len(goals), device=goals.device)
    k, j = where // m, where % m
    swapped = goals.clone()
    swapped[rows, k] = options[rows, k if options.shape[1] > 1 else 0, j]
    return torch.where(better[:, None, None], swapped, goals), better


def _best_swap(
    goals: torch.Tensor, points: torch.Tensor, weights: torch.Tensor, options: torch.Tensor, usable: torch.Tensor,
    radius_m: float, missed_by_option: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """One best-improvement pass: goals (B, K, 2) with the best swap "goal k -> option m" made where it lowers
    the missed weight, and which samples changed (B,). options (B, M, 2) metres, shared by the goals; usable
    (B, M) bool; missed_by_option (B, P, M) float: point p farther than radius_m from option m."""
    current, alone = _coverage(goals, points, weights, radius_m)
    miss = torch.einsum("bnk,bnm->bkm", alone, missed_by_option)  # (B, K, M): missed weight after each swap
    return _apply(goals, miss.masked_fill(~usable[:, None, :], float("inf")), current, options[:, None])


def _best_nudge(
    goals: torch.Tensor, points: torch.Tensor, weights: torch.Tensor, ring: torch.Tensor, radius_m: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """One best-improvement pass over moves of each goal (B, K, 2) by an offset of ring (R, 2) metres (each
    goal's own R options); the new goals and which samples changed (B,)."""
    moves = goals[:, :, None, :] + ring  # (B, K, R, 2)
    current, alone = _coverage(goals, points, weights, radius_m)
    dx = points[:, None, :, None, 0] - moves[:, :, None, :, 0]  # (B, K, P, R)
    dy = points[:, None, :, None, 1] - moves[:, :, None, :, 1]
    missed = (dx * dx + dy * dy > radius_m * radius_m).to(points.dtype)
    miss = torch.matmul(alone.transpose(1, 2)[:, :, None, :], missed)[:, :, 0, :]  # (B, K, R)
    return _apply(goals, miss, current, moves)


def swap_refine(
    goals: torch.Tensor,
    heat_goals: torch.Tensor,
    probs: torch.Tensor,
    mask: torch.Tensor,
    *,
    radius_m: float = 2.0,
    cell_size_m: float = 1.0,
    options: int = 128,
    passes: int = 8,
    nudges: int = 4,
    nudge_levels: int = 3,
    min_prob: float = 1e-3,
    subdivide: int = 3,
) -> torch.Tensor:
    """(B, K, 2) metres: `goals` (B, K, 2) after best-improvement swaps onto the `options` most probable kept
    cells (at most `passes`), then moves of a goal by one sub-goal step (cell_size_m / subdivide, 8 directions; at most
    `nudges` passes), each lowering the missed weight of the optimiser's points (`sub_points`).

    heat_goals: (B, N, 2) metres, the lattice's cell centres (cell_size_m apart); probs, mask: (B, N). A sample
    whose best move does not lower its missed weight keeps its set; samples without goals are returned as given.
    """
    dtype = heat_goals.dtype
    points, weights, cells, real = sub_points(heat_goals, probs, mask, min_prob=min_prob, subdivide=subdivide,
                                              cell_size_m=cell_size_m)  # fmt: skip
    cells, real = cells[:, :options], real[:, :options]
    missed_by_cell = (~_within(points, cells, radius_m)).to(dtype)  # (B, P, M), the same every pass
    out = goals.to(dtype).clone()
    for _ in range(passes):
        out, better = _best_swap(out, points, weights, cells, real, radius_m, missed_by_cell)
        if not bool(better.any()):
            break
    unit = torch.tensor([[dx, dy] for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy], dtype=dtype,
                        device=out.device)  # fmt: skip
    for level in range(nudge_levels):  # coarse to fine: steps of a sub-goal, then halved
        ring = unit * (cell_size_m / subdivide / 2**level)
        for _ in range(nudges):
            out, better = _best_nudge(out, points, weights, ring, radius_m)
            if not bool(better.any()):
                break
    return out.to(goals.dtype)
