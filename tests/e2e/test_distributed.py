"""Data-parallel training: torchrun with 2 gloo processes takes the same steps as one process on the same
global batch (on generated and real Argoverse 1 samples); the rank helpers share rows exactly once; resume and
errors reach every rank instead of hanging (control flow: on the generated samples only, so a bare clone runs them
and CI does not run each torchrun twice)."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pyarrow as pa
import pytest
import torch

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.hashing import config_dict
from dtnt_pipeline.model.setpred_net import GoalSetPredictor, SetPredictorConfig
from dtnt_pipeline.model.stage1_net import Stage1Config, Stage1Model
from dtnt_pipeline.runtime.distributed import DistContext, from_environment, rank_slices
from dtnt_pipeline.train.checkpoint import save_checkpoint
from dtnt_pipeline.train.configs import SetpredTrainConfig, Stage1TrainConfig
from dtnt_pipeline.train.metrics_log import read_metrics
from dtnt_pipeline.train.setpred_trainer import train_setpred
from dtnt_pipeline.train.stage1_trainer import train_stage1
from dtnt_pipeline.workdir import WorkDir
from tests.support import av1_work_dir, poison_first_shard, synthetic_work, write_pseudo_labels

STAGE1_ARGS = ["--epochs", "2", "--batch-size", "8", "--lr", "3e-3", "--lr-step", "1", "--hidden", "16",
               "--device", "cpu", "--seed", "3"]  # fmt: skip
STAGE1_CONFIG = Stage1TrainConfig(epochs=2, batch_size=8, lr=3e-3, lr_step=1, seed=3, device="cpu")
SETPRED_ARGS = ["--epochs", "2", "--batch-size", "16", "--k", "3", "--heads", "4", "--hidden", "16",
                "--perturbations", "10", "--label-source", "offline", "--device", "cpu", "--seed", "1"]  # fmt: skip
SETPRED_CONFIG = SetpredTrainConfig(epochs=2, batch_size=16, num_perturbations=10, label_source="offline",
                                    device="cpu", seed=1)  # fmt: skip


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def torchrun(command: str, args: list[str], nproc: int = 2) -> subprocess.CompletedProcess[str]:
    """`torchrun --standalone --nproc-per-node NPROC -m dtnt_pipeline COMMAND ARGS` on the loopback interface."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={nproc}"]
    return subprocess.run([*launcher, "-m", "dtnt_pipeline", command, *args], env=env, capture_output=True,
                          text=True, timeout=600, check=False)  # fmt: skip


def _weights(run_dir: Path) -> dict[str, torch.Tensor]:
    return torch.load(run_dir / "model.pt", map_location="cpu", weights_only=False)["state_dict"]


def _update_gap(a: Path, b: Path, init: dict[str, torch.Tensor]) -> float:
    """||theta_b - theta_a|| / ||theta_a - theta_init|| over all weights: how far apart two runs ended, relative to
    how far training moved them (per-tensor tolerances fail on biases whose true gradient is zero, such as
    attention key biases, where Adam turns float noise into full-size steps)."""
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys() == init.keys()
    gap = sum(float(((wa[n] - wb[n]) ** 2).sum()) for n in wa) ** 0.5
    moved = sum(float(((wa[n] - init[n]) ** 2).sum()) for n in wa) ** 0.5
    return gap / moved


def _initial(make: Callable[[], torch.nn.Module], seed: int) -> dict[str, torch.Tensor]:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return make().state_dict()


def _assert_same_metrics(a: Path, b: Path, keys: tuple[str, ...], rel: float) -> None:
    ra, rb = read_metrics(a), read_metrics(b)
    assert [r["epoch"] for r in ra] == [r["epoch"] for r in rb] == [1, 2]
    for x, y in zip(ra, rb, strict=True):
        assert x["train"]["samples"] == y["train"]["samples"]
        for key in keys:
            assert x["train"][key] == pytest.approx(y["train"][key], rel=rel), key
        assert x["val"]["samples"] == y["val"]["samples"]


def test_from_environment_reads_torchrun_variables() -> None:
    assert from_environment({}) == DistContext()
    ctx = from_environment({"RANK": "3", "WORLD_SIZE": "4", "LOCAL_RANK": "1"})
    assert (ctx.rank, ctx.world_size, ctx.local_rank, ctx.enabled, ctx.is_main) == (3, 4, 1, True, False)
    with pytest.raises(StageError, match="inconsistent"):
        from_environment({"RANK": "4", "WORLD_SIZE": "4"})
    with pytest.raises(StageError, match="not integers"):
        from_environment({"RANK": "x", "WORLD_SIZE": "2"})


@pytest.mark.parametrize("world", [1, 2, 3, 5])
def test_rank_slices_cover_every_row_once(world: int) -> None:
    rows = [7, 8, 1, 3]
    tables = [pa.table({"i": list(range(sum(rows[:n]), sum(rows[: n + 1])))}) for n in range(len(rows))]
    pairs = [(t, t) for t in tables]
    seen: list[int] = []
    steps = []
    for rank in range(world):
        ctx = DistContext(rank=rank, world_size=world)
        seen += [i for first, _ in rank_slices(iter(pairs), ctx, training=False) for i in first.column("i").to_pylist()]
        steps.append(len(list(rank_slices(iter(pairs), ctx, training=True))))
    assert sorted(seen) == list(range(sum(rows)))
    assert steps == [sum(r >= world for r in rows)] * world  # equal step counts; batches < world dropped


