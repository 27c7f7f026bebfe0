"""The set predictor's input at training equals its input at prediction, value for value (issue 26, part 1).

One stage-1 checkpoint; `dtnt pseudo-label`'s heatmaps stage writes WORK/heatmaps with it; `dtnt train-setpred`
trains on them and `dtnt predict --selector setpred` runs stage 1 again with the same checkpoint. Every call of
the set predictor's forward is recorded (the encoder inputs it is given) with the sample ids of the batch it
belongs to, on both sides, and compared per sample: the heatmap cells (goals, probs) and the encoder inputs
(goal offsets from the anchor, log-probabilities, which goals are kept, the anchor).

Equal by design: both sides take their cells from `dataset.stage1_heatmaps.build_heatmaps` (training through
the stored heatmaps, float32 as stored; prediction straight from stage 1, float32 too), and the padded view of
both is made from the ragged one by `goals.heatmap.pad_ragged`. The padding width differs (the batches differ),
which the encoder ignores (masked). With predict batching the samples as the heatmaps stage did, the values
are bit-equal; with another batch size stage 1's batched kernels may round its probabilities differently
(float32), which `test_another_batch_size_differs_only_by_float32_rounding` bounds.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dtnt_pipeline.goals.heatmap import HeatmapBatch
from dtnt_pipeline.model.setpred_net import EncoderInputs, GoalSetPredictor
from dtnt_pipeline.model.stage1_net import Stage1Config
from dtnt_pipeline.predict import selectors
from dtnt_pipeline.train import setpred_trainer
from dtnt_pipeline.train.configs import Stage1TrainConfig
from dtnt_pipeline.train.stage1_trainer import train_stage1
from dtnt_pipeline.workdir import GOALS, VECTORS
from tests.support import av1_work_dir, invoke, stage1_heatmaps

pytestmark = pytest.mark.usefixtures("one_torch_thread")

HEATMAP_BATCH = 16  # tests.support.stage1_heatmaps: the heatmaps stage's batch size
MAX_GOALS = 24  # below most samples' stored cells: the encoder's truncation is compared too


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory, generated_av1_dir: Path) -> tuple[Path, Path]:
    """(WORK with vectors, goals and the heatmaps of a 1-epoch stage 1 on 16 generated samples, its model.pt)."""
    shared = av1_work_dir(tmp_path_factory.getbasetemp(), generated_av1_dir, "av1_16", limit=16)
    path = tmp_path_factory.mktemp("setpred_input") / "work"
    for stage in (VECTORS.name, GOALS.name):
        shutil.copytree(shared / stage, path / stage)
    run = path.parent / "stage1"
    train_stage1(path, run, Stage1TrainConfig(epochs=1, batch_size=8, device="cpu"), Stage1Config(hidden=16))
    stage1_heatmaps(path, run / "model.pt")
    return path, run / "model.pt"


class Recorder:
    """The set predictor's forward calls: per sample id, (heatmap cells, encoder-input row)."""

    def __init__(self) -> None:
        self.ids: list[list[str]] = []
        self.heat: list[HeatmapBatch] = []
        self.inputs: list[EncoderInputs] = []

    def batch(self, heat: HeatmapBatch) -> None:
        """The heatmaps of the next forward call."""
        self.ids.append(list(heat.sample_ids))
        self.heat.append(heat)

    def samples(self) -> dict[str, tuple[tuple[np.ndarray, np.ndarray], dict[str, np.ndarray]]]:
        """sample id -> ((goals, probs) cells, {offsets, log_probs, anchor} of the encoder's kept goals)."""
        assert len(self.ids) == len(self.inputs) > 0
        out = {}
        for ids, heat, inputs in zip(self.ids, self.heat, self.inputs, strict=True):
            for b, sid in enumerate(ids):
                keep = inputs.mask[b]
                row = {"offsets": inputs.offsets[b][keep].numpy(), "log_probs": inputs.log_probs[b][keep].numpy(),
                       "anchor": inputs.anchor[b].numpy()}  # fmt: skip
                assert sid not in out
                out[sid] = (heat.heatmap(b), row)
        return out


def _record(monkeypatch: pytest.MonkeyPatch, module: Any, name: str, recorder: Recorder, heat_arg: int) -> None:
    original: Callable[..., Any] = getattr(module, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        recorder.batch(args[heat_arg])
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, wrapper)


