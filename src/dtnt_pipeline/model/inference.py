"""Stage-1 inference: load a checkpoint, dense goal heatmaps with lane filtering, trajectory completion.

Used by `dtnt train-stage1` (validation), pseudo-labelling and prediction. Every function is batched: one
encoder pass per batch, no per-sample model calls.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dtnt_pipeline.model.batch import Stage1Batch
from dtnt_pipeline.model.precision import at_least_fp32
from dtnt_pipeline.model.segments import segment_log_softmax
from dtnt_pipeline.model.stage1_net import Context, Stage1Config, Stage1Model

CHECKPOINT_FORMAT = "dtnt-stage1"
CHECKPOINT_FORMAT_VERSION = 1


def config_from_dict(values: dict[str, Any]) -> Stage1Config:
    """A Stage1Config from a stored dict (unknown keys ignored, missing ones at their defaults)."""
    known = {f.name for f in dataclasses.fields(Stage1Config)}
    return Stage1Config(**{k: v for k, v in values.items() if k in known})


CHECKPOINT_FIX = (
    "pass a model.pt or epoch-*.pt written by `dtnt train-stage1` / `dtnt train-setpred`; an epoch checkpoint "
    "cut short can be deleted and the run resumed (--resume) from the one before"
)
_ZIP_MAGIC = b"PK\x03\x04"  # torch.save's format: a zip archive


def checkpoint_problem(path: Path) -> str:
    """What is wrong with a checkpoint file torch cannot load: empty, truncated or corrupt, or not one at all."""
    size = path.stat().st_size
    if size == 0:
        return "is empty (0 bytes; a run stopped while writing it?)"
    with open(path, "rb") as handle:
        head = handle.read(16)
    if head.startswith(_ZIP_MAGIC):
        return f"is truncated or corrupt ({size:,} bytes; its zip archive cannot be read)"
    return f"is not a torch checkpoint (it starts with {head[:8]!r}, not a zip archive)"


def load_payload(path: Path | str, device: torch.device | str = "cpu") -> Any:
    """torch.load (weights only) of a checkpoint; ValueError in one line naming the file, what is wrong with
    it (missing, empty, truncated, not a checkpoint) and what to do, instead of torch's own errors."""
    path = Path(path)
    if not path.is_file():
        what = "is a directory" if path.is_dir() else "does not exist"
        raise ValueError(f"checkpoint {path} {what}: {CHECKPOINT_FIX}")
    try:
        return torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, UnpicklingError, EOFError, KeyError, OSError(22), ...
        raise ValueError(f"checkpoint {path} {checkpoint_problem(path)}: {CHECKPOINT_FIX}") from exc


def read_checkpoint(path: Path | str, device: torch.device | str = "cpu") -> dict[str, Any]:
    """The payload of a stage-1 checkpoint; ValueError when the file is not one."""
    payload = load_payload(path, device)
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a stage-1 checkpoint (format {CHECKPOINT_FORMAT!r})")
    if payload.get("format_version") != CHECKPOINT_FORMAT_VERSION:
        raise ValueError(
            f"{path} has checkpoint format version {payload.get('format_version')}, this code reads "
            f"{CHECKPOINT_FORMAT_VERSION}"
        )
    return payload


def load_stage1(path: Path | str, device: torch.device | str = "cpu") -> Stage1Model:
    """The stage-1 model stored at `path` (model.pt or an epoch checkpoint), on `device`, in eval mode.

    The checkpoint's metadata (schema versions, data manifest hashes, configs) is in
    `read_checkpoint(path)`; check it against a dataset with `dataset.pairs.check_dataset`. The file is read onto
    the CPU and the model moved to `device`.
    """
    payload = read_checkpoint(path, "cpu")
    model = Stage1Model(config_from_dict(payload["model_config"]))
    model.load_state_dict(payload["state_dict"])
    return model.to(device).eval()


def lane_keep_mask(lane_logits: torch.Tensor, lane_mask: torch.Tensor, keep_prob: float) -> torch.Tensor:
    """(B, P) bool: lanes in descending probability until their cumulative probability reaches `keep_prob`.

    lane_logits: (B, P); lane_mask: (B, P) bool real lanes. The lane that crosses `keep_prob` is kept.
    """
    if keep_prob >= 1.0:
        return lane_mask.clone()
    probs = torch.softmax(lane_logits, dim=1)
    ordered, order = torch.sort(probs, dim=1, descending=True)
    before = torch.cumsum(ordered, dim=1) - ordered
    keep_sorted = (before < keep_prob) & lane_mask.gather(1, order)
    return torch.zeros_like(lane_mask).scatter(1, order, keep_sorted)


