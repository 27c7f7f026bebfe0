"""Shared fixtures: paths to the real public samples (never copied into the repo)."""

from __future__ import annotations

import os
import shutil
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


GENERATED_AV1 = REPO / "data_samples" / "argoverse1"  # dtnt synth output (16 CSVs + 3 synthetic cities' maps)
GENERATED_FORECASTING = 5  # as many CSVs in forecasting_sample/ as the real one; the other 11 in train_like/


@pytest.fixture(scope="session")
def generated_av1_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """data_samples/argoverse1 laid out as the real Argoverse 1 samples are (forecasting_sample/: 5 CSVs,
    train_like/: the other 11, map_files/), so the stage tests run on a bare clone too."""
    root = tmp_path_factory.mktemp("generated_av1")
    csvs = sorted((GENERATED_AV1 / "data").glob("*.csv"))
    parts = {"forecasting_sample": csvs[:GENERATED_FORECASTING], "train_like": csvs[GENERATED_FORECASTING:]}
    for folder, part in parts.items():
        (root / folder).mkdir()
        for csv in part:
            shutil.copy(csv, root / folder / csv.name)
    shutil.copytree(GENERATED_AV1 / "map_files", root / "map_files")
    return root


@pytest.fixture(scope="session", params=["generated", "real"])
def av1_source(request: pytest.FixtureRequest) -> Path:
    """An Argoverse 1 samples folder (forecasting_sample/, train_like/, map_files/): the generated one (always
    there) and the real one (skipped on a bare clone, required in CI); tests over both run on each in turn."""
    return Path(request.getfixturevalue(f"{request.param}_av1_dir" if request.param == "generated" else "av1_dir"))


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
