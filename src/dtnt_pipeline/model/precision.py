"""Opt-in mixed precision (`--precision bf16|fp16|fp32`, default fp32) for training and prediction.

bf16 / fp16 run the forward pass under torch.autocast (matrix products in the low precision, the parameters and
Adam's state stay fp32); the log-softmax parts of the loss and of the heatmaps cast their logits to fp32 first,
and masked logits take `masked_logit(dtype)`, which fp16 can represent (-1e9 cannot: fp16 ends at -65504).
fp16 training scales the loss (torch.amp.GradScaler) so small gradients do not flush to zero; bf16 needs none.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

import torch

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.runtime.device_option import PRECISIONS

_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}
MASKED_LOGIT = -1e9  # the fp32 mask value; lower precisions use the most negative finite number of their dtype


def parse_precision(name: str) -> str:
    """The canonical spelling of a --precision value; StageError for anything but fp32, bf16, fp16."""
    text = str(name).strip().lower()
    if text not in PRECISIONS:
        raise StageError(f"--precision must be one of {', '.join(PRECISIONS)}, got {name!r}")
    return text


def masked_logit(dtype: torch.dtype) -> float:
    """The logit of a masked slot in `dtype`: -1e9, or the dtype's most negative finite value when that is
    larger (fp16); its softmax weight is exactly 0 next to any real logit."""
    return max(MASKED_LOGIT, float(torch.finfo(dtype).min))


def autocast(device: torch.device, precision: str) -> Any:
    """A context running the block in `precision` on `device` (nothing for fp32)."""
    precision = parse_precision(precision)
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=_DTYPES[precision])


# The stage-1 loss is about 10-30 nats: torch's default first scale (2**16) overflows fp16 (65504) and skips the
# first steps while it halves; 2**10 keeps the scaled loss representable from the first step.
FP16_INIT_SCALE = 2.0**10


def grad_scaler(device: torch.device, precision: str) -> torch.amp.GradScaler:
    """A loss scaler, enabled for fp16 only (a pass-through otherwise)."""
    return torch.amp.GradScaler(device.type, init_scale=FP16_INIT_SCALE, enabled=parse_precision(precision) == "fp16")


def backward_step(
    loss: torch.Tensor,
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler,
    check: Callable[[bool], None] | None = None,
) -> None:
    """zero_grad, backward of `loss` (scaled when the scaler is enabled) and one optimiser step.

    check(with_gradients) runs after the backward pass and before the step (train/finite.check_step): with the
    gradients in fp32 / bf16; under fp16 loss scaling on the loss alone, since an overflowing fp16 gradient is the
    scaler's to skip (it then lowers the scale), not a diverged run.
    """
    optimizer.zero_grad(set_to_none=True)
    if not scaler.is_enabled():
        loss.backward()
        if check is not None:
            check(True)
        optimizer.step()
        return
    scaler.scale(loss).backward()
    if check is not None:
        check(False)
    scaler.step(optimizer)
    scaler.update()


def at_least_fp32(values: torch.Tensor) -> torch.Tensor:
    """`values` cast up to fp32 when they are bf16 / fp16 (softmax and loss parts run in fp32), else as they are."""
    return values.float() if values.dtype in (torch.float16, torch.bfloat16) else values
