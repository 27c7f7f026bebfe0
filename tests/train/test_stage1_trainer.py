"""Stage-1 training: streaming data, determinism, checkpoints, resume, dataset checks, the CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
import torch
from click.testing import CliRunner

from dtnt_pipeline.cli import main
from dtnt_pipeline.dataset.pairs import Stage1Stream, check_dataset, make_loader, open_dataset
from dtnt_pipeline.dataset.time_base import data_time_base
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.model.inference import load_stage1, read_checkpoint
from dtnt_pipeline.model.stage1_net import Stage1Config, Stage1Model
from dtnt_pipeline.train.checkpoint import checkpoint_path, save_checkpoint
from dtnt_pipeline.train.configs import Stage1TrainConfig
from dtnt_pipeline.train.metrics_log import read_metrics
from dtnt_pipeline.train.stage1_trainer import train_stage1
from dtnt_pipeline.workdir import WorkDir
from tests.support import av1_work_dir

TINY = Stage1Config(hidden=16)
FAST = Stage1TrainConfig(epochs=2, batch_size=8, lr=3e-3, lr_step=1, seed=3, device="cpu", shuffle_buffer=8)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def small_work(tmp_path_factory: pytest.TempPathFactory, av1_source: Path) -> Path:
    """16 samples (generated or real) in two shards."""
    return av1_work_dir(tmp_path_factory.getbasetemp(), av1_source, "av1_16", limit=16)


@pytest.fixture(scope="module")
def all_work(tmp_path_factory: pytest.TempPathFactory, av1_source: Path) -> Path:
    """All the samples (16 generated or 43 real) in shards of 8."""
    return av1_work_dir(tmp_path_factory.getbasetemp(), av1_source, "av1_all")


@pytest.fixture(scope="module")
def all_count(av1_source: Path) -> int:
    """How many samples all_work holds: one per raw CSV (the reference, counted from the files)."""
    return len(list(av1_source.rglob("*.csv")))


def _losses(run_dir: Path) -> list[dict[str, Any]]:
    timing = {"samples_per_s"}
    return [{k: v for k, v in r["train"].items() if k not in timing} for r in read_metrics(run_dir)]


def test_stream_visits_every_sample_once_and_reshuffles(all_work: Path, all_count: int) -> None:
    info = open_dataset(all_work)
    assert len(info.pairs) == -(-all_count // 8) and info.future_steps == 30
    stream = Stage1Stream(info.pairs, 8, 30, TINY.layout, seed=1, buffer_rows=16)

    def epoch_ids(epoch: int, workers: int = 0) -> list[str]:
        stream.set_epoch(epoch)
        return [s for batch in make_loader(stream, workers) for s in batch.sample_ids]

    first, again, second = epoch_ids(0), epoch_ids(0), epoch_ids(1)
    assert len(first) == all_count == len(set(first))
    assert first == again and first != second and sorted(first) == sorted(second)
    assert sorted(epoch_ids(0, workers=2)) == sorted(first)


def test_fixed_seed_gives_identical_loss_curves(small_work: Path, tmp_path: Path) -> None:
    train_stage1(small_work, tmp_path / "a", FAST, TINY)
    train_stage1(small_work, tmp_path / "b", FAST, TINY)
    a, b = _losses(tmp_path / "a"), _losses(tmp_path / "b")
    assert len(a) == 2 and a == b
    assert a[1]["loss"] < a[0]["loss"]


def test_resume_equals_uninterrupted(small_work: Path, tmp_path: Path) -> None:
    train_stage1(small_work, tmp_path / "full", FAST, TINY)
    one = Stage1TrainConfig(**{**FAST.__dict__, "epochs": 1})
    train_stage1(small_work, tmp_path / "cut", one, TINY)
    result = train_stage1(small_work, tmp_path / "cut", FAST, TINY, resume=True)
    assert result.epochs_run == 1
    assert _losses(tmp_path / "cut") == _losses(tmp_path / "full")
    full = read_checkpoint(tmp_path / "full" / "model.pt")["state_dict"]
    cut = read_checkpoint(tmp_path / "cut" / "model.pt")["state_dict"]
    assert all(torch.equal(full[k], cut[k]) for k in full)
    with pytest.raises(StageError, match="training settings differ"):
        train_stage1(
            small_work, tmp_path / "cut", Stage1TrainConfig(**{**FAST.__dict__, "lr": 1e-2}), TINY, resume=True
        )
    with pytest.raises(StageError, match="already holds a training run"):
        train_stage1(small_work, tmp_path / "cut", FAST, TINY)


def test_checkpoint_round_trip_gives_the_same_outputs(small_work: Path, tmp_path: Path) -> None:
    train_stage1(small_work, tmp_path / "run", Stage1TrainConfig(**{**FAST.__dict__, "epochs": 1}), TINY)
    meta = read_checkpoint(tmp_path / "run" / "model.pt")
    assert meta["model_config"]["future_steps"] == 30 and meta["schema_versions"] == {
        "vectors": 1,
        "goals": 2,
    }
    assert meta["data_hashes"] == open_dataset(small_work).hashes
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(5)
        model = Stage1Model(TINY).eval()
    save_checkpoint(tmp_path / "saved.pt", {"model_config": TINY.__dict__, "state_dict": model.state_dict()})
    loaded = load_stage1(tmp_path / "saved.pt", "cpu")
    info = open_dataset(small_work)
    batch = next(iter(make_loader(Stage1Stream(info.pairs, 4, 30, TINY.layout, shuffle=False))))
    with torch.no_grad():
        a, b = model(batch), loaded(batch)
    assert torch.equal(a.goal_logits, b.goal_logits) and torch.equal(a.trajectory, b.trajectory)
    assert torch.equal(a.lane_logits, b.lane_logits)
    epoch_one = read_checkpoint(checkpoint_path(tmp_path / "run", 1))
    assert all(torch.equal(v, meta["state_dict"][k]) for k, v in epoch_one["state_dict"].items())


def test_mismatched_schema_version_is_refused(small_work: Path, tmp_path: Path) -> None:
    work = tmp_path / "work"
    shutil.copytree(small_work, work)
    manifest_path = WorkDir(work).goals / "_manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest_path.write_text(json.dumps({**manifest, "schema_version": 99}))
    with pytest.raises(StageError, match="goals schema version 99, this code reads version 2"):
        train_stage1(work, tmp_path / "run", FAST, TINY)
    result = CliRunner().invoke(main, ["train-stage1", "--data", str(work), "--out", str(tmp_path / "cli")])
    assert result.exit_code == 1 and "schema version 99" in result.output
    meta = {"schema_versions": {"vectors": 1, "goals": 0}, "model_config": {"future_steps": 30}}
    with pytest.raises(StageError, match="trained on goals schema version 0"):
        check_dataset(meta, small_work)
    good = {**meta, "schema_versions": {"vectors": 1, "goals": 2}, "data_hashes": {"vectors": "x"},
            "time_base": data_time_base(WorkDir(small_work).vectors)}  # fmt: skip
    assert check_dataset(good, small_work).future_steps == 30
    with pytest.raises(StageError, match="not the dataset the checkpoint was trained on"):
        check_dataset(good, small_work, same_data=True)


def test_cli_train_stage1_one_epoch(all_work: Path, all_count: int, tmp_path: Path) -> None:
    out = tmp_path / "run"
    args = [
        "train-stage1",
        "--data",
        str(all_work),
        "--val-data",
        str(all_work),
        "--out",
        str(out),
        "--epochs",
        "1",
        "--batch-size",
        "16",
        "--hidden",
        "16",
        "--device",
        "cpu",
        "--seed",
        "1",
    ]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert "epoch 1: loss" in result.output and "val goal NLL" in result.output
    assert (out / "model.pt").exists() and (out / "checkpoints" / "epoch-001.pt").exists()
    assert (out / "loss_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (record,) = read_metrics(out)
    assert record["train"]["samples"] == all_count and record["val"]["samples"] == all_count
    assert {"goal_nll", "top1_fde_m", "lane_filter_recall"} <= set(record["val"])
    assert 0.0 <= record["val"]["lane_filter_recall"] <= 1.0
    model = load_stage1(out / "model.pt", "cpu")
    assert model.config.future_steps == 30 and model.config.hidden == 16


class Killed(BaseException):
    """Stands in for kill -9: nothing after it runs (not an Exception, so no handler catches it)."""


def crash_after_rename(monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    """Make the trainers' checkpoint write stop the process right after `name` is renamed into place."""
    from dtnt_pipeline.train import loop

    real = loop.save_checkpoint

    def save_then_die(path: Path, payload: dict[str, Any]) -> None:
        real(path, payload)
        if path.name == name:
            raise Killed(name)

    monkeypatch.setattr(loop, "save_checkpoint", save_then_die)


