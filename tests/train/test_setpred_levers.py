"""The set predictor's levers of issue 25 part 2 (docs/setpred_vs_authors.md): each does what it says.

The label search's step and kind, the `best` label source, the set-loss weight, the encoder's input / output
scales and the learning-rate step, through the Python API and through `dtnt train-setpred`.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from dtnt_pipeline.dataset.heatmap_sets import HeatmapBatch, heatmap_batches, open_heatmaps
from dtnt_pipeline.model.setpred_checkpoint import read_setpred_checkpoint
from dtnt_pipeline.model.setpred_net import (
    GoalSetPredictor,
    SetPrediction,
    SetPredictorConfig,
    encoder_inputs,
    head_loss,
    soft_coverage,
)
from dtnt_pipeline.optimize.objective import prepare
from dtnt_pipeline.optimize.settings import Objective
from dtnt_pipeline.train import setpred_trainer
from dtnt_pipeline.train.configs import SetpredTrainConfig
from dtnt_pipeline.train.loop import new_state
from dtnt_pipeline.train.metrics_log import read_metrics
from dtnt_pipeline.train.setpred_labels import build_targets, head_costs
from tests.support import invoke, synthetic_work, write_pseudo_labels

SMALL = SetPredictorConfig(heads=4, k=3, hidden=32, max_goals=128)
FAST = SetpredTrainConfig(epochs=2, batch_size=16, lr=3e-3, lr_decay=0.5, device="cpu", num_perturbations=30)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """32 synthetic heatmaps with offline pseudo-labels for K = 3."""
    path = synthetic_work(tmp_path_factory.mktemp("levers") / "work", 32, seed=3)
    write_pseudo_labels(path, k=3, max_evals=2000)
    return path


def _model(config: SetPredictorConfig = SMALL, seed: int = 0) -> GoalSetPredictor:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return GoalSetPredictor(config)


def _batch(work: Path, size: int = 16) -> HeatmapBatch:
    return next(heatmap_batches(open_heatmaps(work, need_labels=True), size, need_labels=True))


def _sets(batch: HeatmapBatch) -> np.ndarray:
    with torch.no_grad():
        return _model().eval().predict(batch.goals, batch.probs, batch.mask).goals.numpy()


def _cost(batch: HeatmapBatch, b: int, goals: np.ndarray) -> float:
    """Expected miss rate of one set over sample b's whole heatmap (the reference: the prepared heatmap)."""
    return float(prepare(*batch.heatmap(b)).report_many(goals[None].astype(np.float64), 2.0)[0][0])


def test_the_search_step_decays_per_epoch_and_bounds_every_independent_label(work: Path) -> None:
    config = SetpredTrainConfig(num_perturbations=40, label_search="independent", label_step_m=2.0,
                                label_step_decay=0.5)  # fmt: skip
    assert [config.label_step_at(e) for e in range(4)] == [2.0, 1.0, 0.5, 0.25]
    objective, search = config.objective, {"perturbations": 40, "search": "independent"}
    batch = _batch(work)
    sets = _sets(batch)
    late = build_targets(sets, batch, objective, "neighbourhood", **search, step_m=config.label_step_at(3), seed=0,
                         epoch=3)  # fmt: skip
    start = sets[np.arange(batch.num_samples), late.best_head]
    assert np.abs(late.labels - start).max() <= 0.25 + 1e-5  # the epoch-3 step, 2 m x 0.5^3
    assert (late.label_cost < late.head_cost).any()  # and it searched
    early = build_targets(sets, batch, objective, "neighbourhood", **search, step_m=config.label_step_at(0), seed=0,
                          epoch=3)  # fmt: skip
    moved = np.abs(early.labels - start).max()
    assert 0.25 < moved <= 2.0 + 1e-5  # the epoch-0 step: 2 m, the same generator (epoch 3)


