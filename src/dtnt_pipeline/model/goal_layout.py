"""The chunked goal layout of `GoalScorer.folded`, computed on the host while a batch is collated.

`segments.chunk_layout` and `segments.key_buckets` compute the same layout from device tensors, at the price of
several device-to-host syncs per batch (bincount, repeat_interleave, the bucket widths as Python ints). A batch
that carries a `GoalLayout` (collate(..., goal_chunks=(chunk, buckets))) needs none: the layout travels to the
device with the batch (pinned, non-blocking) and the training step never waits for the device.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dtnt_pipeline.model.segments import chunk_layout, key_buckets


@dataclass
class GoalLayout:
    """Goals of B samples in chunks of `chunk` slots (see segments.chunk_layout), chunks in key buckets.

    position (G,) int64: slot of each goal in the flat (C * chunk) grid; chunk_sample (C,) int64: the sample of
    each chunk; groups: [(chunk indices (m,) int64, key width)] (see segments.key_buckets); chunk, buckets: the
    settings it was computed for.
    """

    chunk: int
    buckets: int
    position: torch.Tensor
    chunk_sample: torch.Tensor
    groups: list[tuple[torch.Tensor, int]]

    def matches(self, chunk: int, buckets: int) -> bool:
        """True when the layout was computed for these settings."""
        return self.chunk == chunk and self.buckets == buckets

    def to(self, device: torch.device | str, non_blocking: bool = False) -> GoalLayout:
        """A copy with every tensor on `device`."""
        return GoalLayout(
            self.chunk, self.buckets, self.position.to(device, non_blocking=non_blocking),
            self.chunk_sample.to(device, non_blocking=non_blocking),
            [(ids.to(device, non_blocking=non_blocking), width) for ids, width in self.groups],
        )  # fmt: skip

    def pin_memory(self) -> GoalLayout:
        """A copy in page-locked host memory."""
        return GoalLayout(self.chunk, self.buckets, self.position.pin_memory(), self.chunk_sample.pin_memory(),
                          [(ids.pin_memory(), width) for ids, width in self.groups])  # fmt: skip


def goal_layout(goal_counts: np.ndarray, key_counts: np.ndarray, chunk: int, buckets: int) -> GoalLayout:
    """The layout of samples with goal_counts (B,) goals and key_counts (B,) polylines, on the CPU.

    The same functions as the device path (segments.chunk_layout, segments.key_buckets), run on host tensors
    (no device involved), so both give the same chunks in the same order and hence the same float sums.
    """
    counts = torch.from_numpy(np.asarray(goal_counts, dtype=np.int64))
    owner = torch.repeat_interleave(torch.arange(len(counts)), counts)
    position, chunk_sample = chunk_layout(owner, len(counts), chunk)
    keys = torch.from_numpy(np.asarray(key_counts, dtype=np.int64)).index_select(0, chunk_sample)
    return GoalLayout(chunk, buckets, position, chunk_sample, key_buckets(keys, buckets))
