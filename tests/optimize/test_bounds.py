"""optimize/bounds.py: each per-sample setting is accepted at its limit and refused above it, by name."""

from __future__ import annotations

import dataclasses
import re

import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.ablation import MAX_NMS_THRESHOLDS, AblationConfig, check_ablation_bounds
from dtnt_pipeline.optimize.bounds import MAX_EVALS, MAX_K, MAX_SUBDIVIDE, MAX_TIME_MS, check_optimizer_bounds
from dtnt_pipeline.optimize.settings import DEFAULT_SETTINGS

CASES = [("time_ms", MAX_TIME_MS, "--time-ms"), ("max_evals", MAX_EVALS, "--max-evals"), ("k", MAX_K, "--k"),
         ("subdivide", MAX_SUBDIVIDE, "subdivide")]  # fmt: skip


def test_the_defaults_pass() -> None:
    check_optimizer_bounds(DEFAULT_SETTINGS)
    check_ablation_bounds(AblationConfig())


@pytest.mark.parametrize(("name", "limit", "option"), CASES)
def test_each_setting_at_and_above_its_limit(name: str, limit: float, option: str) -> None:
    check_optimizer_bounds(dataclasses.replace(DEFAULT_SETTINGS, **{name: limit}))
    above = limit * 10 if isinstance(limit, float) else limit + 1
    said = f"{option} {int(above):,} is above the limit of {int(limit):,} "
    with pytest.raises(StageError, match=re.escape(said)) as info:
        check_optimizer_bounds(dataclasses.replace(DEFAULT_SETTINGS, **{name: above}), "dtnt x")
    assert str(info.value).startswith(said) and "for dtnt x" in str(info.value)


def test_the_ablation_sweep_is_bounded() -> None:
    check_ablation_bounds(AblationConfig(nms_thresholds_m=tuple(float(t) for t in range(MAX_NMS_THRESHOLDS))))
    with pytest.raises(StageError, match=f"{MAX_NMS_THRESHOLDS + 1} thresholds, above the limit"):
        check_ablation_bounds(AblationConfig(nms_thresholds_m=tuple(float(t) for t in range(MAX_NMS_THRESHOLDS + 1))))
    with pytest.raises(StageError, match="--time-ms"):
        check_ablation_bounds(AblationConfig(optimizer=dataclasses.replace(DEFAULT_SETTINGS, time_ms=1e9)))
