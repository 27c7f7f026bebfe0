"""model/setpred_refine.py: the online swap refinement (issue 16) against the optimiser's own objective
(optimize/objective.py, numpy float64) and a brute-force enumeration of the swaps."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dtnt_pipeline.model.setpred_heads import choose_heads
from dtnt_pipeline.model.setpred_net import SetPrediction
from dtnt_pipeline.model.setpred_refine import _best_nudge, _best_swap, sub_points, swap_refine
from dtnt_pipeline.optimize import expected_errors, prepare_heatmap

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _heatmaps(seed: int, b: int = 3, n: int = 40) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Lattice heatmaps (1 m cells) with two or three blobs, float64, some padding."""
    rng = np.random.default_rng(seed)
    goals = np.zeros((b, n, 2))
    probs = np.zeros((b, n))
    mask = np.zeros((b, n), dtype=bool)
    for i in range(b):
        centres = rng.uniform(-12, 12, (int(rng.integers(2, 4)), 2))
        draws = centres[rng.integers(0, len(centres), 200)] + rng.normal(0, 1.5, (200, 2))
        cells = np.unique(np.round(draws), axis=0)
        cells = cells[: n - i * 5]
        d = np.min(np.linalg.norm(cells[:, None] - centres[None], axis=2), axis=1)
        goals[i, : len(cells)], probs[i, : len(cells)], mask[i, : len(cells)] = cells, np.exp(-d), True
    return torch.from_numpy(goals), torch.from_numpy(probs), torch.from_numpy(mask)


def _objective(goals: np.ndarray, heat: np.ndarray, probs: np.ndarray) -> float:
    """The offline optimiser's expected miss of one set (K, 2) on one heatmap (its numpy code)."""
    points, weights = prepare_heatmap(heat, probs)
    return float(expected_errors(goals[None], points, weights)[0][0])


def test_sub_points_are_the_optimisers_points() -> None:
    goals, probs, mask = _heatmaps(0)
    probs[0, 3] = 1e-6  # a cell under min_prob: dropped
    for cell in (1.0, 0.5):
        points, weights, cells, real = sub_points(goals, probs, mask, min_prob=1e-3, subdivide=3, cell_size_m=cell)
        for b in range(3):
            want_p, want_w = prepare_heatmap(goals[b][mask[b]].numpy(), probs[b][mask[b]].numpy(), cell_size_m=cell)
            have = weights[b].numpy() > 0
            got = sorted(
                zip(map(tuple, points[b].numpy()[have].round(9)), weights[b].numpy()[have].round(12), strict=True)
            )
            want = sorted(zip(map(tuple, want_p.round(9)), want_w.round(12), strict=True))
            assert got == want
            assert int(real[b].sum()) == len(want_p) // 9
            kept = probs[b][mask[b]].numpy()
            assert cells[b, 0].tolist() == goals[b][mask[b]][int(np.argmax(kept))].tolist()  # most probable first


def test_one_pass_makes_the_brute_force_best_swap() -> None:
    goals, probs, mask = _heatmaps(1)
    rng = np.random.default_rng(2)
    start = torch.from_numpy(rng.uniform(-12, 12, (3, 4, 2)))
    points, weights, cells, real = sub_points(goals, probs, mask, min_prob=1e-3, subdivide=3, cell_size_m=1.0)
    far = np.sqrt(((points.numpy()[:, :, None] - cells.numpy()[:, None]) ** 2).sum(-1)) > 2.0
    out, better = _best_swap(start, points, weights, cells, real, 2.0, torch.from_numpy(far.astype(np.float64)))
    for b in range(3):
        pts, w = points[b].numpy(), weights[b].numpy()

        def missed(s: np.ndarray, pts: np.ndarray = pts, w: np.ndarray = w) -> float:
            d = np.sqrt(((pts[:, None] - s[None]) ** 2).sum(-1)).min(1)
            return float(w[d > 2.0].sum())

        now = missed(start[b].numpy())
        trials = {}
        for k in range(4):
            for m in np.flatnonzero(real[b].numpy()):
                s = start[b].numpy().copy()
                s[k] = cells[b, m].numpy()
                trials[(k, m)] = missed(s)
        best = min(trials.values())
        if best < now - 1e-9:
            assert bool(better[b]) and missed(out[b].numpy()) == pytest.approx(best, abs=1e-12)
            assert int((out[b] != start[b]).any(dim=1).sum()) == 1  # one goal moved
        else:
            assert not bool(better[b]) and torch.equal(out[b], start[b])


