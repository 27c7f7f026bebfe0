"""Opt-in mixed precision (model/precision.py): masking constants, fp32 softmax parts, a training step each way."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
import torch

from dtnt_pipeline.dataset.pairs import Stage1Stream, open_dataset
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.model.loss import stage1_loss_terms
from dtnt_pipeline.model.precision import (
    MASKED_LOGIT,
    autocast,
    backward_step,
    grad_scaler,
    masked_logit,
    parse_precision,
)
from dtnt_pipeline.model.stage1_net import Stage1Config, Stage1Model
from dtnt_pipeline.train.configs import Stage1TrainConfig as TrainConfig
from dtnt_pipeline.train.stage1_trainer import _new_state, train_epoch, train_stage1
from tests.support import av1_work_dir, invoke

pytestmark = pytest.mark.usefixtures("one_torch_thread")
CPU = torch.device("cpu")


class _Bar:
    disable = True

    def update(self, n: int) -> None:
        """Nothing."""


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory, av1_dir: Path) -> Path:
    """16 real samples (vectors + goals)."""
    return av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_16", limit=16)


def test_masking_constants_fit_each_dtype() -> None:
    assert masked_logit(torch.float32) == MASKED_LOGIT == -1e9
    assert masked_logit(torch.bfloat16) == -1e9  # bf16 has float32's range
    assert masked_logit(torch.float16) == -65504.0  # -1e9 would overflow fp16
    for dtype in (torch.float16, torch.bfloat16, torch.float32):
        assert torch.isfinite(torch.tensor([masked_logit(dtype)], dtype=dtype)).all()
    assert parse_precision(" BF16 ") == "bf16"
    with pytest.raises(StageError, match="fp32, bf16, fp16"):
        parse_precision("fp8")


@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_low_precision_forward_keeps_masks_and_loss_parts_in_fp32(work: Path, precision: str) -> None:
    info = open_dataset(work)
    config = dataclasses.replace(Stage1Config(hidden=16), future_steps=info.future_steps)
    batch = next(iter(Stage1Stream(info.pairs, 8, info.future_steps, config.layout, goal_chunks=config.goal_chunks)))
    torch.manual_seed(0)
    model = Stage1Model(config)
    with torch.no_grad():
        reference, _ = stage1_loss_terms(model(batch), batch)
        with autocast(CPU, precision):
            out = model(batch)
        sums, _ = stage1_loss_terms(out, batch)
    low = {"bf16": torch.bfloat16, "fp16": torch.float16}[precision]
    assert out.lane_logits.dtype == low
    masked = out.lane_logits[~model.encode(batch).lane_mask]
    assert torch.isfinite(masked).all() and (masked == masked_logit(low)).all()
    assert sums.dtype == torch.float32 and torch.isfinite(sums).all()
    torch.testing.assert_close(sums, reference, rtol=0.05, atol=0.05)  # the same losses, to low precision


def test_training_in_each_precision_takes_finite_steps(work: Path) -> None:
    info = open_dataset(work)
    config = dataclasses.replace(Stage1Config(hidden=16), future_steps=info.future_steps)
    batches = list(Stage1Stream(info.pairs, 8, info.future_steps, config.layout, goal_chunks=config.goal_chunks))
    losses = {}
    for precision in ("fp32", "bf16", "fp16"):
        state = _new_state(config, TrainConfig(), CPU)
        before = [p.detach().clone() for p in state.model.parameters()]
        record = train_epoch(state, batches, CPU, _Bar(), precision=precision)
        moved = [not torch.equal(a, p) for a, p in zip(before, state.model.parameters(), strict=True)]
        assert sum(moved) > len(moved) // 2, precision  # the optimiser stepped (fp16: the scaler let it)
        assert all(torch.isfinite(p).all() for p in state.model.parameters())
        losses[precision] = record["loss"]
    assert grad_scaler(CPU, "fp16").is_enabled() and not grad_scaler(CPU, "bf16").is_enabled()
    assert losses["bf16"] == pytest.approx(losses["fp32"], rel=0.01)
    assert losses["fp16"] == pytest.approx(losses["fp32"], rel=0.02)


def test_a_run_resumes_in_another_precision(work: Path, tmp_path: Path) -> None:
    config = TrainConfig(epochs=1, batch_size=8, device="cpu")
    train_stage1(work, tmp_path / "run", config, Stage1Config(hidden=16), progress=False)
    more = dataclasses.replace(config, epochs=2, precision="bf16")
    done = train_stage1(work, tmp_path / "run", more, Stage1Config(hidden=16), resume=True, val_dir=work,
                        progress=False)  # fmt: skip
    assert done.epochs_run == 1 and done.last_record["epoch"] == 2
    assert done.last_record["val"]["top1_fde_m"] > 0 and done.last_record["val"]["lane_filter_recall"] > 0.5


def test_cli_precision_option(tmp_path: Path, monkeypatch: Any) -> None:
    code, output = invoke(["train-stage1", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--precision", "x"])
    assert code == 2 and "fp32" in output


def test_setpred_trains_in_each_precision_to_the_fp32_losses(tmp_path: Path) -> None:
    from dtnt_pipeline.hashing import config_dict
    from dtnt_pipeline.model.setpred_net import SetPredictorConfig
    from dtnt_pipeline.train.checkpoint import save_checkpoint
    from dtnt_pipeline.train.configs import SetpredTrainConfig
    from dtnt_pipeline.train.setpred_trainer import train_setpred
    from tests.support import synthetic_work

    work = synthetic_work(tmp_path / "work", 32, seed=1)
    stage1 = tmp_path / "stage1.pt"  # train-setpred only records and embeds it
    save_checkpoint(stage1, {"model_config": config_dict(Stage1Config(hidden=8)),
                             "state_dict": Stage1Model(Stage1Config(hidden=8)).state_dict()})  # fmt: skip
    model = SetPredictorConfig(heads=3, k=3, hidden=16, max_goals=128)
    losses = {}
    for precision in ("fp32", "bf16", "fp16"):
        config = SetpredTrainConfig(epochs=1, batch_size=16, device="cpu", num_perturbations=10, precision=precision)
        done = train_setpred(work, stage1, tmp_path / precision, config, model, progress=False)
        losses[precision] = done.last_record["train"]["loss"]
    # the labels are searched from the predicted sets, so bf16's rounding of the goals (8 mantissa bits: ~4 cm at
    # 10 m) also moves the labels; fp16 (11 bits) stays closer
    assert losses["bf16"] == pytest.approx(losses["fp32"], rel=0.05)
    assert losses["fp16"] == pytest.approx(losses["fp32"], rel=0.02)


@pytest.mark.parametrize("precision", ["fp32", "fp16"])
def test_backward_step_checks_before_the_step(precision: str) -> None:
    """The finite check sees the gradients in fp32 (the loss alone under fp16 scaling, whose own overflow check
    skips such steps); a check that raises leaves the weights as they were."""
    model = torch.nn.Linear(2, 1)
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    scaler = grad_scaler(CPU, precision)
    seen: list[bool] = []

    def refuse(gradients: bool) -> None:
        seen.append(gradients)
        assert all(p.grad is not None for p in model.parameters())
        raise StageError("stop")

    before = [p.detach().clone() for p in model.parameters()]
    with pytest.raises(StageError, match="stop"):
        backward_step(model(torch.ones(1, 2)).sum(), optimizer, scaler, refuse)
    assert seen == [precision == "fp32"]
    assert all(torch.equal(a, b) for a, b in zip(before, model.parameters(), strict=True))
    backward_step(model(torch.ones(1, 2)).sum(), optimizer, scaler, seen.append)
    assert not all(torch.equal(a, b) for a, b in zip(before, model.parameters(), strict=True))
