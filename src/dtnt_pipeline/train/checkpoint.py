"""Atomic checkpoint files of a stage-1 run.

Layout of RUN_DIR::

    model.pt                      final weights + model config + schema versions + data manifest hashes
    checkpoints/epoch-001.pt      the same plus optimiser, scheduler and epoch, after each epoch
    metrics.jsonl                 one record per finished epoch (train/metrics_log.py)
"""

from __future__ import annotations

import io
import re
from pathlib import Path
from typing import Any

import torch

from dtnt_pipeline.io.atomic import write_bytes_atomic
from dtnt_pipeline.model.inference import CHECKPOINT_FORMAT, CHECKPOINT_FORMAT_VERSION, read_checkpoint

MODEL_FILE = "model.pt"
CHECKPOINT_DIR = "checkpoints"
_EPOCH_FILE = re.compile(r"^epoch-(\d{3,})\.pt$")


def checkpoint_path(run_dir: Path, epoch: int) -> Path:
    """RUN_DIR/checkpoints/epoch-XXX.pt of the 1-based `epoch`."""
    return Path(run_dir) / CHECKPOINT_DIR / f"epoch-{epoch:03d}.pt"


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The epoch checkpoint with the highest epoch number, or None."""
    found = [
        (int(m.group(1)), p)
        for p in (Path(run_dir) / CHECKPOINT_DIR).glob("epoch-*.pt")
        if (m := _EPOCH_FILE.match(p.name))
    ]
    return max(found)[1] if found else None


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Atomically write `payload` (plus the format tag) with torch.save."""
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    torch.save({"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_FORMAT_VERSION, **payload}, buffer)
    write_bytes_atomic(path, buffer.getvalue())


def load_checkpoint(path: Path, device: torch.device | str = "cpu") -> dict[str, Any]:
    """A checkpoint payload (ValueError when `path` is not a stage-1 checkpoint)."""
    return read_checkpoint(path, device)
