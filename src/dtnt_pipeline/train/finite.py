"""Training stops at the first non-finite loss or gradient, and no non-finite checkpoint is ever written.

`check_step` runs after `backward()` and before `optimizer.step()`, so the weights are never updated with a
NaN (`model.precision.backward_step`; under fp16 loss scaling it checks the loss only, since an overflowing
scaled gradient is the scaler's to skip). Gradients are all-reduced before it runs, so in a data-parallel run
every rank sees the same verdict and stops together. The verdict is the one host sync of a training step.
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


def check_step(
    loss: torch.Tensor, model: torch.nn.Module, sample_ids: Sequence[str], epoch: int, gradients: bool = True
) -> None:
    """NonFiniteError naming the batch's sample ids when `loss` or (with `gradients`) any gradient of `model` is
    not finite."""
    grads = [p.grad for p in model.parameters() if p.grad is not None] if gradients else []
    norms = torch._foreach_norm(grads) if grads else []
    values = torch.stack([loss.detach().reshape(()).float(), *[n.float() for n in norms]])
    finite = torch.isfinite(values).cpu()
    if bool(finite.all()):
        return
    what = f"the loss is {float(values[0])}" if not bool(finite[0]) else "a gradient is not finite"
    raise NonFiniteError(
        f"training stopped in epoch {epoch + 1}: {what} on the batch of samples {_ids(sample_ids)}; nothing "
        "of this epoch was saved. Check those samples' rows in DATA/vectors (re-run preprocess with this version "
        "to drop out-of-bounds values) or lower --lr"
    )


def check_weights(payload: Mapping[str, Any], path: Path) -> None:
    """NonFiniteError when a float tensor of payload["state_dict"] holds NaN or inf (before writing `path`)."""
    state = payload.get("state_dict") or {}
    for name, tensor in state.items():
        if isinstance(tensor, torch.Tensor) and tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise NonFiniteError(f"refusing to write {path}: weight {name} is not finite (training diverged)")