def _record_forward(monkeypatch: pytest.MonkeyPatch, recorder: Recorder) -> None:
    forward = GoalSetPredictor.forward

    def wrapper(self: GoalSetPredictor, inputs: EncoderInputs) -> Any:
        fields = (inputs.offsets, inputs.log_probs, inputs.mask, inputs.anchor)
        recorder.inputs.append(EncoderInputs(*(t.detach().clone() for t in fields)))
        return forward(self, inputs)

    monkeypatch.setattr(GoalSetPredictor, "forward", wrapper)


def _train(monkeypatch: pytest.MonkeyPatch, work: Path, stage1: Path, out: Path) -> Recorder:
    """`dtnt train-setpred` (1 epoch), recording what each training step feeds the set predictor."""
    recorder = Recorder()
    with monkeypatch.context() as patch:
        _record(patch, setpred_trainer, "train_step", recorder, heat_arg=1)
        _record_forward(patch, recorder)
        code, output = invoke(["train-setpred", "--data", str(work), "--checkpoint", str(stage1), "--out", str(out),
                               "--epochs", "1", "--batch-size", "8", "--heads", "3", "--hidden", "16",
                               "--max-goals", str(MAX_GOALS), "--perturbations", "5", "--device", "cpu"])  # fmt: skip
    assert code == 0, output
    return recorder


def _predict(monkeypatch: pytest.MonkeyPatch, work: Path, checkpoint: Path, out: Path, batch_size: int) -> Recorder:
    """`dtnt predict --selector setpred`, recording what it feeds the set predictor."""
    recorder = Recorder()
    with monkeypatch.context() as patch:
        _record(patch, selectors, "select_setpred", recorder, heat_arg=1)
        _record_forward(patch, recorder)
        args = ["--data", str(work), "--checkpoint", str(checkpoint), "--out", str(out), "--selector", "setpred"]
        code, output = invoke(["predict", *args, "--batch-size", str(batch_size), "--device", "cpu"])
    assert code == 0, output
    return recorder


@pytest.fixture(scope="module")
def trained(work: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Recorder, Path]:
    """(the training side's record, the set-predictor model.pt)."""
    out = tmp_path_factory.mktemp("setpred_run")
    with pytest.MonkeyPatch.context() as patch:
        recorder = _train(patch, *work, out)
    return recorder, out / "model.pt"


def test_training_and_prediction_feed_the_set_predictor_the_same_values(
    work: tuple[Path, Path], trained: tuple[Recorder, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    train, checkpoint = trained
    predicted = _predict(monkeypatch, work[0], checkpoint, tmp_path / "p.parquet", HEATMAP_BATCH).samples()
    at_training = train.samples()
    assert set(at_training) == set(predicted) and len(predicted) == 16  # every sample on both sides
    truncated = 0
    for sid, ((goals, probs), row) in at_training.items():
        (p_goals, p_probs), p_row = predicted[sid]
        assert goals.dtype == p_goals.dtype == np.float64 and len(goals) > 0
        np.testing.assert_array_equal(goals, p_goals)
        np.testing.assert_array_equal(probs, p_probs)
        for key in row:
            np.testing.assert_array_equal(row[key], p_row[key], err_msg=f"{sid}: {key}")
        truncated += len(row["log_probs"]) == MAX_GOALS < len(probs)
        # the encoder's input by hand: the MAX_GOALS most probable cells (stable), offsets from the first
        order = np.argsort(-probs, kind="stable")[: min(MAX_GOALS, len(probs))]
        order = order[(probs[order].astype(np.float32) >= np.float32(1e-5)) | (np.arange(len(order)) == 0)]
        anchor = goals[order[0]].astype(np.float32)
        np.testing.assert_array_equal(row["anchor"], anchor)
        np.testing.assert_array_equal(row["offsets"], goals[order].astype(np.float32) - anchor)
    assert truncated > 0  # the truncation to max_goals was exercised


def test_another_batch_size_differs_only_by_float32_rounding(
    work: tuple[Path, Path], trained: tuple[Recorder, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Predict in batches of 5 (not the heatmaps stage's 16): the same cells, the goals identical (they are the
    candidates), the probabilities within float32 rounding of stage 1's batched kernels (seen: 1e-6 relative)."""
    train, checkpoint = trained
    predicted = _predict(monkeypatch, work[0], checkpoint, tmp_path / "p.parquet", 5).samples()
    for sid, ((goals, probs), _) in train.samples().items():
        p_goals, p_probs = predicted[sid][0]
        np.testing.assert_array_equal(p_goals, goals)
        np.testing.assert_allclose(p_probs, probs, rtol=1e-5, atol=0)
