"""vectors.window.MAX_WINDOW_M: a fixed --window-m is bounded before any input is read."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.raw.validate import MAX_SPEED_MPS
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.vectors.window import FORMAT_HORIZON_S, MAX_WINDOW_M, WINDOW_MARGIN_M, check_window_m


def test_the_speed_rule_stays_inside_the_bound() -> None:
    assert MAX_SPEED_MPS * max(FORMAT_HORIZON_S.values()) + WINDOW_MARGIN_M <= MAX_WINDOW_M


@pytest.mark.parametrize("value", [MAX_WINDOW_M, 50.0, 0.5])
def test_inside(value: float) -> None:
    check_window_m(value)


@pytest.mark.parametrize("value", [MAX_WINDOW_M * 1.001, 1e6, 0.0, -1.0, float("nan"), float("inf")])
def test_outside_is_refused_before_reading(tmp_path: Path, value: float) -> None:
    config = PreprocessConfig("argoverse2", (str(tmp_path / "missing"),), window_half_width_m=value)
    said = f"--window-m {value:g} must be a half-width of more than 0 and at most {MAX_WINDOW_M:g} m"
    with pytest.raises(StageError, match=re.escape(said)):
        run_preprocess(config, tmp_path / "work")
    assert not (tmp_path / "work").exists()
