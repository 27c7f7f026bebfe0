"""Where the real-sample tests look for the samples, and what they do when there are none (skip or fail)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import HOW_TO_GET, find_real_samples, missing_real_samples


def test_environment_variable_wins_over_the_shared_folder(tmp_path: Path) -> None:
    repo = tmp_path / "clone" / "dtnt"
    repo.mkdir(parents=True)
    (tmp_path / "clone" / "shared" / "real_samples").mkdir(parents=True)
    given = tmp_path / "elsewhere"
    given.mkdir()
    assert find_real_samples({}, repo) == tmp_path / "clone" / "shared" / "real_samples"
    assert find_real_samples({"DTNT_REAL_SAMPLES": str(given)}, repo) == given
    # a path that does not exist is not silently replaced by the shared folder
    assert find_real_samples({"DTNT_REAL_SAMPLES": str(tmp_path / "nope")}, repo) is None


def test_a_fresh_clone_with_nothing_beside_it_finds_none(tmp_path: Path) -> None:
    repo = tmp_path / "dtnt"
    repo.mkdir()
    assert find_real_samples({}, repo) is None


def test_missing_samples_skip_with_the_how_to_reason() -> None:
    with pytest.raises(pytest.skip.Exception) as info:
        missing_real_samples({})
    assert str(info.value) == HOW_TO_GET
    for source in ("DTNT_REAL_SAMPLES", "forecasting_sample", "av2-api", "waymo-open-dataset"):
        assert source in HOW_TO_GET
    with pytest.raises(pytest.skip.Exception):
        missing_real_samples({"DTNT_REQUIRE_REAL_SAMPLES": "0"})


def test_required_samples_turn_the_skip_into_a_failure() -> None:
    with pytest.raises(pytest.fail.Exception) as info:
        missing_real_samples({"DTNT_REQUIRE_REAL_SAMPLES": "1"})
    assert "DTNT_REQUIRE_REAL_SAMPLES=1" in str(info.value)


def test_ci_entry_point_requires_the_samples() -> None:
    ci = (Path(__file__).resolve().parents[1] / ".ci" / "run").read_text()
    assert "DTNT_REQUIRE_REAL_SAMPLES=1 make test" in ci
