"""Check that a stage-1 checkpoint payload builds its model before any work is planned on it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from dtnt_pipeline.errors import StageError

FIX = "give a model.pt written by `dtnt train-stage1` (or retrain)"


def verify_stage1_payload(payload: dict[str, Any], path: Path | str) -> None:
    """StageError in one line when `payload` has no model_config / state_dict or its tensors do not fit."""
    from dtnt_pipeline.model.inference import config_from_dict
    from dtnt_pipeline.model.stage1_net import Stage1Model

    for key in ("model_config", "state_dict"):
        if not isinstance(payload.get(key), dict):
            raise StageError(f"--checkpoint {path} has no {key}: {FIX}")
    try:
        Stage1Model(config_from_dict(payload["model_config"])).load_state_dict(payload["state_dict"])
    except (RuntimeError, TypeError, ValueError, KeyError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise StageError(f"--checkpoint {path} does not fit its model ({first}): {FIX}") from exc
