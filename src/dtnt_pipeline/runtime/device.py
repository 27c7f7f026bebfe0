"""Device and thread settings shared by training, the heatmap stage and prediction: the one place that turns a
--device spelling (runtime/device_option.py) into the torch.device of this process.

`resolve_device` gives one clear StageError for each way it cannot: no CUDA, an index past the GPU count, an
explicit index under torchrun (every rank would land on the same GPU and NCCL fails with "Duplicate GPU
detected"), a LOCAL_RANK past the GPU count. Under torchrun with several ranks, `cuda` (or `auto` on a CUDA
machine) maps rank r to cuda:LOCAL_RANK.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Any

import torch

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.runtime.device_option import parse_device
from dtnt_pipeline.runtime.distributed import SINGLE, DistContext


def device_name(name: str) -> str:
    """The canonical spelling of `name` (StageError for a bad one), `auto` turned into "cuda" when a CUDA device
    is available, else "cpu"."""
    text = parse_device(name)
    if text == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return text


def resolve_device(name: str, ctx: DistContext = SINGLE) -> torch.device:
    """The device of this process for a --device spelling; with several ranks in `ctx`, `cuda` is cuda:LOCAL_RANK.

    StageError when CUDA is asked for but absent, an index is past the GPU count, an explicit cuda:N is given
    with several ranks, or LOCAL_RANK has no GPU of its own.
    """
    text = device_name(name)
    if text == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise StageError(f"--device {text} was asked for but no CUDA device is available (use --device cpu)")
    count = torch.cuda.device_count()
    device = torch.device(text)
    if ctx.enabled:
        return _rank_cuda(device, ctx.local_rank, count)
    if device.index is not None and device.index >= count:
        raise StageError(f"--device {text}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}")
    return device


def _rank_cuda(device: torch.device, local_rank: int, count: int) -> torch.device:
    """cuda:LOCAL_RANK for one of several torchrun ranks (see resolve_device)."""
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
    if isinstance(value, torch.Tensor):
        return value.cpu()
    if isinstance(value, dict):
        return {k: payload_to_cpu(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(payload_to_cpu(v) for v in value)
    return value


def threads_per_worker(workers: int) -> int:
    """Torch threads for each of `workers` processes so that they share the machine's cores."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Run the block with `threads` torch intra-op threads (0: unchanged); the previous count is restored, so a
    task run in the calling process leaves its setting alone."""
    before = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)
