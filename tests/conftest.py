"""Shared fixtures: paths to the real public samples (never copied into the repo)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _find_real_samples() -> Path | None:
    for base in [REPO, *REPO.parents]:
        candidate = base / "shared" / "real_samples"
        if candidate.is_dir():
            return candidate
    return None


REAL_SAMPLES = _find_real_samples()


@pytest.fixture(scope="session")
def real_samples() -> Path:
    """Root of ../shared/real_samples (tests that need it fail loudly when it is missing)."""
    if REAL_SAMPLES is None:
        pytest.fail("../shared/real_samples not found beside the repository")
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
