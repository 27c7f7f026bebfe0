"""train/finite.py: the per-step finite check, immediate on the CPU and read in groups elsewhere."""

from __future__ import annotations

import pytest
import torch

from dtnt_pipeline.train.finite import FiniteGuard, NonFiniteError, check_step


def _model_with_grads(bad_grad: bool = False) -> torch.nn.Module:
    model = torch.nn.Linear(2, 1)
    model(torch.ones(1, 2)).sum().backward()
    if bad_grad:
        model.bias.grad = torch.tensor([float("inf")])
    return model


def test_check_step_names_the_loss_or_the_gradient() -> None:
    ok = _model_with_grads()
    check_step(torch.tensor(1.0), ok, ["a"], 0)
    with pytest.raises(NonFiniteError, match=r"epoch 1: the loss is nan on the batch of samples a, b"):
        check_step(torch.tensor(float("nan")), ok, ["a", "b"], 0)
    bad = _model_with_grads(bad_grad=True)
    with pytest.raises(NonFiniteError, match="a gradient is not finite"):
        check_step(torch.tensor(1.0), bad, ["a"], 0)
    check_step(torch.tensor(1.0), bad, ["a"], 0, gradients=False)  # fp16 scaling: the loss alone
    ids = [f"s{i}" for i in range(8)]
    with pytest.raises(NonFiniteError, match=r"s0, s1, s2, s3, s4 \(\+3 more\)"):
        check_step(torch.tensor(float("inf")), ok, ids, 0)


def test_the_guard_checks_every_cpu_step_at_once() -> None:
    guard, model = FiniteGuard(torch.device("cpu"), epoch=0, every=10), _model_with_grads()
    guard(torch.tensor(1.0), model, ["a"], True)
    with pytest.raises(NonFiniteError, match="samples b"):
        guard(torch.tensor(float("nan")), model, ["b"], True)


def test_the_guard_reads_other_devices_in_groups_and_names_the_first_bad_step() -> None:
    guard, model = FiniteGuard(torch.device("cuda"), epoch=2, every=3), _model_with_grads()
    guard(torch.tensor(1.0), model, ["a"], True)
    guard(torch.tensor(float("nan")), model, ["b"], True)  # pending: not read yet
    with pytest.raises(NonFiniteError, match=r"epoch 3: the loss is nan on the batch of samples b;"):
        guard(torch.tensor(float("inf")), model, ["c"], True)  # the third step reads all three
    assert guard.pending == []
    guard(torch.tensor(1.0), _model_with_grads(bad_grad=True), ["d"], True)
    with pytest.raises(NonFiniteError, match="a gradient is not finite on the batch of samples d"):
        guard.flush()  # the end of the epoch reads what is left
    guard.flush()  # nothing pending: nothing to read
