"""Shared fixtures: paths to the real public samples (never copied into the repo)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_SAMPLES_ENV = "DTNT_REAL_SAMPLES"  # a path to the real public samples
REQUIRE_ENV = "DTNT_REQUIRE_REAL_SAMPLES"  # "1": a missing samples folder fails the tests instead of skipping them
HOW_TO_GET = (
    "real public samples not found: set DTNT_REAL_SAMPLES=/path/to/real_samples or put them in "
    "../shared/real_samples (argoverse1/: argoverse-api's forecasting_sample + map_files; argoverse2/: the "
    "av2-api test scenario tests/unit/test_data/forecasting_scenarios/; waymo/motion_data_one_scenario.tfrecord: "
    "waymo-open-dataset's src/waymo_open_dataset/utils/testdata/; see the README, 'Install, demo, test')"
)


def find_real_samples(environ: dict[str, str], repo: Path) -> Path | None:
    """The real samples folder: $DTNT_REAL_SAMPLES when set (even if missing: None then), else the first
    `shared/real_samples` beside the repository or one of its parents; None when there is none."""
    given = environ.get(REAL_SAMPLES_ENV)
    if given:
        return Path(given) if Path(given).is_dir() else None
    for base in [repo, *repo.parents]:
        candidate = base / "shared" / "real_samples"
        if candidate.is_dir():
            return candidate
    return None


REAL_SAMPLES = find_real_samples(dict(os.environ), REPO)


def missing_real_samples(environ: dict[str, str]) -> None:
    """Skip the calling test with the one reason (how to get the samples); fail it under DTNT_REQUIRE_REAL_SAMPLES=1."""
    if environ.get(REQUIRE_ENV, "") not in ("", "0"):
        pytest.fail(f"{REQUIRE_ENV}=1 but {HOW_TO_GET}")
    pytest.skip(HOW_TO_GET)


@pytest.fixture(scope="session")
def real_samples() -> Path:
    """Root of the real public samples ($DTNT_REAL_SAMPLES or ../shared/real_samples); the tests that need it
    are skipped with the reason above when neither exists, and fail under DTNT_REQUIRE_REAL_SAMPLES=1."""
    if REAL_SAMPLES is None:
        missing_real_samples(dict(os.environ))
    assert REAL_SAMPLES is not None
    return REAL_SAMPLES


@pytest.fixture(scope="session")
def av1_dir(real_samples: Path) -> Path:
    """Argoverse 1 samples (forecasting_sample/, train_like/, map_files/)."""
    return real_samples / "argoverse1"


@pytest.fixture(scope="session")
def av2_dir(real_samples: Path) -> Path:
    """Argoverse 2 sample scenario directory."""
    return real_samples / "argoverse2"


@pytest.fixture(scope="session")
def waymo_file(real_samples: Path) -> Path:
    """The Waymo one-scenario TFRecord."""
    return real_samples / "waymo" / "motion_data_one_scenario.tfrecord"


@pytest.fixture
def one_torch_thread() -> Iterator[None]:
    """One intra-op torch thread for the test (the CI machine has 2 shared cores; torchrun processes and worker
    processes use one each too); the previous setting is restored afterwards. Modules opt in with
    `pytestmark = pytest.mark.usefixtures("one_torch_thread")`."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
