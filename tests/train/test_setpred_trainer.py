"""Goal set predictor: shapes, masks, padding invariance, labels, training, checkpoints and resume."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from dtnt_pipeline.dataset.heatmap_sets import heatmap_batches, open_heatmaps
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.model.setpred_checkpoint import load_predictor, read_setpred_checkpoint
from dtnt_pipeline.model.setpred_net import GoalSetPredictor, SetPredictorConfig, encoder_inputs
from dtnt_pipeline.model.stage1_net import Stage1Model
from dtnt_pipeline.optimize.objective import prepare
from dtnt_pipeline.optimize.settings import Objective
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.train.checkpoint import checkpoint_path
from dtnt_pipeline.train.configs import SetpredTrainConfig
from dtnt_pipeline.train.metrics_log import read_metrics
from dtnt_pipeline.train.setpred_labels import build_targets, match_labels
from dtnt_pipeline.train.setpred_trainer import train_setpred
from dtnt_pipeline.train.setpred_validate import evaluate_setpred
from dtnt_pipeline.workdir import WorkDir
from tests.support import synthetic_heatmap, synthetic_work, write_pseudo_labels

SMALL = SetPredictorConfig(heads=4, k=3, hidden=32, max_goals=128)
FAST = SetpredTrainConfig(epochs=2, batch_size=16, lr=3e-3, lr_decay=0.5, device="cpu", num_perturbations=30)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """48 synthetic heatmaps (3 shards) with offline pseudo-labels for K = 3 (3,000 evaluations, a true cap: the
    nominal 200 of before issue 25 ran 1,600-6,200)."""
    path = synthetic_work(tmp_path_factory.mktemp("setpred") / "work", 48, seed=0)
    write_pseudo_labels(path, k=3, max_evals=3000)
    return path


@pytest.fixture(scope="module")
def forked(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """32 fork-shaped heatmaps (three modes in a fixed pattern, jittered) with offline pseudo-labels, K = 3."""
    path = synthetic_work(tmp_path_factory.mktemp("forked") / "work", 32, seed=0, forked=True)
    write_pseudo_labels(path, k=3, max_evals=3000)
    return path


def _model(config: SetPredictorConfig = SMALL, seed: int = 0) -> GoalSetPredictor:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return GoalSetPredictor(config).eval()


def _padded(heatmaps: list[tuple[np.ndarray, np.ndarray]], width: int) -> tuple[torch.Tensor, ...]:
    goals, probs = torch.zeros(len(heatmaps), width, 2), torch.zeros(len(heatmaps), width)
    mask = torch.zeros(len(heatmaps), width, dtype=torch.bool)
    for b, (g, p) in enumerate(heatmaps):
        goals[b, : len(g)], probs[b, : len(p)], mask[b, : len(p)] = torch.from_numpy(g), torch.from_numpy(p), True
    return goals, probs, mask


def test_shapes_masks_and_padding_invariance() -> None:
    rng = np.random.default_rng(1)
    heatmaps = [synthetic_heatmap(rng) for _ in range(3)]
    width = max(len(p) for _, p in heatmaps) + 40
    model = _model()
    with torch.no_grad():
        batched = model.predict(*_padded(heatmaps, width))
        alone = [model.predict(*_padded([h], len(h[1]))) for h in heatmaps]
    assert batched.goals.shape == (3, 4, 3, 2) and batched.logits.shape == (3, 4)
    assert batched.selected().shape == (3, 3, 2)
    assert torch.allclose(batched.confidences().sum(1), torch.ones(3))
    for b, one in enumerate(alone):
        assert torch.allclose(batched.goals[b], one.goals[0], atol=1e-4)
        assert torch.allclose(batched.logits[b], one.logits[0], atol=1e-5)
    # padded goals never matter, whatever their coordinates
    goals, probs, mask = _padded(heatmaps, width)
    goals[~mask] = 1e4
    with torch.no_grad():
        assert torch.allclose(model.predict(goals, probs, mask).goals, batched.goals, atol=1e-4)


def test_encoder_inputs_keep_the_most_probable_goals_relative_to_the_argmax() -> None:
    goals = torch.tensor([[[0.0, 0.0], [5.0, 5.0], [1.0, 2.0], [9.0, 9.0], [3.0, 3.0]]])
    probs = torch.tensor([[0.3, 0.5, 0.2, 1e-6, 0.0]])
    mask = torch.tensor([[True, True, True, True, False]])
    inputs = encoder_inputs(goals, probs, mask, SetPredictorConfig(max_goals=3))
    assert inputs.anchor.tolist() == [[5.0, 5.0]]
    assert inputs.mask.tolist() == [[True, True, True]]
    assert inputs.offsets[0].tolist() == [[0.0, 0.0], [-5.0, -5.0], [-4.0, -3.0]]
    assert torch.allclose(inputs.log_probs, torch.tensor([[0.5, 0.3, 0.2]]).log())
    small = encoder_inputs(goals, probs, mask, SetPredictorConfig(max_goals=8))
    assert small.mask.tolist() == [[True, True, True, False, False]]  # below 1e-5, and padding


def test_targets_pick_the_cheapest_head_and_labels_never_worse(work: Path) -> None:
    data = open_heatmaps(work)
    batch = next(heatmap_batches(data, 16))
    with torch.no_grad():
        sets = _model().predict(batch.goals, batch.probs, batch.mask).goals.numpy()
    objective = Objective()
    targets = build_targets(sets, batch, objective, "neighbourhood", perturbations=40, seed=0, epoch=0)
    for b in range(batch.num_samples):
        heatmap = prepare(*batch.heatmap(b))  # the costs are over the whole heatmap, the dropped mass missed
        costs = heatmap.report_many(sets[b], 2.0)[0]
        assert targets.best_head[b] == int(np.argmin(costs))
        label_cost = heatmap.report_many(targets.labels[b][None].astype(np.float64), 2.0)[0][0]
        assert label_cost == pytest.approx(targets.label_cost[b], abs=1e-6)
    assert (targets.label_cost <= targets.head_cost + 1e-12).all()
    assert (targets.label_cost < targets.head_cost).any()
    again = build_targets(sets, batch, objective, "neighbourhood", perturbations=40, seed=0, epoch=0)
    assert np.array_equal(again.labels, targets.labels)  # seeded per (seed, epoch, sample)


def test_offline_labels_come_from_the_cache(work: Path) -> None:
    data = open_heatmaps(work, need_labels=True)
    labels = read_table(WorkDir(work).pseudo_labels).to_pydict()
    cached = {sid: np.asarray(g, dtype=np.float32) for sid, g in zip(labels["sample_id"], labels["goals"], strict=True)}
    seen = 0
    for batch in heatmap_batches(data, 20, need_labels=True):
        assert batch.labels is not None and batch.labels.shape == (batch.num_samples, 3, 2)
        for sid, label in zip(batch.sample_ids, batch.labels.numpy(), strict=True):
            assert np.array_equal(label, cached[sid])
            seen += 1
    assert seen == 48
    sets = np.zeros((batch.num_samples, 4, 3, 2))
    targets = build_targets(sets, batch, Objective(), "offline", perturbations=0, seed=0, epoch=0)
    assert np.array_equal(targets.labels, batch.labels.numpy())


def test_matching_undoes_a_permutation() -> None:
    rng = np.random.default_rng(0)
    pred = rng.normal(0, 10, (5, 6, 2))
    perm = np.stack([rng.permutation(6) for _ in range(5)])
    labels = np.take_along_axis(pred + rng.normal(0, 0.1, pred.shape), perm[..., None], axis=1)
    matched = match_labels(pred, labels)
    assert np.abs(matched - pred).max() < 0.5


def test_training_reduces_the_loss_and_beats_the_untrained_predictor(
    forked: Path, stage1_checkpoint: Path, tmp_path: Path
) -> None:
    config = SetpredTrainConfig(
        **{**FAST.__dict__, "epochs": 12, "batch_size": 8, "lr_decay": 0.85, "label_source": "offline"}
    )
    model_config = SMALL
    result = train_setpred(forked, stage1_checkpoint, tmp_path / "run", config, model_config, val_dir=forked)
    records = read_metrics(tmp_path / "run")
    assert [r["epoch"] for r in records] == list(range(1, 13)) and result.epochs_run == 12
    assert records[-1]["train"]["loss"] < 0.5 * records[0]["train"]["loss"]
    trained = load_predictor(tmp_path / "run" / "model.pt").setpred
    assert trained is not None and trained.config == model_config
    data = open_heatmaps(forked)
    before = evaluate_setpred(_model(model_config), data, config, torch.device("cpu"))
    after = evaluate_setpred(trained, data, config, torch.device("cpu"))
    assert after["expected_MR"] < before["expected_MR"] - 0.15, (before, after)
    assert after["expected_minFDE"] < 0.5 * before["expected_minFDE"]
    assert after["offline_l1_m"] < 0.25 * before["offline_l1_m"]


@pytest.mark.parametrize("label_source", ["offline", "neighbourhood"])
def test_the_candidate_decoder_trains_and_loads_from_its_checkpoint(
    forked: Path, stage1_checkpoint: Path, tmp_path: Path, label_source: str
) -> None:
    """decoder "candidates" through the whole trainer (both label sources, validation, checkpoint): the loaded
    model has its config and trained weights (its sets differ from an untrained one's) and a candidate choice."""
    config = SetpredTrainConfig(**{**FAST.__dict__, "epochs": 3, "batch_size": 8, "label_source": label_source})
    model_config = dataclasses.replace(SMALL, decoder="candidates", candidates=8)
    train_setpred(forked, stage1_checkpoint, tmp_path / "run", config, model_config, val_dir=forked)
    records = read_metrics(tmp_path / "run")
    assert records[-1]["train"]["loss"] < records[0]["train"]["loss"]
    assert np.isfinite(records[-1]["val"]["expected_MR"]) and records[-1]["val"]["samples"] == 32
    trained = load_predictor(tmp_path / "run" / "model.pt").setpred
    assert trained is not None and trained.config == model_config
    batch = next(heatmap_batches(open_heatmaps(forked), 32))
    with torch.no_grad():
        again = trained.predict(batch.goals, batch.probs, batch.mask)
        fresh = _model(model_config).predict(batch.goals, batch.probs, batch.mask)
    assert again.choice is not None and not torch.allclose(again.goals, fresh.goals)


def test_neighbourhood_training_runs_and_logs_the_label_search(
    work: Path, stage1_checkpoint: Path, tmp_path: Path
) -> None:
    train_setpred(work, stage1_checkpoint, tmp_path / "run", FAST, SMALL)
    records = read_metrics(tmp_path / "run")
    train = records[-1]["train"]
    assert train["samples"] == 48 and train["label_cost"] <= train["best_head_cost"]
    assert train["label_ms_per_sample"] > 0 and records[-1]["lr"] == pytest.approx(FAST.lr * FAST.lr_decay)


def test_checkpoint_round_trip_and_resume(work: Path, stage1_checkpoint: Path, tmp_path: Path) -> None:
    train_setpred(work, stage1_checkpoint, tmp_path / "full", FAST, SMALL)
    one = SetpredTrainConfig(**{**FAST.__dict__, "epochs": 1})
    train_setpred(work, stage1_checkpoint, tmp_path / "cut", one, SMALL)
    assert checkpoint_path(tmp_path / "cut", 1).exists()
    train_setpred(work, stage1_checkpoint, tmp_path / "cut", FAST, SMALL, resume=True)
    full = read_setpred_checkpoint(tmp_path / "full" / "model.pt")
    cut = read_setpred_checkpoint(tmp_path / "cut" / "model.pt")
    for name, tensor in full["state_dict"].items():
        assert torch.allclose(tensor, cut["state_dict"][name], atol=1e-6), name
    assert full["stage1"]["sha256"] == cut["stage1"]["sha256"] and "payload" in full["stage1"]
    loaded = load_predictor(tmp_path / "full" / "model.pt")
    assert loaded.setpred is not None and loaded.setpred.config == SMALL
    assert isinstance(loaded.stage1, Stage1Model) and loaded.stage1.config.hidden == 8
    with pytest.raises(ValueError, match="does not embed"):
        load_predictor(checkpoint_path(tmp_path / "full", 2))
    with pytest.raises(StageError, match="training settings differ"):
        changed = SetpredTrainConfig(**{**FAST.__dict__, "lr": 1e-2})
        train_setpred(work, stage1_checkpoint, tmp_path / "cut", changed, SMALL, resume=True)
    with pytest.raises(StageError, match="already holds a training run"):
        train_setpred(work, stage1_checkpoint, tmp_path / "cut", FAST, SMALL)


def test_bad_inputs_are_stage_errors(work: Path, stage1_checkpoint: Path, tmp_path: Path) -> None:
    unlabelled = synthetic_work(tmp_path / "unlabelled", 4)
    offline = SetpredTrainConfig(**{**FAST.__dict__, "label_source": "offline"})
    with pytest.raises(StageError, match="pseudo_labels"):
        train_setpred(unlabelled, stage1_checkpoint, tmp_path / "a", offline, SMALL)
    with pytest.raises(StageError, match="sets of 3 goals"):
        train_setpred(work, stage1_checkpoint, tmp_path / "b", offline, SetPredictorConfig(k=6, hidden=8))
    with pytest.raises(StageError, match="heatmaps"):
        train_setpred(tmp_path / "nothing", stage1_checkpoint, tmp_path / "c", FAST, SMALL)
    with pytest.raises(StageError, match="--checkpoint"):
        train_setpred(work, WorkDir(work).heatmaps / "_manifest.json", tmp_path / "d", FAST, SMALL)


def test_a_crash_right_after_the_checkpoint_keeps_the_epoch_record(
    work: Path, stage1_checkpoint: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """train-setpred, kill -9 right after epoch-002.pt is renamed into place, then resume: epoch 2 reaches
    metrics.jsonl (the loss curves are drawn from it) and the records equal an uninterrupted run's."""
    from tests.train.test_stage1_trainer import Killed, crash_after_rename

    three = SetpredTrainConfig(**{**FAST.__dict__, "epochs": 3})
    train_setpred(work, stage1_checkpoint, tmp_path / "full", three, SMALL)
    with monkeypatch.context() as patch:
        crash_after_rename(patch, "epoch-002.pt")
        with pytest.raises(Killed):
            train_setpred(work, stage1_checkpoint, tmp_path / "cut", three, SMALL)
    assert checkpoint_path(tmp_path / "cut", 2).exists()
    train_setpred(work, stage1_checkpoint, tmp_path / "cut", three, SMALL, resume=True)

    cut, full = read_metrics(tmp_path / "cut"), read_metrics(tmp_path / "full")
    assert [r["epoch"] for r in cut] == [1, 2, 3]
    assert [r["train"]["loss"] for r in cut] == pytest.approx([r["train"]["loss"] for r in full])


def test_a_label_worse_than_its_start_falls_back_to_the_start(work: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The search ranks sets on the kept mass, the targets on the whole heatmap: when its set is worse there (a
    label far off, forced here), the start set and its cost are the target instead."""
    from dtnt_pipeline.train import setpred_labels

    data = open_heatmaps(work)
    batch = next(heatmap_batches(data, 4))
    with torch.no_grad():
        sets = _model().predict(batch.goals, batch.probs, batch.mask).goals.numpy()

    def far(starts: np.ndarray, *args: Any, **kwargs: Any) -> tuple[np.ndarray, np.ndarray]:
        return (starts + 1000.0).astype(np.float32), np.full(len(starts), 1e9)

    monkeypatch.setattr(setpred_labels, "neighbourhood_labels", far)
    targets = build_targets(sets, batch, Objective(mr_weight=0.5), "neighbourhood", perturbations=10, seed=0, epoch=0)
    start = sets[np.arange(len(sets)), targets.best_head]
    np.testing.assert_array_equal(targets.labels, start.astype(np.float32))
    np.testing.assert_array_equal(targets.label_cost, targets.head_cost)
