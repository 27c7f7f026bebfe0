"""Data-parallel training over several processes or machines (torch.distributed; launched with torchrun).

Every rank reads the same shuffled stream of *global* batches (`--batch-size` is the global batch) and keeps its
own contiguous slice of each one, so a run on W processes takes the same optimisation steps as a run on one:
the loss of each rank is its share of the global-batch sum divided by the global label counts, times W, and
DistributedDataParallel's gradient averaging turns that into the gradient of the global-batch mean.
Rank 0 alone writes the run directory (checkpoints, metrics.jsonl, model.pt); it decides whether the run can
start or resume and broadcasts that decision and the restored state, so only the training data has to be
visible on every machine. Epoch metrics are sums and counts reduced over the ranks.

Backends: gloo on CPU, nccl on CUDA (each rank on cuda:LOCAL_RANK).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

from dtnt_pipeline.errors import StageError

T = TypeVar("T")


@dataclass(frozen=True)
class DistContext:
    """This process's place in a data-parallel run: rank (0-based), world size and the rank on its machine."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        """True when more than one process trains."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """True on rank 0, the process that writes the run directory."""
        return self.rank == 0

    def share(self, rows: int) -> tuple[int, int]:
        """(start, stop) of this rank's contiguous slice of `rows` global-batch rows (sizes differ by <= 1)."""
        return rows * self.rank // self.world_size, rows * (self.rank + 1) // self.world_size


SINGLE = DistContext()


def from_environment(environ: Mapping[str, str] | None = None) -> DistContext:
    """The DistContext torchrun describes in RANK / WORLD_SIZE / LOCAL_RANK (one process when they are unset).

    StageError on values that are not consistent integers.
    """
    env = os.environ if environ is None else environ
    try:
        world = int(env.get("WORLD_SIZE", "1"))
        rank = int(env.get("RANK", "0"))
        local = int(env.get("LOCAL_RANK", str(rank)))
    except ValueError as exc:
        raise StageError(f"torchrun's RANK / WORLD_SIZE / LOCAL_RANK are not integers: {exc}") from exc
    if world < 1 or not 0 <= rank < world or local < 0:
        raise StageError(f"inconsistent distributed environment: RANK={rank}, WORLD_SIZE={world}, LOCAL_RANK={local}")
    return DistContext(rank=rank, world_size=world, local_rank=local)


def rank_device(device: torch.device, ctx: DistContext) -> torch.device:
    """The device this rank trains on: cuda:LOCAL_RANK when training on CUDA with several ranks."""
    if ctx.enabled and device.type == "cuda" and device.index is None:
        return torch.device("cuda", ctx.local_rank)
    return device


@contextmanager
def process_group(ctx: DistContext, device: torch.device) -> Iterator[None]:
    """Join the process group of `ctx` for the duration (gloo on CPU, nccl on CUDA); nothing for one process.

    Needs torchrun's MASTER_ADDR / MASTER_PORT; a group that is already initialised is used and left alone.
    """
    if not ctx.enabled or dist.is_initialized():
        yield
        return
    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        torch.cuda.set_device(device)
    try:
        dist.init_process_group(backend=backend, rank=ctx.rank, world_size=ctx.world_size)
    except (RuntimeError, ValueError) as exc:
        raise StageError(f"could not join the {backend} process group (launch with torchrun): {exc}") from exc
    try:
        yield
    finally:
        dist.destroy_process_group()


def wrap(model: torch.nn.Module, ctx: DistContext, device: torch.device) -> torch.nn.Module:
    """`model` in DistributedDataParallel when several ranks train (it broadcasts rank 0's weights), else itself."""
    if not ctx.enabled:
        return model
    ids = [device.index] if device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=ids)


def on_main(ctx: DistContext, action: Callable[[], T]) -> T | None:
    """Run `action` on rank 0 only; every rank raises the StageError it raised (the others get None)."""
    result: T | None = None
    error: str | None = None
    if ctx.is_main:
        try:
            result = action()
        except StageError as exc:
            if not ctx.enabled:
                raise
            error = str(exc)
    if ctx.enabled:
        box = [error]
        dist.broadcast_object_list(box, src=0)
        error = box[0]
    if error is not None:
        raise StageError(error)
    return result


def broadcast(ctx: DistContext, value: T | None) -> T:
    """Rank 0's `value` on every rank (any picklable object, e.g. a state dict)."""
    if not ctx.enabled:
        return value  # type: ignore[return-value]
    box = [value]
    dist.broadcast_object_list(box, src=0)
    return box[0]  # type: ignore[return-value]


def _comm_device() -> torch.device:
    """Where collective tensors must live: the current CUDA device for nccl, the CPU for gloo."""
    if dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def _all_reduce(values: torch.Tensor, op: Any) -> torch.Tensor:
    """A detached copy of `values` reduced over the ranks with `op`, on `values`' device."""
    total = values.detach().to(_comm_device(), copy=True)
    dist.all_reduce(total, op=op)
    return total.to(values.device)


def global_sum(ctx: DistContext, values: torch.Tensor) -> torch.Tensor:
    """`values` summed over the ranks (a detached copy; the input itself when one process trains)."""
    if not ctx.enabled:
        return values
    return _all_reduce(values, dist.ReduceOp.SUM)


def reduce_sums(ctx: DistContext, sums: dict[str, float]) -> dict[str, float]:
    """A dict of float sums added up over the ranks (every rank must pass the same keys)."""
    if not ctx.enabled:
        return dict(sums)
    keys = sorted(sums)
    total = global_sum(ctx, torch.tensor([sums[k] for k in keys], dtype=torch.float64))
    return dict(zip(keys, total.tolist(), strict=True))


def reduce_max(ctx: DistContext, value: float) -> float:
    """The largest `value` over the ranks (e.g. the slowest rank's epoch time)."""
    if not ctx.enabled:
        return value
    return float(_all_reduce(torch.tensor([value], dtype=torch.float64), dist.ReduceOp.MAX).item())


def barrier(ctx: DistContext) -> None:
    """Wait until every rank gets here (nothing for one process)."""
    if ctx.enabled:
        dist.barrier()


def rank_slices(pairs: Iterator[tuple[Any, Any]], ctx: DistContext, *, training: bool) -> Iterator[tuple[Any, Any]]:
    """This rank's slice of each row-aligned pair of global-batch tables (anything with num_rows and slice).

    training: drop global batches with fewer rows than ranks (every rank must take the same number of steps);
    otherwise a rank whose slice is empty just skips that batch.
    """
    for first, second in pairs:
        rows = first.num_rows
        if ctx.world_size == 1:
            yield first, second
            continue
        if training and rows < ctx.world_size:
            continue
        start, stop = ctx.share(rows)
        if stop > start:
            yield first.slice(start, stop - start), second.slice(start, stop - start)
