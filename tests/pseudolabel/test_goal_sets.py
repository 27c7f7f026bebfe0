"""dtnt pseudo-label on Argoverse 1 samples (generated, real): heatmaps, goal sets, determinism across workers."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.goals.run import GoalConfig, run_sample_goals
from dtnt_pipeline.io.arrow import row_array
from dtnt_pipeline.optimize.objective import prepare
from dtnt_pipeline.runner.manifest import read_manifest
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import HEATMAPS, PSEUDO_LABELS, WorkDir
from tests.support import invoke, same_table, stage_rows

SAMPLES = 11  # train_like/ CSVs used: the generated folder holds 11 (the real one 38); 3 shards of at most 4


@pytest.fixture(scope="module")
def trained(av1_source: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(work dir with vectors + goals of 11 samples (generated or real) in 3 shards, a 1-epoch stage-1 checkpoint)."""
    base = tmp_path_factory.mktemp("pl")
    csvs = tuple(str(p) for p in sorted((av1_source / "train_like").glob("*.csv"))[:SAMPLES])
    run_preprocess(
        PreprocessConfig("argoverse1", csvs, str(av1_source / "map_files"), shard_size=4),
        base / "work",
        RunOptions(progress=False),
    )
    run_sample_goals(GoalConfig(), base / "work", RunOptions(progress=False))
    code, out = invoke(["train-stage1", "--data", str(base / "work"), "--out", str(base / "run"), "--epochs", "1",
                        "--hidden", "16", "--batch-size", "4", "--device", "cpu"])  # fmt: skip
    assert code == 0, out
    return base / "work", base / "run" / "model.pt"


def _pseudo_label(work: Path, checkpoint: Path, *extra: str) -> None:
    code, out = invoke(["pseudo-label", "--data", str(work), "--checkpoint", str(checkpoint), "--max-evals", "400",
                        "--device", "cpu", *extra])  # fmt: skip
    assert code == 0, out
    assert f"{SAMPLES} heatmaps written" in out and f"{SAMPLES} pseudo-labels written" in out


def test_heatmaps_are_thresholded_candidates(trained: tuple[Path, Path]) -> None:
    work, checkpoint = trained
    _pseudo_label(work, checkpoint)
    heat = stage_rows(WorkDir(work).heatmaps)
    goals = stage_rows(WorkDir(work).goals)
    assert heat.column("sample_id").to_pylist() == goals.column("sample_id").to_pylist()
    for i in range(heat.num_rows):
        probs = row_array(heat.column("probs"), i)
        points = row_array(heat.column("goals"), i)
        candidates = row_array(goals.column("goals"), i)
        assert probs.min() >= 1e-5 and probs.sum() <= 1.0 + 1e-4 and len(points) == len(probs)
        as_set = {tuple(p) for p in np.round(candidates, 3)}
        assert all(tuple(p) in as_set for p in np.round(points, 3))
        assert heat.column("num_candidates")[i].as_py() == len(candidates)
    manifest = read_manifest(WorkDir(work).pseudo_labels)
    assert manifest is not None and manifest["complete"] and manifest["counts"]["rows"] == SAMPLES


def test_pseudo_labels_have_k_goals_and_true_expected_errors(trained: tuple[Path, Path]) -> None:
    work, checkpoint = trained
    _pseudo_label(work, checkpoint)
    labels = stage_rows(WorkDir(work).pseudo_labels)
    heat = stage_rows(WorkDir(work).heatmaps)
    for i in range(labels.num_rows):
        goal_set = row_array(labels.column("goals"), i).astype(np.float64)
        assert goal_set.shape == (6, 2)
        probs = row_array(heat.column("probs"), i).astype(np.float64)
        heatmap = prepare(row_array(heat.column("goals"), i).astype(np.float64), probs, min_prob=1e-3,
                          subdivide=3, cell_size_m=1.0)  # fmt: skip
        miss, fde = heatmap.report_many(goal_set[None], 2.0)
        stored = min(1.0, probs.sum())  # what the heatmaps stage did not store counts as missed too
        assert labels.column("expected_miss_rate")[i].as_py() == pytest.approx(1 - stored + stored * miss[0], abs=1e-6)
        assert labels.column("expected_fde_m")[i].as_py() == pytest.approx(float(fde[0]), abs=1e-4)
        assert labels.column("kept_mass")[i].as_py() == pytest.approx(stored * heatmap.kept_mass, abs=1e-6)
        assert labels.column("evaluations")[i].as_py() > 0


