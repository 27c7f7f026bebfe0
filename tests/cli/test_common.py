"""cli/common.report: the summary line and its exit status, a stage of 0 readable inputs included."""

from __future__ import annotations

from pathlib import Path

import pytest

from dtnt_pipeline.cli.common import report
from dtnt_pipeline.runner.shards import StageResult


def _result(inputs: int, skipped: int, shards: int = 1) -> StageResult:
    return StageResult(out_dir=Path("w/goals"), num_inputs=inputs, num_rows=inputs - skipped, num_skipped=skipped,
                       num_warnings=0, num_shards=shards, num_shards_reused=0, elapsed_s=0.1)  # fmt: skip


def test_no_readable_input_fails(capsys: pytest.CaptureFixture[str]) -> None:
    """The issue's "0 samples from 0 inputs, 1 skipped" exited 0: the skip rate of 0 inputs was 0."""
    assert _result(0, 1).error_rate == 1.0 and _result(0, 0).error_rate == 0.0 and _result(4, 1).error_rate == 0.25
    for result in (_result(0, 1), _result(0, 0)):
        with pytest.raises(SystemExit) as caught:
            report(result, max_error_rate=1.0)
        assert caught.value.code == 1
        assert "error: w/goals: no input could be read" in capsys.readouterr().err


def test_a_stage_with_inputs_reports_and_passes(capsys: pytest.CaptureFixture[str]) -> None:
    report(_result(20, 1), max_error_rate=0.05)
    assert "19 samples written from 20 inputs, 1 skipped" in capsys.readouterr().out
    report(_result(0, 0, shards=0), max_error_rate=0.05)  # a job with no shard of its own: nothing to read
    with pytest.raises(SystemExit):
        report(_result(20, 2), max_error_rate=0.05)
