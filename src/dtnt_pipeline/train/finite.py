"""Training stops at the first non-finite loss or gradient, and no non-finite checkpoint is ever written.

`check_step` runs after `backward()` and before `optimizer.step()` (the check hook of
`model.precision.backward_step`; under fp16 loss scaling it checks the loss only, since an overflowing scaled
gradient is the scaler's to skip), so the weights are never updated with a NaN. `FiniteGuard` does the same on
the CPU and reads a GPU's verdicts together every FLUSH_STEPS steps (no host sync per step). Gradients are
all-reduced before the check, so in a data-parallel run every rank sees the same verdict and stops together.
`check_weights` guards every checkpoint write (train/checkpoint.py).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from dtnt_pipeline.errors import StageError

SHOWN_IDS = 5


class NonFiniteError(StageError):
    """A non-finite loss, gradient or weight: training stopped (nothing non-finite was written)."""


def _ids(sample_ids: Sequence[str]) -> str:
    shown = ", ".join(map(str, sample_ids[:SHOWN_IDS]))
    more = len(sample_ids) - SHOWN_IDS
    return shown + (f" (+{more} more)" if more > 0 else "")


def _step_values(loss: torch.Tensor, model: torch.nn.Module, gradients: bool) -> torch.Tensor:
    """(1 + gradients,) on the loss's device: the loss, then the norm of each gradient (with `gradients`)."""
    grads = [p.grad for p in model.parameters() if p.grad is not None] if gradients else []
    norms = torch._foreach_norm(grads) if grads else []
    return torch.stack([loss.detach().reshape(()).float(), *[n.float() for n in norms]])


def _refuse(values: torch.Tensor, sample_ids: Sequence[str], epoch: int) -> None:
    finite = torch.isfinite(values).cpu()
    if bool(finite.all()):
        return
    what = f"the loss is {float(values[0])}" if not bool(finite[0]) else "a gradient is not finite"
    raise NonFiniteError(
        f"training stopped in epoch {epoch + 1}: {what} on the batch of samples {_ids(sample_ids)}; nothing "
        "of this epoch was saved. Check those samples' rows in DATA/vectors (re-run preprocess with this version "
        "to drop out-of-bounds values) or lower --lr"
    )


def check_step(
    loss: torch.Tensor, model: torch.nn.Module, sample_ids: Sequence[str], epoch: int, gradients: bool = True
) -> None:
    """NonFiniteError naming the batch's sample ids when `loss` or (with `gradients`) any gradient of `model` is
    not finite (one host sync)."""
    _refuse(_step_values(loss, model, gradients), sample_ids, epoch)


# Steps whose verdicts a GPU run reads at once: one host sync per FLUSH_STEPS steps instead of one per step.
FLUSH_STEPS = 32


class FiniteGuard:
    """`check_step` for a training loop that must not wait for the device at every step.

    On the CPU (where a sync is free) every step is checked before its optimiser step, as `check_step`. On
    another device the verdicts stay there and are read together every `every` steps and by `flush()` at the end
    of the epoch, so a run stops at most `every` - 1 steps after the bad one, still naming that batch and still
    before any checkpoint is written (the flush comes first). The step count, not a clock, decides when, so the
    ranks of a data-parallel run (which see the same all-reduced gradients) stop at the same step.
    """

    def __init__(self, device: torch.device, epoch: int, every: int = FLUSH_STEPS) -> None:
        self.every = 1 if device.type == "cpu" else max(1, every)
        self.epoch = epoch
        self.pending: list[tuple[torch.Tensor, Sequence[str]]] = []

    def __call__(self, loss: torch.Tensor, model: torch.nn.Module, sample_ids: Sequence[str], gradients: bool) -> None:
        """Record one step's loss and gradient norms (`model.precision.backward_step`'s check hook)."""
        self.pending.append((_step_values(loss, model, gradients), sample_ids))
        if len(self.pending) >= self.every:
            self.flush()

    def flush(self) -> None:
        """Read the pending verdicts (one host sync); NonFiniteError for the first bad step among them."""
        if not self.pending:
            return
        pending, self.pending = self.pending, []
        finite = torch.stack([torch.isfinite(values).all() for values, _ in pending]).cpu()
        for ok, (values, sample_ids) in zip(finite.tolist(), pending, strict=True):
            if not ok:
                _refuse(values, sample_ids, self.epoch)


def check_weights(payload: Mapping[str, Any], path: Path) -> None:
    """NonFiniteError when a float tensor of payload["state_dict"] holds NaN or inf (before writing `path`)."""
    state = payload.get("state_dict") or {}
    for name, tensor in state.items():
        if isinstance(tensor, torch.Tensor) and tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise NonFiniteError(f"refusing to write {path}: weight {name} is not finite (training diverged)")