def test_workers_do_not_change_pseudo_labels(trained: tuple[Path, Path], tmp_path: Path) -> None:
    work, checkpoint = trained
    copy = tmp_path / "copy"
    shutil.copytree(work, copy, ignore=shutil.ignore_patterns(HEATMAPS.name, PSEUDO_LABELS.name))
    _pseudo_label(work, checkpoint, "--workers", "1")
    _pseudo_label(copy, checkpoint, "--workers", "2")
    for stage in (HEATMAPS.name, PSEUDO_LABELS.name):
        a, b = stage_rows(work / stage), stage_rows(copy / stage)
        if stage == PSEUDO_LABELS.name:  # wall-clock time differs, everything else must not
            a, b = a.drop_columns(["time_ms"]), b.drop_columns(["time_ms"])
        assert same_table(a, b), stage
    files = sorted(p.name for p in (WorkDir(copy).pseudo_labels).glob("part-*.parquet"))
    assert files == ["part-00000.parquet", "part-00001.parquet", "part-00002.parquet"]
    assert pq.ParquetFile(WorkDir(copy).pseudo_labels / files[0]).metadata.num_rows == 4


def test_mismatched_checkpoint_is_refused(trained: tuple[Path, Path], tmp_path: Path) -> None:
    work, _ = trained
    bogus = tmp_path / "model.pt"
    bogus.write_bytes(b"not a checkpoint")
    code, out = invoke(["pseudo-label", "--data", str(work), "--checkpoint", str(bogus), "--device", "cpu"])
    assert code == 1 and "error: cannot use --checkpoint" in out


def test_mr_against_budget_curve(trained: tuple[Path, Path], tmp_path: Path) -> None:
    from dtnt_pipeline.viz.report import BUDGETS_MS, mr_against_budget

    work, checkpoint = trained
    _pseudo_label(work, checkpoint)
    curves = mr_against_budget(work, budgets_ms=BUDGETS_MS[:2], max_samples=6)
    assert set(curves) == {"optimiser (default)", "hill-climb", "NMS"}
    assert len(curves["optimiser (default)"]) == 2 and len(curves["NMS"]) == 1
    assert all(0.0 <= v <= 1.0 for values in curves.values() for v in values)
    # the NMS value by hand: greedy picks (strictly closer than 2 m suppressed), then the most probable left
    from dtnt_pipeline.evaluation.evaluate import load_ground_truth
    from dtnt_pipeline.runner.stage_reader import read_table

    rows = read_table(WorkDir(work).heatmaps).slice(0, 6).to_pylist()
    gt = load_ground_truth(WorkDir(work).vectors)
    misses = []
    for row in rows:
        goals, probs = np.asarray(row["goals"], dtype=np.float64), np.asarray(row["probs"], dtype=np.float64)
        b = list(gt.sample_ids).index(row["sample_id"])
        valid = np.flatnonzero(gt.valid[b])
        if not len(valid) or not len(goals):
            continue
        alive, picked = sorted(range(len(goals)), key=lambda i: (-probs[i], i)), []
        while alive and len(picked) < 6:
            j = alive.pop(0)
            picked.append(j)
            alive = [i for i in alive if np.hypot(*(goals[i] - goals[j])) >= 2.0]
        rest = sorted((i for i in range(len(goals)) if i not in picked), key=lambda i: (-probs[i], i))
        picked += rest[: 6 - len(picked)]
        misses.append(np.hypot(*(goals[picked] - gt.future_m[b, valid[-1]]).T).min() > 2.0)
    assert misses and curves["NMS"] == [pytest.approx(np.mean(misses))]


