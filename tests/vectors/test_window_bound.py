"""vectors.window.MAX_WINDOW_M: a fixed --window-m is bounded before any input is read (the bound is the
table's, dtnt_pipeline.bounds: PreprocessConfig refuses it when built, the option's type on the command line)."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from dtnt_pipeline.bounds import BoundError
from dtnt_pipeline.cli import main as cli
from dtnt_pipeline.raw.validate import MAX_SPEED_MPS
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.vectors.window import FORMAT_HORIZON_S, MAX_WINDOW_M, WINDOW_MARGIN_M


def test_the_speed_rule_stays_inside_the_bound() -> None:
    assert MAX_WINDOW_M == 2000.0  # docs/bounds.md
    assert MAX_SPEED_MPS * max(FORMAT_HORIZON_S.values()) + WINDOW_MARGIN_M <= MAX_WINDOW_M


@pytest.mark.parametrize("value", [MAX_WINDOW_M, 50.0, 1.0])
def test_inside(value: float) -> None:
    PreprocessConfig("argoverse2", ("x",), window_half_width_m=value)


@pytest.mark.parametrize("value", [MAX_WINDOW_M * 1.001, 1e6, 0.5, 0.0, -1.0, float("nan"), float("inf")])
def test_outside_is_refused_before_reading(tmp_path: Path, value: float) -> None:
    said = "window_half_width_m must be a finite number with 1 <= x <= 2000"
    with pytest.raises(BoundError, match=said):
        run_preprocess(PreprocessConfig("argoverse2", (str(tmp_path / "missing"),), window_half_width_m=value),
                       tmp_path / "work")  # fmt: skip
    assert not (tmp_path / "work").exists()


def test_the_command_line_refuses_it_and_shows_the_range(tmp_path: Path) -> None:
    args = ["preprocess", "--format", "argoverse2", "--input", str(tmp_path), "--data", str(tmp_path / "w")]
    result = CliRunner().invoke(cli, [*args, "--window-m", "2000.5"])
    assert result.exit_code == 2 and "--window-m" in result.output and "out of range" in result.output
    assert "1.0<=x<=2000.0" in CliRunner().invoke(cli, ["preprocess", "--help"]).output.replace(" ", "").replace(
        "\n", ""
    )
    assert not (tmp_path / "w").exists()
