"""Device and thread settings shared by training, the heatmap stage and prediction."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import torch

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.runtime.distributed import SINGLE, DistContext, rank_device


def device_name(name: str) -> str:
    """`auto` -> "cuda" when a CUDA device is available, else "cpu"; any other name as it is."""
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return name


def resolve_device(name: str, ctx: DistContext = SINGLE) -> torch.device:
    """`auto` -> cuda when available, else cpu; otherwise the named device (StageError if cuda is missing).

    With several ranks in `ctx`, a plain `cuda` becomes this rank's cuda:LOCAL_RANK.
    """
    name = device_name(name)
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise StageError("--device cuda was asked for but no CUDA device is available")
    return rank_device(torch.device(name), ctx)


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
