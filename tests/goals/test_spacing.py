"""The 3 x 3 sub-goal split follows the goals' lattice spacing (issue 13, item 4), on real Argoverse 1 samples.

Goals are sampled at --spacing-m 2; every place that splits heatmap cells (the offline optimiser of
`dtnt pseudo-label`, the set-predictor targets, the `optimize` selector of `dtnt predict` / `dtnt ablation`)
must put the nine sub-goals of a cell at offsets {-2/3, 0, 2/3} m, so their 2/3 m sub-cells tile it.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import dtnt_pipeline.optimize.objective as objective_module
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.ablation import AblationConfig, run_ablation
from dtnt_pipeline.goals.run import GoalConfig, run_sample_goals
from dtnt_pipeline.goals.spacing import lattice_spacing_m
from dtnt_pipeline.hashing import config_dict
from dtnt_pipeline.model.setpred_net import SetPredictorConfig
from dtnt_pipeline.model.stage1_net import Stage1Config
from dtnt_pipeline.optimize.objective import PreparedHeatmap, prepare
from dtnt_pipeline.optimize.settings import DEFAULT_OBJECTIVE, Budget
from dtnt_pipeline.predict.run import PredictConfig, predict
from dtnt_pipeline.predict.selectors import Selector
from dtnt_pipeline.pseudolabel.goal_sets import PseudoLabelConfig, run_pseudo_labels, warm_up
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.train.configs import SetpredTrainConfig, Stage1TrainConfig
from dtnt_pipeline.train.setpred_trainer import train_setpred
from dtnt_pipeline.train.stage1_trainer import train_stage1
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import HEATMAPS, WorkDir
from tests.support import stage1_heatmaps

SPACING_M = 2.0
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def work(av1_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 5 forecasting_sample sequences: vectors, goals at 2 m, a 1-epoch tiny stage 1 and its heatmaps."""
    out = tmp_path_factory.mktemp("spacing2") / "work"
    inputs = (str(av1_dir / "forecasting_sample"),)
    run_preprocess(PreprocessConfig("argoverse1", inputs, str(av1_dir / "map_files")), out, RunOptions(progress=False))
    run_sample_goals(GoalConfig(spacing_m=SPACING_M), out, RunOptions(progress=False))
    stage1 = Stage1TrainConfig(epochs=1, batch_size=8, device="cpu")
    train_stage1(out, out / "stage1", stage1, Stage1Config(hidden=8))
    stage1_heatmaps(out, out / "stage1" / "model.pt")
    return out


Call = tuple[np.ndarray, np.ndarray]


@pytest.fixture
def splits(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[Call]]:
    """Every (cell centres, sub-goal points) of the heatmap preparations (`objective.prepare`, behind
    `objective.prepare_for`) by the optimiser and the setpred targets."""
    calls: list[Call] = []
    warm_up("default")  # the once-per-process numba warm-up runs on its own 1 m grid, before the spy

    def spy(goals: np.ndarray, probs: np.ndarray, **kwargs: Any) -> PreparedHeatmap:
        prepared = prepare(goals, probs, **kwargs)
        calls.append((np.asarray(goals, dtype=np.float64), prepared.points))
        return prepared

    monkeypatch.setattr(objective_module, "prepare", spy)  # behind objective.prepare_for, which every caller uses
    yield calls


