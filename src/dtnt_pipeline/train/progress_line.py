"""The loss on a training progress bar without a device-to-host sync per step."""

from __future__ import annotations

import time
from typing import Any

import torch


class LossLine:
    """Shows a loss on `bar`'s line at most once per `every_s` seconds, and never when the bar is hidden: each
    update reads the loss from the device (a sync), so a hidden bar costs none."""

    def __init__(self, bar: Any, every_s: float = 1.0) -> None:
        """Show on `bar` (a tqdm bar, or anything with set_postfix) at most every `every_s` seconds."""
        self.bar, self.every_s = bar, every_s
        self.last = float("-inf")

    def update(self, loss: torch.Tensor, scale: float = 1.0) -> None:
        """Show `loss` x `scale` if the bar is visible and the last update is old enough."""
        if getattr(self.bar, "disable", False):
            return
        now = time.monotonic()
        if now - self.last < self.every_s:
            return
        self.last = now
        self.bar.set_postfix(loss=f"{float(loss.detach()) * scale:.3f}", refresh=False)