def test_the_python_api_runs_what_the_command_runs(trained: tuple[Path, Path], tmp_path: Path) -> None:
    """`api.run_pseudo_label` (issue 26: the orchestration out of the CLI) writes the command's two stages, row for
    row and with the same configs; the heatmaps' manifest records the checkpoint's hash, taken from the
    file (the caller does not supply it), and the optimiser starts only after the heatmap half reported."""
    from dtnt_pipeline.api import Budget, Objective, RunOptions, run_pseudo_label
    from dtnt_pipeline.hashing import file_sha256

    work, checkpoint = trained
    copy = tmp_path / "copy"
    shutil.copytree(work, copy, ignore=shutil.ignore_patterns(HEATMAPS.name, PSEUDO_LABELS.name))
    _pseudo_label(work, checkpoint)
    seen: list[tuple[int, bool]] = []
    result = run_pseudo_label(
        copy, checkpoint, Objective(), Budget(time_ms=None, max_evals=400), device="cpu",
        options=RunOptions(progress=False),
        on_heatmaps=lambda heat: seen.append((heat.num_rows, WorkDir(copy).pseudo_labels.exists())),
    )  # fmt: skip
    assert seen == [(SAMPLES, False)]
    assert (result.heatmaps.num_rows, result.pseudo_labels.num_rows) == (SAMPLES, SAMPLES)
    assert result.pseudo_labels.out_dir == WorkDir(copy).pseudo_labels
    for stage in (HEATMAPS.name, PSEUDO_LABELS.name):
        a, b = stage_rows(work / stage), stage_rows(copy / stage)
        if stage == PSEUDO_LABELS.name:
            a, b = a.drop_columns(["time_ms"]), b.drop_columns(["time_ms"])
        assert same_table(a, b), stage
        made, ours = read_manifest(work / stage), read_manifest(copy / stage)
        assert made is not None and ours is not None
        where = {"data_dir", "heatmaps_dir"}  # the two work directories' paths differ, nothing else may
        assert {k: v for k, v in made["config"].items() if k not in where} == {
            k: v for k, v in ours["config"].items() if k not in where
        }, stage
        assert {k for k in made["config"] if made["config"][k] != ours["config"][k]} == where & set(made["config"])
    heat_manifest = read_manifest(WorkDir(copy).heatmaps)
    assert heat_manifest is not None and heat_manifest["config"]["checkpoint_sha256"] == file_sha256(checkpoint)


def test_the_heatmap_half_never_fails_fast_and_runs_on_its_own_executor(trained: tuple[Path, Path]) -> None:
    """On the CPU the heatmap half keeps the caller's executor and gives each worker its share of the cores; it
    never takes --fail-fast (a skipped heatmap sample is recorded; the error rate is checked after it)."""
    from dtnt_pipeline.pseudolabel.run import heatmap_run
    from dtnt_pipeline.runner.executor import LocalExecutor
    from dtnt_pipeline.runtime.device import threads_per_worker

    work, checkpoint = trained
    pool = LocalExecutor(3)
    config, options = heatmap_run(work, checkpoint, 8, "cpu", RunOptions(executor=pool, fail_fast=True, workers=3))
    assert options.executor is pool and not options.fail_fast and options.workers == 3
    assert config.threads_per_worker == threads_per_worker(3) and config.device == "cpu"
    assert Path(config.checkpoint).is_absolute() and Path(config.data_dir) == work.absolute()
    assert config.batch_size == 8 and config.checkpoint_sha256 is None  # resolved by run_heatmaps, from the file


def test_too_many_skipped_heatmaps_stop_before_the_optimiser(
    trained: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """More skipped heatmap samples than max_error_rate: StageError naming the share and the error log, and the
    optimiser half does not run; no readable input at all is its own refusal."""
    from dtnt_pipeline.errors import StageError
    from dtnt_pipeline.pseudolabel import run as pl_run
    from dtnt_pipeline.runner.shards import StageResult

    work, checkpoint = trained
    out = WorkDir(tmp_path).heatmaps
    skipped = StageResult(out, num_inputs=10, num_rows=9, num_skipped=1, num_warnings=0, num_shards=1,
                          num_shards_reused=0, elapsed_s=0.0)  # fmt: skip
    monkeypatch.setattr(pl_run, "run_heatmaps", lambda config, options: skipped)
    monkeypatch.setattr(pl_run, "run_pseudo_labels", lambda *a, **k: pytest.fail("the optimiser half ran"))
    with pytest.raises(StageError, match=r"10\.0% of inputs were skipped, above --max-error-rate 5\.0%.*_errors"):
        pl_run.run_pseudo_label(work, checkpoint, device="cpu", options=RunOptions(max_error_rate=0.05))
    pl_run.check_error_rate(skipped, 0.1)  # at the limit: allowed
    nothing = StageResult(out, num_inputs=0, num_rows=0, num_skipped=2, num_warnings=0, num_shards=1,
                          num_shards_reused=0, elapsed_s=0.0)  # fmt: skip
    with pytest.raises(StageError, match="no input could be read"):
        pl_run.check_error_rate(nothing, 1.0)
