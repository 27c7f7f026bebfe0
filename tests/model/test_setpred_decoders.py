"""model/setpred_decoders.py: the candidate decoder (issue 16) against brute forces and hand-worked cases; the
paper's regressor kept as the default."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dtnt_pipeline.model.setpred_decoders import CandidateChoice, peak_indices
from dtnt_pipeline.model.setpred_net import GoalSetPredictor, SetPrediction, SetPredictorConfig, set_loss

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CANDIDATES = SetPredictorConfig(heads=3, k=2, hidden=16, decoder="candidates", candidates=5, candidate_radius_m=2.5)


def _brute_peaks(pos: np.ndarray, logp: np.ndarray, mask: np.ndarray, count: int, r: float) -> list[int]:
    """Greedy NMS one goal at a time: the most probable alive goal (lowest index on ties), then every alive
    goal strictly closer than r to it dies."""
    alive = [i for i in range(len(logp)) if mask[i]]
    picks = []
    while alive and len(picks) < count:
        best = max(alive, key=lambda i: (logp[i], -i))
        picks.append(best)
        alive = [i for i in alive if i != best and np.hypot(*(pos[i] - pos[best])) >= r]
    return picks


def test_peaks_match_a_one_goal_at_a_time_nms() -> None:
    rng = np.random.default_rng(3)
    pos = np.round(rng.uniform(-8, 8, (4, 60, 2)))  # a lattice: ties in distance and exact-radius neighbours
    logp = np.round(rng.normal(0, 1, (4, 60)), 1)  # ties in probability
    mask = rng.uniform(0, 1, (4, 60)) > 0.3
    mask[3, 5:] = False  # few goals: the peaks run out
    for count, r in ((8, 2.0), (40, 1.0), (12, 3.0)):
        index, valid = peak_indices(torch.from_numpy(pos), torch.from_numpy(logp), torch.from_numpy(mask), count, r)
        for b in range(4):
            want = _brute_peaks(pos[b], logp[b], mask[b], count, r)
            assert index[b, : len(want)].tolist() == want, (count, r, b)
            assert valid[b].tolist() == [True] * len(want) + [False] * (count - len(want))
            assert (index[b, len(want) :] == 0).all()


def test_a_goal_exactly_at_the_radius_survives() -> None:
    pos = torch.tensor([[[0.0, 0.0], [1.2, 1.6], [0.9, 1.2]]])  # 2.0 m and 1.5 m from the first
    logp = torch.tensor([[0.0, -1.0, -0.5]])
    index, valid = peak_indices(pos, logp, torch.ones(1, 3, dtype=torch.bool), 3, 2.0)
    assert index[0, :2].tolist() == [0, 1] and valid[0].tolist() == [True, True, False]


def test_choice_goals_are_the_chosen_candidates_plus_both_offsets() -> None:
    rng = np.random.default_rng(0)
    positions, cand_off = rng.normal(0, 5, (2, 4, 2)), rng.normal(0, 1, (2, 4, 2))
    query_off, index = rng.normal(0, 1, (2, 3, 2, 2)), rng.integers(0, 4, (2, 3, 2))
    as_t = torch.from_numpy
    choice = CandidateChoice(torch.zeros(2, 3, 2, 4), as_t(index), as_t(positions), as_t(cand_off), as_t(query_off),
                             torch.ones(2, 4, dtype=torch.bool))  # fmt: skip
    goals = choice.goals().numpy()
    for b, h, k in np.ndindex(2, 3, 2):
        i = index[b, h, k]
        np.testing.assert_allclose(goals[b, h, k], positions[b, i] + cand_off[b, i] + query_off[b, h, k])


def test_candidate_loss_hand_worked() -> None:
    """Head 1 is the best; its goal 0's label is nearest the masked candidate 2, so its target is candidate 0;
    goal 1's target is candidate 1. Loss = the two cross-entropies + the L1 of candidate + offsets - label."""
    scores = torch.zeros(1, 2, 2, 3)
    scores[0, 1, 0] = torch.tensor([0.0, 1.0, -1e9])  # the masked candidate at the mask value, as forward does
    scores[0, 1, 1] = torch.tensor([2.0, 0.0, -1e9])
    positions = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [4.0, 0.0]]])
    cand_off = torch.tensor([[[0.5, 0.0], [0.0, -0.5], [9.0, 9.0]]])
    query_off = torch.zeros(1, 2, 2, 2)
    query_off[0, 1] = torch.tensor([[0.0, 0.25], [1.0, 0.0]])
    mask = torch.tensor([[True, True, False]])
    choice = CandidateChoice(scores, scores.argmax(-1), positions, cand_off, query_off, mask)
    prediction = SetPrediction(choice.goals(), torch.zeros(1, 2), choice)
    labels = torch.tensor([[[3.0, 0.0], [9.0, 1.0]]])
    got = set_loss(prediction, torch.tensor([1]), labels).item()
    s0, s1 = scores[0, 1, 0, :2], scores[0, 1, 1, :2]
    ce0 = torch.logsumexp(s0, 0) - s0[0]
    ce1 = torch.logsumexp(s1, 0) - s1[1]
    l1 = abs(0.5 - 3.0) + abs(0.25 - 0.0) + abs(10.0 + 1.0 - 9.0) + abs(-0.5 - 1.0)
    assert got == pytest.approx((ce0 + ce1).item() + l1, rel=1e-6)


