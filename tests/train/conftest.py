"""Fixtures shared by the set-predictor trainer tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from dtnt_pipeline.hashing import config_dict
from dtnt_pipeline.model.stage1_net import Stage1Config, Stage1Model
from dtnt_pipeline.train.checkpoint import save_checkpoint


@pytest.fixture(scope="module")
def stage1_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny (untrained) stage-1 checkpoint: train-setpred only records and embeds it."""
    path = tmp_path_factory.mktemp("stage1") / "model.pt"
    config = Stage1Config(hidden=8)
    save_checkpoint(path, {"model_config": config_dict(config), "state_dict": Stage1Model(config).state_dict()})
    return path