def test_two_gloo_processes_train_stage1_like_one(tmp_path: Path, av1_source: Path) -> None:
    work = av1_work_dir(tmp_path, av1_source, "av1_16", limit=16)
    single = train_stage1(work, tmp_path / "one", STAGE1_CONFIG, Stage1Config(hidden=16), val_dir=work)
    assert single.epochs_run == 2
    done = torchrun("train-stage1", ["--data", str(work), "--val-data", str(work), "--out", str(tmp_path / "two"),
                                     *STAGE1_ARGS])  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("epoch 2:") == 1  # rank 0 alone reports
    init = _initial(lambda: Stage1Model(dataclasses.replace(Stage1Config(hidden=16), future_steps=30)), seed=3)
    assert _update_gap(tmp_path / "one", tmp_path / "two", init) < 0.02
    other_batch = dataclasses.replace(STAGE1_CONFIG, batch_size=16)  # the control: other steps, same start
    train_stage1(work, tmp_path / "control", other_batch, Stage1Config(hidden=16))
    assert _update_gap(tmp_path / "one", tmp_path / "control", init) > 0.2
    _assert_same_metrics(tmp_path / "one", tmp_path / "two", ("loss", "lane", "goal", "completion"), rel=1e-3)
    one_val, two_val = read_metrics(tmp_path / "one")[-1]["val"], read_metrics(tmp_path / "two")[-1]["val"]
    for key in ("goal_nll", "top1_fde_m", "lane_filter_recall"):
        assert one_val[key] == pytest.approx(two_val[key], rel=1e-4, abs=1e-5), key


def test_two_gloo_processes_train_setpred_like_one(tmp_path: Path) -> None:
    work = synthetic_work(tmp_path / "work", 40, seed=2)
    write_pseudo_labels(work, k=3, max_evals=200)
    stage1 = tmp_path / "stage1.pt"
    config = Stage1Config(hidden=8)
    save_checkpoint(stage1, {"model_config": config_dict(config), "state_dict": Stage1Model(config).state_dict()})
    model_config = SetPredictorConfig(heads=4, k=3, hidden=16)
    train_setpred(work, stage1, tmp_path / "one", SETPRED_CONFIG, model_config, val_dir=work)
    done = torchrun("train-setpred", ["--data", str(work), "--val-data", str(work), "--checkpoint", str(stage1),
                                      "--out", str(tmp_path / "two"), *SETPRED_ARGS])  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    init = _initial(lambda: GoalSetPredictor(model_config), seed=1)
    assert _update_gap(tmp_path / "one", tmp_path / "two", init) < 0.02
    _assert_same_metrics(tmp_path / "one", tmp_path / "two", ("loss", "set", "head"), rel=1e-3)


def test_a_resumed_torchrun_run_continues_from_rank_0s_checkpoint(tmp_path: Path, generated_av1_dir: Path) -> None:
    work = av1_work_dir(tmp_path, generated_av1_dir, "av1_16", limit=16)
    args = ["--data", str(work), "--out", str(tmp_path / "cut"), *STAGE1_ARGS]
    first = torchrun("train-stage1", [*args, "--epochs", "1"])
    assert first.returncode == 0, first.stderr[-3000:]
    resumed = torchrun("train-stage1", [*args, "--resume"])
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "(1 run now)" in resumed.stdout
    train_stage1(work, tmp_path / "whole", STAGE1_CONFIG, Stage1Config(hidden=16))
    init = _initial(lambda: Stage1Model(dataclasses.replace(Stage1Config(hidden=16), future_steps=30)), seed=3)
    assert _update_gap(tmp_path / "whole", tmp_path / "cut", init) < 0.02
    assert [r["epoch"] for r in read_metrics(tmp_path / "cut")] == [1, 2]


def test_a_refusal_on_rank_0_stops_every_rank(tmp_path: Path, generated_av1_dir: Path) -> None:
    work = av1_work_dir(tmp_path, generated_av1_dir, "av1_8", limit=8)
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "metrics.jsonl").write_text("")
    done = torchrun("train-stage1", ["--data", str(work), "--out", str(run), "--epochs", "1", "--hidden", "8",
                                     "--device", "cpu"])  # fmt: skip
    assert done.returncode != 0
    assert done.stderr.count("already holds a training run") >= 2  # both ranks say why, neither hangs


def test_a_non_finite_loss_on_one_rank_stops_every_rank(tmp_path: Path, generated_av1_dir: Path) -> None:
    """The poisoned sample is in one rank's share of a batch; gradients are all-reduced before the finite check,
    so the other rank sees the same non-finite step and both stop with the message, neither waiting for the
    other (torchrun's timeout would fail the test)."""
    source = av1_work_dir(tmp_path, generated_av1_dir, "av1_8", limit=8)
    work = tmp_path / "poisoned"
    for stage in (WorkDir(source).vectors, WorkDir(source).goals):
        shutil.copytree(stage, work / stage.name)
    poisoned = poison_first_shard(work)
    run = tmp_path / "run"
    done = torchrun("train-stage1", ["--data", str(work), "--out", str(run), "--epochs", "2", "--batch-size", "4",
                                     "--hidden", "8", "--device", "cpu", "--seed", "3"])  # fmt: skip
    assert done.returncode != 0
    assert done.stderr.count("training stopped in epoch 1") >= 2, done.stderr[-3000:]
    assert poisoned in done.stderr
    assert not (run / "model.pt").exists() and not list(run.glob("checkpoints/*.pt"))