def test_a_crash_right_after_the_checkpoint_keeps_the_epoch_record(
    small_work: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """kill -9 right after epoch-002.pt is in place, then --resume: epoch 2 is in metrics.jsonl and in the
    loss curves (the CLI draws them from every record), the records equal an uninterrupted run's; and a
    record lost from metrics.jsonl (as the old write order lost it) is rebuilt from its checkpoint."""
    from dtnt_pipeline.viz import figures

    def args(out: str) -> list[str]:
        return ["train-stage1", "--data", str(small_work), "--out", str(tmp_path / out), "--epochs", "3",
                "--batch-size", "8", "--lr", "3e-3", "--lr-step", "1", "--seed", "3", "--hidden", "16",
                "--device", "cpu"]  # fmt: skip

    assert CliRunner().invoke(main, args("full"), catch_exceptions=False).exit_code == 0
    with monkeypatch.context() as patch:
        crash_after_rename(patch, "epoch-002.pt")
        with pytest.raises(Killed):
            CliRunner().invoke(main, args("cut"), catch_exceptions=False)
    assert [r["epoch"] for r in read_metrics(tmp_path / "cut")] == [1, 2]
    drawn: list[list[int]] = []
    real_plot = figures.plot_loss_curves

    def plot(metrics: Path, out: Path) -> None:
        drawn.append([r["epoch"] for r in read_metrics(Path(metrics).parent)])
        real_plot(metrics, out)

    monkeypatch.setattr(figures, "plot_loss_curves", plot)
    result = CliRunner().invoke(main, [*args("cut"), "--resume"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert drawn == [[1, 2, 3]] and (tmp_path / "cut" / "loss_curves.png").exists()
    assert _losses(tmp_path / "cut") == _losses(tmp_path / "full")
    # the old order: epoch 2's checkpoint in place, its record not yet written
    metrics = tmp_path / "cut" / "metrics.jsonl"
    metrics.write_text(metrics.read_text().splitlines()[0] + "\n")
    (tmp_path / "cut" / "checkpoints" / "epoch-003.pt").unlink()
    result = CliRunner().invoke(main, [*args("cut"), "--resume"], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert _losses(tmp_path / "cut") == _losses(tmp_path / "full")


def test_rebuilding_records_skips_a_damaged_older_checkpoint(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Records missing for epochs 1 and 2: epoch 2's comes back from its checkpoint; epoch 1's checkpoint is
    truncated, so its record is left out with a warning naming the file (resume itself needs only the last one)."""
    from dtnt_pipeline.train.loop import METRICS_RECORD, rebuild_records
    from dtnt_pipeline.train.metrics_log import MetricsLog

    run = tmp_path / "run"
    save_checkpoint(checkpoint_path(run, 1), {METRICS_RECORD: {"epoch": 1, "loss": 3.0}})
    save_checkpoint(checkpoint_path(run, 2), {METRICS_RECORD: {"epoch": 2, "loss": 2.0}})
    first = checkpoint_path(run, 1)
    first.write_bytes(first.read_bytes()[:40])
    log = MetricsLog(run)
    with caplog.at_level("WARNING"):
        assert rebuild_records(log, run, 2) == [2]
    assert read_metrics(run) == [{"epoch": 2, "loss": 2.0}]
    assert "epoch-001.pt is damaged" in caplog.text
