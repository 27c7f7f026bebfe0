"""synth/run.check_size: --scenarios and --scenarios x --futures are bounded before anything is written."""

from __future__ import annotations

from pathlib import Path

import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.synth.run import MAX_SCENARIOS, MAX_TRUTH_DRAWS, SynthConfig, check_size, run_synth


def test_limits_are_inclusive() -> None:
    check_size(SynthConfig("waymo", MAX_SCENARIOS, "x", num_futures=MAX_TRUTH_DRAWS // MAX_SCENARIOS))
    check_size(SynthConfig("waymo", 1, "x", num_futures=MAX_TRUTH_DRAWS))


@pytest.mark.parametrize(
    ("scenarios", "futures", "said"),
    [(MAX_SCENARIOS + 1, 1, f"above the limit of {MAX_SCENARIOS:,} per run"),
     (1, MAX_TRUTH_DRAWS + 1, f"{MAX_TRUTH_DRAWS + 1:,} truth draws"),
     (1000, MAX_TRUTH_DRAWS // 1000 + 1, f"at most {MAX_TRUTH_DRAWS // 1000:,} here")],
)  # fmt: skip
def test_above_a_limit_is_refused(scenarios: int, futures: int, said: str) -> None:
    with pytest.raises(StageError, match=said):
        check_size(SynthConfig("argoverse1", scenarios, "o", num_futures=futures))


@pytest.mark.parametrize(("scenarios", "futures"), [(10**12, 1), (10, 10**12)])
def test_run_synth_refuses_before_anything_is_written(tmp_path: Path, scenarios: int, futures: int) -> None:
    with pytest.raises(StageError, match="above the limit"):
        run_synth(SynthConfig("argoverse1", scenarios, str(tmp_path / "o"), num_futures=futures))
    assert not (tmp_path / "o").exists()
