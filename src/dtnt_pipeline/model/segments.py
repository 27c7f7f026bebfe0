"""Segment (ragged) tensor operations: per-polyline max-pool, per-sample softmax, padded and chunked views.

A "segment" is a run of rows of a flat tensor that belong to one owner (a polyline, a sample); `segment` is
the (N,) int64 owner index of each row. None of these functions loop over segments in Python.
"""

from __future__ import annotations

import itertools

import torch

EXP_FLOOR = 70.0  # exp(-70) ~ 4e-31, well above float32's smallest normal number (1.2e-38)


def segment_max_nonneg(values: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """(S, D) max over consecutive runs of `lengths` (S,) rows of non-negative `values` (N, D).

    The runs must tile `values` in order (sum(lengths) == N); an empty run gives 0, which is also the floor
    of every max, so the values must be non-negative (they are post-ReLU features here). segment_reduce is
    about ten times faster than scatter_reduce for this on CPU, forward and backward.
    """
    return torch.segment_reduce(values, "max", lengths=lengths, axis=0, unsafe=True, initial=0.0)


def segment_log_softmax(logits: torch.Tensor, segment: torch.Tensor, num_segments: int) -> torch.Tensor:
    """(N,) log-softmax of `logits` (N,) within each segment; -inf logits get -inf.

    Terms below exp(-EXP_FLOOR) of a segment's largest are left out of its normaliser (a relative change
    under 1e-30) so that no denormal float is ever formed: denormal arithmetic is ~100x slower on x86 CPUs.
    """
    peak = logits.new_full((num_segments,), float("-inf"))
    peak = peak.scatter_reduce(0, segment, logits.detach(), reduce="amax", include_self=True)
    peak = torch.where(torch.isfinite(peak), peak, torch.zeros_like(peak))
    shifted = logits - peak.index_select(0, segment)
    terms = torch.where(shifted > -EXP_FLOOR, shifted, torch.full_like(shifted, float("-inf"))).exp()
    total = logits.new_zeros((num_segments,)).index_add(0, segment, terms)
    return shifted - total.clamp_min(torch.finfo(logits.dtype).tiny).log().index_select(0, segment)


def segment_argmax(values: torch.Tensor, segment: torch.Tensor, num_segments: int) -> torch.Tensor:
    """(S,) int64 row index of the largest of `values` (N,) in each segment (first on ties; -1 if empty)."""
    peak = values.new_full((num_segments,), float("-inf"))
    peak = peak.scatter_reduce(0, segment, values, reduce="amax", include_self=True)
    rows = torch.arange(len(values), device=values.device)
    candidate = torch.where(values == peak[segment], rows, torch.full_like(rows, len(values)))
    first = torch.full((num_segments,), len(values), dtype=torch.long, device=values.device)
    first = first.scatter_reduce(0, segment, candidate, reduce="amin", include_self=True)
    return torch.where(first < len(values), first, torch.full_like(first, -1))


def to_padded(
    values: torch.Tensor, sample: torch.Tensor, slot: torch.Tensor, num_samples: int, width: int
) -> torch.Tensor:
    """(B, width, D) zero-padded grid holding `values` (N, D) at [sample, slot]."""
    out = values.new_zeros((num_samples * width, values.shape[1]))
    out = out.index_copy(0, sample * width + slot, values)
    return out.view(num_samples, width, values.shape[1])


def padding_mask(counts: torch.Tensor, width: int) -> torch.Tensor:
    """(B, width) bool, True for the first counts[b] slots of row b."""
    return torch.arange(width, device=counts.device)[None, :] < counts[:, None]


def chunk_layout(segment: torch.Tensor, num_segments: int, chunk: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Split each segment of a sorted `segment` (N,) into chunks of at most `chunk` rows.

    Returns (position (N,) int64: row index in a flat (num_chunks * chunk) grid, chunk_segment (num_chunks,)
    int64: the segment of each chunk). A segment of n rows takes ceil(n / chunk) chunks, so the grid wastes
    fewer than `chunk` slots per segment, unlike padding every segment to the longest.
    """
    # index_add, not bincount: bincount syncs with the host to size its output
    counts = segment.new_zeros(num_segments).index_add_(0, segment, torch.ones_like(segment))
    chunks = (counts + chunk - 1) // chunk
    chunk_start = torch.cumsum(chunks, 0) - chunks
    row_start = torch.cumsum(counts, 0) - counts
    rank = torch.arange(len(segment), device=segment.device) - row_start[segment]
    position = (chunk_start[segment] + rank // chunk) * chunk + rank % chunk
    chunk_segment = torch.repeat_interleave(torch.arange(num_segments, device=segment.device), chunks)
    return position, chunk_segment


def key_buckets(counts: torch.Tensor, buckets: int = 3) -> list[tuple[torch.Tensor, int]]:
    """Split rows with `counts` (n,) real keys into at most `buckets` (1 to 3) groups padded to their widths.

    Returns [(row indices (m,) int64, width)]: a group's width is its largest count; the cut points minimise
    the total padded width sum(group size * width) (searched exhaustively).
    """
    if len(counts) == 0:
        return []
    ordered, order = torch.sort(counts)
    n, top = len(ordered), ordered[-1]
    rank = torch.arange(n, device=counts.device)
    # cost of cutting after rank i (then after rank j > i): rows up to i padded to ordered[i], ...
    two = (rank + 1) * ordered + (n - 1 - rank) * top
    if buckets >= 3 and n > 2:
        i, j = rank[:, None], rank[None, :]
        three = (i + 1) * ordered[:, None] + (j - i) * ordered[None, :] + (n - 1 - j) * top
        three = torch.where(j > i, three, torch.full_like(three, int(two.max()) + 1))
        flat = int(torch.argmin(three))
        cuts = [flat // n + 1, flat % n + 1]
    elif buckets >= 2:
        cuts = [int(torch.argmin(two)) + 1]
    else:
        cuts = []
    bounds = sorted({0, n, *cuts})
    return [(order[a:b], int(ordered[b - 1])) for a, b in itertools.pairwise(bounds)]