def test_the_chain_search_takes_the_decayed_step(work: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from dtnt_pipeline.train import setpred_labels

    seen: list[dict[str, Any]] = []

    def spy(*args: Any, **kwargs: Any) -> Any:
        seen.append(kwargs)
        return search(*args, **kwargs)

    search = setpred_labels.neighbourhood_search
    monkeypatch.setattr(setpred_labels, "neighbourhood_search", spy)
    batch = _batch(work, 2)
    config = SetpredTrainConfig(num_perturbations=5, label_step_m=1.5, label_step_decay=0.9)
    build_targets(_sets(batch), batch, config.objective, "neighbourhood", perturbations=5,
                  step_m=config.label_step_at(2), seed=0, epoch=2)  # fmt: skip
    assert [kw["step_m"] for kw in seen] == pytest.approx([1.5 * 0.81] * 2)
    assert {kw["move_prob"] for kw in seen} == {0.3}  # Algorithm 1's


def test_best_labels_take_the_cheaper_of_the_neighbourhood_and_the_offline_label(work: Path) -> None:
    batch = _batch(work)
    assert batch.labels is not None
    offline = batch.labels.numpy().copy()
    offline[:3] += 500.0  # far off: every mass missed, the neighbourhood label wins
    offline[3] = np.nan  # no offline label: the neighbourhood one is kept
    batch = dataclasses.replace(batch, labels=torch.from_numpy(offline))
    sets = _sets(batch)
    objective = Objective()
    neighbourhood = build_targets(sets, batch, objective, "neighbourhood", perturbations=20, seed=0, epoch=0)
    best = build_targets(sets, batch, objective, "best", perturbations=20, seed=0, epoch=0)
    np.testing.assert_array_equal(best.best_head, neighbourhood.best_head)
    took_offline = 0
    for b in range(batch.num_samples):
        ours = neighbourhood.label_cost[b]
        theirs = _cost(batch, b, offline[b]) if np.isfinite(offline[b]).all() else np.inf
        if theirs < ours:
            np.testing.assert_array_equal(best.labels[b], offline[b])
            took_offline += 1
        else:
            np.testing.assert_array_equal(best.labels[b], neighbourhood.labels[b])
        assert best.label_cost[b] == pytest.approx(min(ours, theirs), abs=1e-9)
    assert 0 < took_offline < batch.num_samples - 3


def _step(config: SetpredTrainConfig, batch: HeatmapBatch, monkeypatch: pytest.MonkeyPatch) -> tuple[dict, float]:
    """One train_step from the same fresh model; its returned parts and the loss handed to backward_step."""
    captured: list[float] = []
    real = setpred_trainer.backward_step

    def spy(loss: torch.Tensor, *args: Any, **kwargs: Any) -> Any:
        captured.append(float(loss.detach()))
        return real(loss, *args, **kwargs)

    monkeypatch.setattr(setpred_trainer, "backward_step", spy)
    model = copy.deepcopy(_model())
    state = new_state(model, config.lr, config.lr_step, config.lr_decay)
    parts = setpred_trainer.train_step(state, batch, config, 0)
    return parts, captured[0]


def test_the_set_loss_weight_scales_l_set_in_the_loss_that_is_backpropagated(
    work: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    batch = _batch(work)
    plain, plain_loss = _step(FAST, batch, monkeypatch)
    weighted, weighted_loss = _step(dataclasses.replace(FAST, set_loss_weight=0.25), batch, monkeypatch)
    assert weighted["set"] == pytest.approx(plain["set"]) and weighted["head"] == pytest.approx(plain["head"])
    n = batch.num_samples
    assert plain_loss == pytest.approx((plain["set"] + plain["head"]) / n, rel=1e-5)
    assert weighted_loss == pytest.approx((0.25 * plain["set"] + plain["head"]) / n, rel=1e-5)
    assert weighted["loss"] == pytest.approx(0.25 * plain["set"] + plain["head"], rel=1e-5)


@pytest.mark.parametrize(("coord", "logp"), [(10.0, 10.0), (1.0, 1.0), (4.0, 0.5)])
def test_the_encoder_sees_offsets_and_log_probs_at_their_scales(work: Path, coord: float, logp: float) -> None:
    config = dataclasses.replace(SMALL, coord_scale_m=coord, log_prob_scale=logp)
    model = _model(config).eval()
    batch = _batch(work, 4)
    inputs = encoder_inputs(batch.goals, batch.probs, batch.mask, config)
    seen: dict[str, torch.Tensor] = {}
    model.point[0].register_forward_hook(lambda m, args, out: seen.update(x=args[0]))  # None: output kept
    model.decoders.register_forward_hook(lambda m, args, out: seen.update(raw=out))
    with torch.no_grad():
        pred = model(inputs)
    x, raw = seen["x"], seen["raw"]
    torch.testing.assert_close(x[..., :2] * coord, inputs.offsets)  # metres / coord_scale_m
    torch.testing.assert_close(x[..., 2] * logp, inputs.log_probs)
    offsets = raw[..., : 2 * config.k].reshape(4, config.heads, config.k, 2) * coord
    torch.testing.assert_close(pred.goals - inputs.anchor[:, None, None], offsets)  # outputs x coord_scale_m


def test_train_setpred_passes_every_lever_to_the_run(work: Path, stage1_checkpoint: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    code, output = invoke([
        "train-setpred", "--data", str(work), "--checkpoint", str(stage1_checkpoint), "--out", str(out),
        "--epochs", "3", "--heads", "2", "--k", "3", "--hidden", "16", "--max-goals", "64", "--perturbations", "5",
        "--batch-size", "16", "--device", "cpu", "--lr", "0.002", "--lr-decay", "0.5", "--lr-step", "2",
        "--label-source", "best", "--label-search", "independent", "--label-step-m", "0.8",
        "--label-step-decay", "0.9", "--set-loss-weight", "0.2", "--coord-scale-m", "1", "--log-prob-scale", "2",
        "--head-temperature", "0.05", "--confidence", "coverage",
    ])  # fmt: skip
    assert code == 0, output
    payload = read_setpred_checkpoint(out / "model.pt")
    train = payload["train_config"]
    assert (train["label_source"], train["label_search"], train["label_step_m"], train["label_step_decay"],
            train["set_loss_weight"], train["lr_step"], train["head_temperature"]) == (
                "best", "independent", 0.8, 0.9, 0.2, 2, 0.05)  # fmt: skip
    model = payload["model_config"]
    assert (model["coord_scale_m"], model["log_prob_scale"], model["heads"], model["confidence"]) == (
        1.0, 2.0, 2, "coverage")  # fmt: skip
    lrs = [r["lr"] for r in read_metrics(out)]
    assert lrs == pytest.approx([0.002, 0.002, 0.001])  # the lr of each epoch: decayed after epoch 2 only


@pytest.mark.parametrize(
    ("option", "value"),
    [("--label-search", "sideways"), ("--head-temperature", "-0.1"), ("--label-step-decay", "1.5"),
     ("--set-loss-weight", "0"), ("--coord-scale-m", "-1"), ("--label-source", "oracle")],
)  # fmt: skip
def test_bad_lever_values_are_usage_errors(work: Path, stage1_checkpoint: Path, tmp_path: Path, option: str,
                                           value: str) -> None:  # fmt: skip
    code, output = invoke(["train-setpred", "--data", str(work), "--checkpoint", str(stage1_checkpoint), "--out",
                           str(tmp_path / "run"), option, value])  # fmt: skip
    assert code == 2 and option in output, output
    assert not (tmp_path / "run").exists()


def test_config_refuses_an_unknown_label_search(work: Path) -> None:
    with pytest.raises(ValueError, match="label_search"):
        SetpredTrainConfig(label_search="sideways")
    batch = _batch(work, 2)
    with pytest.raises(ValueError, match="label search"):
        build_targets(_sets(batch), batch, Objective(), "neighbourhood", perturbations=5, search="sideways", seed=0,
                      epoch=0)  # fmt: skip


def test_the_soft_head_target_by_hand() -> None:
    logits = torch.tensor([[2.0, 0.0, -1.0], [0.5, 0.5, 0.5]])
    costs = torch.tensor([[0.30, 0.31, 0.60], [0.2, 0.1, 0.4]])
    pred = SetPrediction(goals=torch.zeros(2, 3, 1, 2), logits=logits)
    best = costs.argmin(dim=1)
    for t in (0.01, 0.1, 1.0):
        got = head_loss(pred, best, costs, t)
        for b in range(2):
            w = np.exp(-costs[b].numpy() / t)
            w /= w.sum()
            logp = logits[b].numpy() - np.log(np.exp(logits[b].numpy()).sum())
            assert float(got[b]) == pytest.approx(-(w * logp).sum(), rel=1e-5)
    one_hot = torch.nn.functional.cross_entropy(logits, best, reduction="none")
    torch.testing.assert_close(head_loss(pred, best, costs, 0.0), one_hot)  # 0: the paper's target
    torch.testing.assert_close(head_loss(pred, best, costs, 1e-4), one_hot)  # a clear best head: the same


def test_training_uses_every_heads_cost_with_a_temperature(work: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    batch = _batch(work)
    config = dataclasses.replace(FAST, head_temperature=0.05)
    model = _model()
    with torch.no_grad():
        pred = copy.deepcopy(model)(encoder_inputs(batch.goals, batch.probs, batch.mask, SMALL))
    costs = torch.from_numpy(head_costs(pred.goals.numpy(), batch, config.objective))
    expected = float(head_loss(pred, costs.argmin(dim=1), costs, 0.05).sum())
    parts = setpred_trainer.train_step(new_state(model, config.lr, config.lr_step, config.lr_decay), batch, config, 0)
    assert parts["head"] == pytest.approx(expected, rel=1e-5)
    one_hot = float(head_loss(pred, costs.argmin(dim=1)).sum())
    assert abs(expected - one_hot) > 1e-3  # the temperature changed the loss


def test_the_soft_coverage_by_brute_force() -> None:
    goals = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [0.0, 30.0], [0.0, 0.0]]])
    probs = torch.tensor([[0.5, 0.3, 0.2, 0.0]])
    mask = torch.tensor([[True, True, True, False]])
    config = dataclasses.replace(SMALL, heads=2, k=2, confidence="coverage")
    inputs = encoder_inputs(goals, probs, mask, config)
    sets = torch.tensor([[[[0.5, 0.0], [9.0, 1.0]], [[0.0, 29.0], [50.0, 50.0]]]])
    got = soft_coverage(sets, inputs)
    for h in range(2):
        want = 0.0
        for g, p in zip(goals[0][:3].tolist(), probs[0][:3].tolist(), strict=True):
            d = min(float(np.hypot(g[0] - s[0], g[1] - s[1])) for s in sets[0, h].tolist())
            want += p * 1.0 / (1.0 + np.exp(-(2.0 - d) / 0.5))
        assert float(got[0, h]) == pytest.approx(want, rel=1e-5)


def test_coverage_confidences_add_the_covered_mass_and_logit_ones_do_not(work: Path) -> None:
    batch = _batch(work, 4)
    plain = _model()
    covered = _model(dataclasses.replace(SMALL, confidence="coverage"))
    covered.load_state_dict({**plain.state_dict(), "coverage_scale": torch.tensor(3.0)})
    inputs = encoder_inputs(batch.goals, batch.probs, batch.mask, SMALL)
    with torch.no_grad():
        a, b = plain(inputs), covered(inputs)
    torch.testing.assert_close(b.goals, a.goals)
    torch.testing.assert_close(b.logits, a.logits + 3.0 * soft_coverage(a.goals, inputs))
    with pytest.raises(ValueError, match="confidence"):
        SetPredictorConfig(confidence="vibes")