def test_one_nudge_pass_makes_the_brute_force_best_move() -> None:
    goals, probs, mask = _heatmaps(6)
    start = torch.from_numpy(np.random.default_rng(7).uniform(-12, 12, (3, 4, 2)))
    points, weights, _, _ = sub_points(goals, probs, mask, min_prob=1e-3, subdivide=3, cell_size_m=1.0)
    ring = torch.tensor([[0.5, 0.0], [0.0, -0.25], [-1.0, 1.0]], dtype=torch.float64)
    out, better = _best_nudge(start, points, weights, ring, 2.0)
    for b in range(3):
        pts, w = points[b].numpy(), weights[b].numpy()

        def missed(s: np.ndarray, pts: np.ndarray = pts, w: np.ndarray = w) -> float:
            return float(w[np.sqrt(((pts[:, None] - s[None]) ** 2).sum(-1)).min(1) > 2.0].sum())

        trials = []
        for k in range(4):
            for r in ring.numpy():
                s = start[b].numpy().copy()
                s[k] += r
                trials.append((missed(s), k, tuple(s[k])))
        best = min(t[0] for t in trials)
        if best < missed(start[b].numpy()) - 1e-9:
            assert bool(better[b]) and missed(out[b].numpy()) == pytest.approx(best, abs=1e-12)
            moved = int((out[b] != start[b]).any(dim=1).nonzero()[0, 0])
            assert (best, moved, tuple(out[b, moved].tolist())) in [(t[0], t[1], t[2]) for t in trials]
        else:
            assert not bool(better[b]) and torch.equal(out[b], start[b])


def test_refinement_never_raises_the_optimisers_objective_and_finds_the_second_mode() -> None:
    goals, probs, mask = _heatmaps(3)
    for seed in range(3):
        start = torch.from_numpy(np.random.default_rng(seed).uniform(-12, 12, (3, 6, 2)))
        out = swap_refine(start, goals, probs, mask, passes=5, nudges=2)
        for b in range(3):
            heat, p = goals[b][mask[b]].numpy(), probs[b][mask[b]].numpy()
            assert _objective(out[b].numpy(), heat, p) <= _objective(start[b].numpy(), heat, p) + 1e-12
    # two equal modes 30 m apart, all six goals on the left one: the refinement moves goals onto the right one
    cells = np.array([[x + dx, dy] for x in (-15.0, 15.0) for dx in (-1, 0, 1) for dy in (-1, 0, 1)])
    heat, p = torch.from_numpy(cells)[None], torch.full((1, len(cells)), 1.0 / len(cells), dtype=torch.float64)
    left = torch.tensor([[[-15.0, 0.0], [-14.0, 0.0], [-16.0, 0.0], [-15.0, 1.0], [-15.0, -1.0], [-14.0, 1.0]]],
                        dtype=torch.float64)  # fmt: skip
    out = swap_refine(left, heat, p, torch.ones(1, len(cells), dtype=torch.bool))
    assert (out[0, :, 0] > 0).any()
    assert _objective(out[0].numpy(), cells, p[0].numpy()) == 0.0 < _objective(left[0].numpy(), cells, p[0].numpy())


def test_a_point_exactly_at_the_radius_is_covered() -> None:
    """Two cells 4 m apart and one goal half-way: both exactly 2.0 m away count as hit, as in the optimiser (a
    miss is strictly farther), so the set misses nothing and stays; were they missed, a swap onto either cell
    would help."""
    heat = torch.tensor([[[1001.0, 2003.0], [1005.0, 2003.0]]])
    probs = torch.tensor([[0.5, 0.5]])
    goals = torch.tensor([[[1003.0, 2003.0]]])
    out = swap_refine(goals, heat, probs, torch.ones(1, 2, dtype=torch.bool), subdivide=1)
    assert torch.equal(out, goals)


def test_a_move_that_does_not_help_is_not_made() -> None:
    """Six goals that already cover every point (three of them redundant): every swap or nudge is neutral or
    worse, so the set comes back as given."""
    cells = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [10.0, 0.0], [11.0, 0.0]]])
    probs = torch.tensor([[0.25, 0.25, 0.25, 0.25]])
    goals = torch.tensor([[[0.5, 0.0], [10.5, 0.0], [0.0, 0.2], [10.0, -0.2], [1.0, 0.3], [11.0, 0.1]]])
    out = swap_refine(goals, cells, probs, torch.ones(1, 4, dtype=torch.bool))
    assert torch.equal(out, goals)


def test_refined_head_choice_refines_the_heatmap_choice() -> None:
    goals, probs, mask = _heatmaps(4)
    rng = np.random.default_rng(5)
    prediction = SetPrediction(torch.from_numpy(rng.uniform(-12, 12, (3, 4, 6, 2))), torch.zeros(3, 4))
    chosen = choose_heads(prediction, goals, probs, mask, "heatmap")
    refined = choose_heads(prediction, goals, probs, mask, "refined", cell_size_m=0.5)
    torch.testing.assert_close(refined, swap_refine(chosen, goals, probs, mask, cell_size_m=0.5))
    assert not torch.equal(refined, chosen)
