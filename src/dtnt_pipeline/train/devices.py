"""One device parser and resolver for every command: `auto`, `cpu`, `cuda` or `cuda:N`.

`parse_device` checks the spelling only (no torch call), so the CLI can refuse a bad value before any work;
`resolve_device` turns a spelling into the torch.device this process uses, with one clear StageError for each
way it cannot: no CUDA, an index past the GPU count, an explicit index under torchrun (every rank would land on
the same GPU and NCCL fails with "Duplicate GPU detected"), a LOCAL_RANK past the GPU count.

Under torchrun with several ranks, `cuda` (or `auto` on a CUDA machine) maps rank r to cuda:LOCAL_RANK.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any

import click

from dtnt_pipeline.errors import StageError

if TYPE_CHECKING:  # torch is imported where it is used, so the command line can name DEVICE without it
    import torch

DEVICE_CHOICES = "auto|cpu|cuda|cuda:N"
PRECISIONS = ("fp32", "bf16", "fp16")  # --precision (model/precision.py), here so the CLI needs no torch
_SPELLING = re.compile(r"^(auto|cpu|cuda)(?::(\d+))?$")
DEVICE_HELP = "auto (cuda when available), cpu, cuda or cuda:N (under torchrun: cuda, each rank on cuda:LOCAL_RANK)."


def parse_device(name: str) -> str:
    """The canonical spelling of a --device value (lower case, no spaces); StageError when it is none of
    auto, cpu, cuda, cuda:N."""
    text = str(name).strip().lower()
    match = _SPELLING.match(text)
    if match is None or (match.group(2) is not None and match.group(1) != "cuda"):
        raise StageError(f"--device must be one of {DEVICE_CHOICES}, got {name!r}")
    return text


class DeviceType(click.ParamType):
    """click type of --device: the canonical spelling of `parse_device` (a usage error otherwise)."""

    name = "device"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> str:
        """`parse_device(value)`, or a click usage error naming the accepted values."""
        try:
            return parse_device(value)
        except StageError as exc:
            self.fail(str(exc), param, ctx)


DEVICE = DeviceType()


def resolve_device(name: str, *, distributed: bool = False, local_rank: int = 0) -> torch.device:
    """The device of this process for a --device spelling.

    distributed: this process is one of several torchrun ranks; local_rank: its LOCAL_RANK. `auto` is cuda when
    torch sees a GPU, else cpu. StageError when CUDA is asked for but absent, an index is past the GPU count, an
    explicit cuda:N is given with several ranks, or LOCAL_RANK has no GPU of its own.
    """
    import torch

    text = parse_device(name)
    if text == "auto":
        text = "cuda" if torch.cuda.is_available() else "cpu"
    if text == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise StageError(f"--device {text} was asked for but no CUDA device is available (use --device cpu)")
    count = torch.cuda.device_count()
    device = torch.device(text)
    if distributed:
        return _rank_cuda(device, local_rank, count)
    if device.index is not None and device.index >= count:
        raise StageError(f"--device {text}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}")
    return device


def _rank_cuda(device: torch.device, local_rank: int, count: int) -> torch.device:
    """cuda:LOCAL_RANK for one of several torchrun ranks (see resolve_device)."""
    import torch

    if device.index is not None:
        raise StageError(
            f"--device {device} names one GPU, but torchrun started several ranks: pass --device cuda (each rank "
            "takes cuda:LOCAL_RANK) and choose the GPUs with CUDA_VISIBLE_DEVICES"
        )
    if local_rank >= count:
        raise StageError(
            f"LOCAL_RANK {local_rank} has no GPU of its own: this machine has {count} CUDA device(s); start at most "
            f"{count} processes per node (torchrun --nproc-per-node {count})"
        )
    return torch.device("cuda", local_rank)


def pin_batches(device: torch.device) -> bool:
    """Whether host batches should go to page-locked memory (copies to a CUDA device can then overlap)."""
    return device.type == "cuda"


def payload_to_cpu(value: Any) -> Any:
    """`value` (nested dicts / lists / tuples of tensors, e.g. a checkpoint payload) with every tensor on the CPU."""
    import torch

    if isinstance(value, torch.Tensor):
        return value.cpu()
    if isinstance(value, dict):
        return {k: payload_to_cpu(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(payload_to_cpu(v) for v in value)
    return value
