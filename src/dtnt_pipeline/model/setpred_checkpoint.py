"""Set-predictor checkpoints (`dtnt train-setpred` RUN_DIR/model.pt) and loading the models a predictor needs.

A set-predictor checkpoint is a torch.save'd dict: format "dtnt-setpred", model_config (SetPredictorConfig),
train_config, state_dict, data_hashes, and "stage1": {path, sha256} of the stage-1 checkpoint it was trained
on; RUN_DIR/model.pt also embeds that stage-1 checkpoint's payload under "stage1"/"payload" (weights, configs,
schema versions, data hashes) so that one file is enough for `dtnt predict`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from dtnt_pipeline.model.inference import CHECKPOINT_FORMAT, config_from_dict, load_payload, read_checkpoint
from dtnt_pipeline.model.setpred_net import GoalSetPredictor, SetPredictorConfig
from dtnt_pipeline.model.stage1_net import Stage1Model

SETPRED_FORMAT = "dtnt-setpred"
SETPRED_FORMAT_VERSION = 1
STAGE1_PAYLOAD_KEYS = ("format", "format_version", "model_config", "train_config", "schema_versions",
                       "data_hashes", "val_data_hashes", "data_dir", "code_version", "state_dict", "epoch",
                       "time_base")  # fmt: skip


def read_setpred_checkpoint(path: Path | str, device: torch.device | str = "cpu") -> dict[str, Any]:
    """The payload of a set-predictor checkpoint; ValueError when the file is not one."""
    payload = load_payload(path, device)
    if not isinstance(payload, dict) or payload.get("format") != SETPRED_FORMAT:
        raise ValueError(f"{path} is not a set-predictor checkpoint (format {SETPRED_FORMAT!r})")
    if payload.get("format_version") != SETPRED_FORMAT_VERSION:
        raise ValueError(
            f"{path} has set-predictor format version {payload.get('format_version')}, this code reads "
            f"{SETPRED_FORMAT_VERSION}"
        )
    return payload


def setpred_config_from_dict(values: dict[str, Any]) -> SetPredictorConfig:
    """A SetPredictorConfig from a stored dict (unknown keys ignored, missing ones at their defaults)."""
    known = {f.name for f in dataclasses.fields(SetPredictorConfig)}
    return SetPredictorConfig(**{k: v for k, v in values.items() if k in known})


def setpred_from_payload(payload: dict[str, Any], device: torch.device | str = "cpu") -> GoalSetPredictor:
    """The set predictor of a checkpoint payload, on `device`, in eval mode."""
    model = GoalSetPredictor(setpred_config_from_dict(payload["model_config"]))
    model.load_state_dict(payload["state_dict"])
    return model.to(device).eval()


def stage1_from_payload(payload: dict[str, Any], device: torch.device | str = "cpu") -> Stage1Model:
    """The stage-1 model of a stage-1 checkpoint payload, on `device`, in eval mode."""
    model = Stage1Model(config_from_dict(payload["model_config"]))
    model.load_state_dict(payload["state_dict"])
    return model.to(device).eval()


@dataclass
class LoadedPredictor:
    """What a predictor checkpoint gives: the stage-1 model and its payload (metadata: schema versions, data
    hashes, configs), the set predictor (None for a stage-1 checkpoint) and its payload."""

    stage1: Stage1Model
    stage1_meta: dict[str, Any]
    setpred: GoalSetPredictor | None
    setpred_meta: dict[str, Any] | None


def load_predictor(path: Path | str, device: torch.device | str = "cpu") -> LoadedPredictor:
    """Load a set-predictor model.pt (stage 1 from its embedded payload) or a plain stage-1 checkpoint.

    ValueError when the file is neither, or a set-predictor checkpoint without an embedded stage 1 (an epoch
    checkpoint: use RUN_DIR/model.pt). The file is read onto the CPU and the models are moved to `device`.
    """
    payload = load_payload(path, "cpu")
    if isinstance(payload, dict) and payload.get("format") == CHECKPOINT_FORMAT:
        meta = read_checkpoint(path, "cpu")
        return LoadedPredictor(stage1_from_payload(meta, device), meta, None, None)
    meta = read_setpred_checkpoint(path, "cpu")
    stage1 = meta.get("stage1", {}).get("payload")
    if stage1 is None:
        raise ValueError(f"{path} does not embed its stage-1 model (an epoch checkpoint?): use RUN_DIR/model.pt")
    return LoadedPredictor(stage1_from_payload(stage1, device), stage1, setpred_from_payload(meta, device), meta)
