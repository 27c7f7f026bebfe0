"""The encoded scene shared by the stage-1 heads."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class Context:
    """Encoded scene of B samples with up to P polylines, hidden width H.

    polylines: (B, P, H) the global graph's features L (0 where padded); mask: (B, P) bool real polylines;
    lane_mask: (B, P) bool lane centerlines; target: (B, H) the target agent's feature L[:, 0].
    """

    polylines: torch.Tensor
    mask: torch.Tensor
    lane_mask: torch.Tensor
    target: torch.Tensor