def _assert_tiles(calls: list[Call], spacing_m: float) -> None:
    """Each cell's sub-goals (grouped by nearest cell centre, brute force) sit at {-1, 0, 1} * spacing / 3."""
    assert calls
    step = spacing_m / 3
    expected = np.array([(i * step, j * step) for i in (-1, 0, 1) for j in (-1, 0, 1)])
    for centres, points in calls:
        nearest = np.argmin(((points[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
        for cell in np.unique(nearest):
            offsets = points[nearest == cell] - centres[cell]
            got = offsets[np.lexsort((offsets[:, 1], offsets[:, 0]))]
            np.testing.assert_allclose(got, expected, atol=1e-5)


def test_pseudo_label_splits_2m_cells(work: Path, splits: list[Call]) -> None:
    config = PseudoLabelConfig(heatmaps_dir=str(WorkDir(work).heatmaps), budget=Budget(time_ms=None, max_evals=30))
    run_pseudo_labels(config, work, RunOptions(overwrite=True, progress=False))
    _assert_tiles(splits, SPACING_M)
    manifest = json.loads((WorkDir(work).pseudo_labels / "_manifest.json").read_text())
    assert manifest["config"]["objective"]["cell_size_m"] == SPACING_M


def test_setpred_targets_split_2m_cells(work: Path, splits: list[Call], tmp_path: Path) -> None:
    config = SetpredTrainConfig(epochs=1, batch_size=8, device="cpu", num_perturbations=3)
    model_config = SetPredictorConfig(heads=2, k=6, hidden=8, max_goals=64)
    train_setpred(work, work / "stage1" / "model.pt", tmp_path / "run", config, model_config, progress=False)
    _assert_tiles(splits, SPACING_M)
    # the caller's config is left as it was: train_setpred sets the heatmaps' spacing on its own copy
    assert config_dict(config)["objective"]["cell_size_m"] == DEFAULT_OBJECTIVE.cell_size_m != SPACING_M


def _heatmap_cutoffs(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """The min_prob of every heatmap filter `dtnt predict` / `dtnt ablation` build (Predictor.__init__)."""
    from dtnt_pipeline.predict.run import Predictor

    seen: list[float] = []
    real = Predictor.__init__

    def spy(self: Predictor, *args: Any, **kwargs: Any) -> None:
        real(self, *args, **kwargs)
        seen.append(self.min_prob)

    monkeypatch.setattr(Predictor, "__init__", spy)
    return seen


def test_optimize_selector_splits_2m_cells(
    work: Path, splits: list[Call], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The sub-goals tile 2 m cells, and the heatmap's 1e-5 cut-off (per 1 m^2) is 4e-5 for them."""
    from dtnt_pipeline.predict import run as predict_run

    predict_run._worker_predictor.cache_clear()
    cutoffs = _heatmap_cutoffs(monkeypatch)
    selector = Selector("optimize", budget=Budget(time_ms=None, max_evals=30))
    predict(work, work / "stage1" / "model.pt", tmp_path / "p.parquet", PredictConfig(selector, device="cpu"))
    _assert_tiles(splits, SPACING_M)
    assert cutoffs and all(c == pytest.approx(1e-5 * SPACING_M**2) for c in cutoffs)
    predict_run._worker_predictor.cache_clear()


def test_ablation_optimiser_splits_2m_cells(
    work: Path, splits: list[Call], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cutoffs = _heatmap_cutoffs(monkeypatch)
    config = AblationConfig(nms_thresholds_m=(2.0,), budget=Budget(time_ms=None, max_evals=30), device="cpu")
    run_ablation(work, work / "stage1" / "model.pt", tmp_path / "abl", config)
    _assert_tiles(splits, SPACING_M)
    assert cutoffs == [pytest.approx(1e-5 * SPACING_M**2)]


def test_the_spacing_is_read_from_either_manifest_or_refused(work: Path, tmp_path: Path) -> None:
    """The goals manifest and the heatmaps manifest (written with the heatmaps) both give 2 m; without a goals
    stage, or with a manifest that records no valid spacing, the refusal names the manifest and the fix."""
    assert lattice_spacing_m(work) == SPACING_M
    assert lattice_spacing_m(work, HEATMAPS) == SPACING_M
    with pytest.raises(StageError, match=r"vectors has no _manifest.json: run `dtnt preprocess` first"):
        lattice_spacing_m(tmp_path)  # neither stage: the first command to run is named
    WorkDir(tmp_path).vectors.symlink_to(WorkDir(work).vectors)
    with pytest.raises(StageError, match=r"goals has no _manifest.json: run `dtnt sample-goals` first"):
        lattice_spacing_m(tmp_path)  # no goals stage: no fallback to 1 m
    WorkDir(tmp_path).goals.mkdir()
    with pytest.raises(StageError, match="manifest"):
        lattice_spacing_m(tmp_path)
    manifest = json.loads((WorkDir(work).goals / "_manifest.json").read_text())
    manifest["config"]["spacing_m"] = -1
    (WorkDir(tmp_path).goals / "_manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(StageError, match=r"goals/_manifest.json records no valid lattice spacing \(spacing_m: -1\)"):
        lattice_spacing_m(tmp_path)