def goal_keep_mask(batch: Stage1Batch, lane_keep: torch.Tensor) -> torch.Tensor:
    """(G,) bool: goals in the sampling region of ANY kept lane (`goal_cover_*` pairs, the paper's rule); a
    sample with no such goal keeps all its goals."""
    pair_sample = batch.goal_sample.index_select(0, batch.goal_cover_goal)
    pair_kept = lane_keep.reshape(-1)[pair_sample * lane_keep.shape[1] + batch.goal_cover_slot]
    hits = torch.zeros(len(batch.goal_sample), dtype=torch.long, device=lane_keep.device)
    keep = hits.index_add(0, batch.goal_cover_goal, pair_kept.long()) > 0
    kept = torch.zeros(batch.num_samples, dtype=torch.long, device=keep.device)
    kept = kept.index_add(0, batch.goal_sample, keep.long())
    return keep | (kept == 0)[batch.goal_sample]


@dataclasses.dataclass
class Stage1Output:
    """Stage 1's lane-filtered scores of a batch's candidates: probs (G,) (0 for filtered goals), kept (G,) bool,
    lane_keep (B, P) bool. Not a heatmap yet: `dataset.stage1_heatmaps.build_heatmaps` makes the stored
    heatmaps (`goals.heatmap.HeatmapBatch`) from it."""

    probs: torch.Tensor
    kept: torch.Tensor
    lane_keep: torch.Tensor


def heatmap_tensors(
    model: Stage1Model, batch: Stage1Batch, ctx: Context | None = None, keep_prob: float | None = None
) -> Stage1Output:
    """Lane-filtered goal probabilities of every candidate (no grad; `batch` on the model's device).

    keep_prob: cumulative lane probability to keep (default: the model config's lane_keep_prob, 0.95).
    """
    keep_prob = model.config.lane_keep_prob if keep_prob is None else keep_prob
    with torch.no_grad():
        ctx = ctx if ctx is not None else model.encode(batch)
        lane_keep = lane_keep_mask(at_least_fp32(model.lane_logits(ctx)), ctx.lane_mask, keep_prob)
        kept = goal_keep_mask(batch, lane_keep)
        index = torch.nonzero(kept)[:, 0]
        sample = batch.goal_sample.index_select(0, index)
        logits = model.goal_logits(ctx, batch.goals.index_select(0, index), sample)
        probs_kept = segment_log_softmax(at_least_fp32(logits), sample, batch.num_samples).exp()
        probs = torch.zeros(len(kept), dtype=probs_kept.dtype, device=kept.device).index_copy(0, index, probs_kept)
    return Stage1Output(probs, kept, lane_keep)


def predict_heatmaps(
    model: Stage1Model, batch: Stage1Batch, keep_prob: float | None = None
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per sample (goals (N, 2) float32 metres, probs (N,) float32 summing to 1, 0 off the kept lanes).

    keep_prob: lane filtering's cumulative probability (default: the model's lane_keep_prob; 1.0 keeps every
    lane). The batch is moved to the model's device; the model is used as it is (call .eval() first).
    """
    device = next(model.parameters()).device
    batch = batch.to(device)
    probs = heatmap_tensors(model, batch, keep_prob=keep_prob).probs.cpu().numpy()
    goals = batch.goals.cpu().numpy()
    offsets = batch.goal_offsets.cpu().numpy()
    return [(goals[a:b], probs[a:b]) for a, b in itertools.pairwise(offsets)]


def complete_trajectories(model: Stage1Model, batch: Stage1Batch, goals: torch.Tensor | np.ndarray) -> torch.Tensor:
    """(B, K, T, 2) float32 trajectories (metres, normalised frame) ending near goals (B, K, 2) metres.

    Returned on the model's device, without grad.
    """
    device = next(model.parameters()).device
    goal_tensor = torch.as_tensor(np.asarray(goals) if not isinstance(goals, torch.Tensor) else goals)
    with torch.no_grad():
        ctx = model.encode(batch.to(device))
        return model.complete(ctx, goal_tensor.to(device=device, dtype=torch.float32))