def test_candidate_decoder_shapes_padding_and_peaks_only() -> None:
    torch.manual_seed(0)
    model = GoalSetPredictor(CANDIDATES).eval()
    rng = np.random.default_rng(1)
    goals = torch.from_numpy(rng.uniform(-15, 15, (2, 40, 2))).float()
    probs = torch.from_numpy(rng.uniform(0.01, 1, (2, 40))).float()
    mask = torch.ones(2, 40, dtype=torch.bool)
    mask[1, 25:] = False
    with torch.no_grad():
        pred = model.predict(goals, probs, mask)
        alone = model.predict(goals[1:, :25], probs[1:, :25], mask[1:, :25])
        moved = goals.clone()
        moved[~mask] = 1e4
        padded = model.predict(moved, probs, mask)
    assert pred.goals.shape == (2, 3, 2, 2) and pred.logits.shape == (2, 3) and pred.choice is not None
    assert pred.choice.scores.shape == (2, 3, 2, 5)
    torch.testing.assert_close(alone.goals[0], pred.goals[1], atol=1e-4, rtol=0)
    torch.testing.assert_close(padded.goals, pred.goals, atol=1e-4, rtol=0)
    # every goal is a peak of its heatmap plus the offsets
    peaks, _ = peak_indices(goals, probs.log(), mask, 5, 2.5)
    chosen = pred.choice.positions.gather(1, pred.choice.index.reshape(2, 6, 1).expand(-1, -1, 2))
    peak_points = goals.gather(1, peaks[..., None].expand(-1, -1, 2))
    assert torch.cdist(chosen, peak_points).min(dim=2).values.max() < 1e-5


def test_the_regressor_stays_the_default_and_a_bad_decoder_is_refused() -> None:
    assert SetPredictorConfig().decoder == "regress"
    assert not hasattr(GoalSetPredictor(SetPredictorConfig(hidden=8)), "candidates")
    with pytest.raises(ValueError, match="decoder must be one of"):
        SetPredictorConfig(decoder="pointer")


def test_candidate_heads_learn_to_cover_two_modes() -> None:
    """Two-branch heatmaps at random bearings: labels put K / 2 goals on each branch. After a short training
    the chosen sets cover both branches (a goal within 2 m of each branch's peak) on held-out heatmaps."""
    rng = np.random.default_rng(0)

    def sample() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = rng.uniform(0, 2 * np.pi)
        b = a + rng.choice([-1, 1]) * rng.uniform(np.pi / 4, np.pi / 2)
        pts, ps, labels = [], [], []
        for angle, mass in ((a, 0.6), (b, 0.4)):
            centre = 15 * np.array([np.cos(angle), np.sin(angle)])
            cells = centre + np.stack(np.meshgrid(np.arange(-2, 3), np.arange(-2, 3)), -1).reshape(-1, 2)
            weight = np.exp(-np.square(cells - centre).sum(1) / 4)
            pts.append(cells), ps.append(mass * weight / weight.sum())
            labels += [centre + np.array([1.0, 0.0]), centre - np.array([1.0, 0.0])]
        return np.concatenate(pts), np.concatenate(ps), np.array(labels)

    def batch(n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        items = [sample() for _ in range(n)]
        return tuple(torch.from_numpy(np.stack(x)).float() for x in zip(*items, strict=True))  # type: ignore[return-value]

    config = SetPredictorConfig(heads=2, k=4, hidden=32, decoder="candidates", candidates=12)
    torch.manual_seed(0)
    model = GoalSetPredictor(config)
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(150):
        goals, probs, labels = batch(32)
        pred = model.predict(goals, probs, torch.ones(probs.shape, dtype=torch.bool))
        best = torch.zeros(32, dtype=torch.int64)
        loss = set_loss(pred, best, _matched(pred.goals[:, 0].detach(), labels)).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    goals, probs, labels = batch(100)
    with torch.no_grad():
        chosen = model.predict(goals, probs, torch.ones(probs.shape, dtype=torch.bool)).goals[:, 0]
    branch_peaks = labels.reshape(100, 2, 2, 2).mean(2)  # (100, 2 branches, 2)
    covered = (torch.cdist(branch_peaks, chosen).min(dim=2).values <= 2.0).all(dim=1)
    assert covered.float().mean() > 0.9, covered.float().mean()


def _matched(pred: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    from dtnt_pipeline.train.setpred_labels import match_labels

    return torch.from_numpy(match_labels(pred.numpy(), labels.numpy()))
