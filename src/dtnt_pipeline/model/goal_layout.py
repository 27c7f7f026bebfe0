"""The chunked goal layout of `GoalScorer.folded`, computed with numpy on the host while a batch is collated.

`segments.chunk_layout` and `segments.key_buckets` compute the same layout from device tensors, at the price of
several device-to-host syncs per batch (bincount, repeat_interleave, the bucket widths as Python ints). A batch
that carries a `GoalLayout` (collate(..., goal_chunks=(chunk, buckets))) needs none: the layout travels to the
device with the batch (pinned, non-blocking) and the training step never waits for the device.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import torch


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


def chunk_layout_numpy(goal_counts: np.ndarray, chunk: int) -> tuple[np.ndarray, np.ndarray]:
    """(position (G,), chunk_sample (C,)) int64 of samples with goal_counts (B,) goals (segments.chunk_layout)."""
    counts = np.asarray(goal_counts, dtype=np.int64)
    chunks = (counts + chunk - 1) // chunk
    chunk_start = np.cumsum(chunks) - chunks
    row_start = np.cumsum(counts) - counts
    segment = np.repeat(np.arange(len(counts)), counts)
    rank = np.arange(len(segment)) - row_start[segment]
    position = (chunk_start[segment] + rank // chunk) * chunk + rank % chunk
    return position.astype(np.int64), np.repeat(np.arange(len(counts)), chunks).astype(np.int64)


def key_buckets_numpy(counts: np.ndarray, buckets: int = 3) -> list[tuple[np.ndarray, int]]:
    """segments.key_buckets on the host: [(row indices, width)] with the least total padded width."""
    counts = np.asarray(counts, dtype=np.int64)
    if len(counts) == 0:
        return []
    order = np.argsort(counts, kind="stable")
    ordered = counts[order]
    n, top = len(ordered), ordered[-1]
    rank = np.arange(n)
    two = (rank + 1) * ordered + (n - 1 - rank) * top
    if buckets >= 3 and n > 2:
        i, j = rank[:, None], rank[None, :]
        three = (i + 1) * ordered[:, None] + (j - i) * ordered[None, :] + (n - 1 - j) * top
        three = np.where(j > i, three, int(two.max()) + 1)
        flat = int(np.argmin(three))
        cuts = [flat // n + 1, flat % n + 1]
    elif buckets >= 2:
        cuts = [int(np.argmin(two)) + 1]
    else:
        cuts = []
    bounds = sorted({0, n, *cuts})
    return [(order[a:b], int(ordered[b - 1])) for a, b in itertools.pairwise(bounds)]


def goal_layout(goal_counts: np.ndarray, key_counts: np.ndarray, chunk: int, buckets: int) -> GoalLayout:
    """The layout of samples with goal_counts (B,) goals and key_counts (B,) polylines (CPU tensors)."""
    position, chunk_sample = chunk_layout_numpy(goal_counts, chunk)
    groups = key_buckets_numpy(np.asarray(key_counts, dtype=np.int64)[chunk_sample], buckets)
    return GoalLayout(chunk, buckets, torch.from_numpy(position), torch.from_numpy(chunk_sample),
                      [(torch.from_numpy(np.ascontiguousarray(ids)), width) for ids, width in groups])  # fmt: skip
