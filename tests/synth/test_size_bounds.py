"""synth: --scenarios (the table of dtnt_pipeline.bounds, checked by SynthConfig) and --scenarios x --futures
(synth/run.check_size) are bounded before anything is written."""

from __future__ import annotations

from pathlib import Path

import pytest

from dtnt_pipeline.bounds import MAX_TRUTH_DRAWS, BoundError
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.synth.run import SynthConfig, check_size, run_synth

MAX_SCENARIOS = 2_000_000  # docs/bounds.md
MAX_FUTURES = 100_000  # the table's --futures


def test_limits_are_inclusive() -> None:
    check_size(SynthConfig("waymo", MAX_SCENARIOS, "x", num_futures=MAX_TRUTH_DRAWS // MAX_SCENARIOS))
    check_size(SynthConfig("waymo", MAX_TRUTH_DRAWS // MAX_FUTURES, "x", num_futures=MAX_FUTURES))
    assert MAX_TRUTH_DRAWS == 200_000_000  # docs/bounds.md


def test_scenarios_above_the_table_are_refused_when_configured() -> None:
    with pytest.raises(BoundError, match=f"num_scenarios must be an integer with 1 <= x <= {MAX_SCENARIOS}"):
        SynthConfig("waymo", MAX_SCENARIOS + 1, "x")


@pytest.mark.parametrize(
    ("scenarios", "futures", "said"),
    [(MAX_TRUTH_DRAWS // MAX_FUTURES + 1, MAX_FUTURES, f"{MAX_TRUTH_DRAWS + MAX_FUTURES:,} truth draws"),
     (4000, MAX_TRUTH_DRAWS // 4000 + 1, f"at most {MAX_TRUTH_DRAWS // 4000:,} here")],
)  # fmt: skip
def test_above_a_limit_is_refused(scenarios: int, futures: int, said: str) -> None:
    with pytest.raises(StageError, match=said):
        check_size(SynthConfig("argoverse1", scenarios, "o", num_futures=futures))


@pytest.mark.parametrize(("scenarios", "futures"), [(10**12, 1), (10, 10**12), (4000, 50_001)])
def test_run_synth_refuses_before_anything_is_written(tmp_path: Path, scenarios: int, futures: int) -> None:
    with pytest.raises(StageError, match=r"above the limit|out of range"):
        run_synth(SynthConfig("argoverse1", scenarios, str(tmp_path / "o"), num_futures=futures))
    assert not (tmp_path / "o").exists()
