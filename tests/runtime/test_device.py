"""Devices: one parser and resolver for every command, torchrun rank mapping, execution-only stage settings, the
resume payload on the CPU (runtime/device_option.py, runtime/device.py, runtime/distributed.py, runner/execution.py,
train/loop.py)."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from typing import Any

import pyarrow as pa
import pytest
import torch

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.run import GoalConfig
from dtnt_pipeline.model.stage1_net import Stage1Config
from dtnt_pipeline.pseudolabel.goal_sets import PseudoLabelConfig
from dtnt_pipeline.pseudolabel.heatmaps import HeatmapConfig, run_heatmaps
from dtnt_pipeline.runner.execution import hashed_config
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.runtime import distributed
from dtnt_pipeline.runtime.device import resolve_device
from dtnt_pipeline.runtime.device_option import parse_device
from dtnt_pipeline.runtime.distributed import DistContext, process_group
from dtnt_pipeline.train import loop
from dtnt_pipeline.train.configs import Stage1TrainConfig as TrainConfig
from dtnt_pipeline.train.stage1_trainer import _new_state, train_stage1
from dtnt_pipeline.vectors.run import PreprocessConfig
from dtnt_pipeline.workdir import WorkDir
from tests.support import av1_work_dir, invoke
from tests.support_fake_cuda import CUDA0, fake_cuda_runtime

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _gpus(monkeypatch: Any, count: int) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: count > 0)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: count)


# -- 4: one spelling for every command ----------------------------------------------------------------------------


@pytest.mark.parametrize(("given", "canonical"), [("auto", "auto"), ("CPU", "cpu"), (" cuda ", "cuda"),
                                                  ("cuda:0", "cuda:0"), ("cuda:12", "cuda:12")])  # fmt: skip
def test_device_spellings(given: str, canonical: str) -> None:
    assert parse_device(given) == canonical


@pytest.mark.parametrize("bad", ["gpu", "cuda:", "cuda:-1", "cpu:0", "auto:1", "cuda:x", "mps", ""])
def test_bad_device_spellings_are_refused(bad: str) -> None:
    with pytest.raises(StageError, match=r"auto\|cpu\|cuda\|cuda:N"):
        parse_device(bad)


def test_resolve_without_cuda(monkeypatch: Any) -> None:
    _gpus(monkeypatch, 0)
    assert resolve_device("auto") == torch.device("cpu")
    for name in ("cuda", "cuda:1"):
        with pytest.raises(StageError, match="no CUDA device is available"):
            resolve_device(name)


def test_resolve_with_two_gpus(monkeypatch: Any) -> None:
    _gpus(monkeypatch, 2)
    assert resolve_device("auto") == torch.device("cuda")
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    with pytest.raises(StageError, match="has 2 CUDA device"):
        resolve_device("cuda:2")


@pytest.mark.parametrize("command", [
    ["pseudo-label", "--data", "{d}", "--checkpoint", "{c}"],
    ["predict", "--data", "{d}", "--checkpoint", "{c}", "--out", "{d}/p.parquet"],
    ["train-stage1", "--data", "{d}", "--out", "{d}/run"],
    ["train-setpred", "--data", "{d}", "--checkpoint", "{c}", "--out", "{d}/run"],
])  # fmt: skip
def test_every_command_parses_and_resolves_devices_the_same_way(
    command: list[str], tmp_path: Path, monkeypatch: Any
) -> None:
    _gpus(monkeypatch, 0)
    checkpoint = tmp_path / "model.pt"
    checkpoint.write_bytes(b"not used")
    args = [a.format(d=tmp_path, c=checkpoint) for a in command]
    code, output = invoke([*args, "--device", "gpu:1"])
    assert code == 2 and "auto|cpu|cuda|cuda:N" in output  # a usage error, before any work
    code, output = invoke([*args, "--device", "cuda:1"])
    assert code == 1 and "no CUDA device is available" in output and "Traceback" not in output


# -- 1, 2: torchrun ------------------------------------------------------------------------------------------------


def test_torchrun_ranks_take_their_local_gpu(monkeypatch: Any) -> None:
    _gpus(monkeypatch, 2)
    for local in (0, 1):
        ctx = DistContext(rank=2 + local, world_size=4, local_rank=local)
        assert resolve_device("cuda", ctx) == torch.device("cuda", local)
        assert resolve_device("auto", ctx) == torch.device("cuda", local)
    assert resolve_device("cpu", DistContext(1, 2, 1)) == torch.device("cpu")
    assert resolve_device("cuda:1", DistContext()) == torch.device("cuda", 1)  # one process: as named


def test_torchrun_refuses_an_explicit_gpu_and_a_local_rank_without_one(monkeypatch: Any) -> None:
    _gpus(monkeypatch, 2)
    with pytest.raises(StageError, match="names one GPU, but torchrun started several ranks"):
        resolve_device("cuda:0", DistContext(rank=1, world_size=2, local_rank=1))
    with pytest.raises(StageError, match="LOCAL_RANK 2 has no GPU of its own: this machine has 2"):
        resolve_device("cuda", DistContext(rank=2, world_size=3, local_rank=2))


def test_set_device_also_when_the_process_group_exists(monkeypatch: Any) -> None:
    chosen: list[torch.device] = []
    monkeypatch.setattr(torch.cuda, "set_device", chosen.append)
    monkeypatch.setattr(distributed.dist, "is_initialized", lambda: True)
    monkeypatch.setattr(distributed.dist, "init_process_group", lambda **_: pytest.fail("group already exists"))
    with process_group(DistContext(rank=1, world_size=2, local_rank=1), torch.device("cuda", 1)):
        pass
    assert chosen == [torch.device("cuda", 1)]
    with process_group(DistContext(rank=1, world_size=2, local_rank=1), torch.device("cpu")):
        pass
    assert chosen == [torch.device("cuda", 1)]  # gloo on the CPU: no CUDA device


# -- 3: execution-only settings ------------------------------------------------------------------------------------


def test_no_stage_hashes_where_or_how_fast_it_runs(tmp_path: Path) -> None:
    execution = {"device", "threads_per_worker", "threads", "workers", "loader_workers"}
    configs = [PreprocessConfig(format="argoverse1", inputs=("a.csv",)), GoalConfig(),
               HeatmapConfig(checkpoint="m.pt", data_dir=str(tmp_path)),
               PseudoLabelConfig(heatmaps_dir=str(tmp_path))]  # fmt: skip
    for config in configs:
        assert not execution & set(hashed_config(config)), type(config).__name__
    heat = HeatmapConfig(checkpoint="m.pt", data_dir=".", min_prob=1e-3)
    other = dataclasses.replace(heat, device="cuda:3", threads_per_worker=8)
    assert hashed_config(heat) == hashed_config(other)
    assert hashed_config(heat) != hashed_config(dataclasses.replace(heat, min_prob=1e-4))  # a real setting


@pytest.fixture(scope="module")
def stage1_work(tmp_path_factory: pytest.TempPathFactory, av1_dir: Path) -> tuple[Path, Path]:
    """A copy of 16 real samples and a 1-epoch tiny stage 1 trained on them."""
    shared = av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_16", limit=16)
    base = tmp_path_factory.mktemp("devices")
    for stage in ("vectors", "goals"):
        shutil.copytree(shared / stage, base / "work" / stage)
    config = TrainConfig(epochs=1, batch_size=8, device="cpu")
    train_stage1(base / "work", base / "run", config, Stage1Config(hidden=16), progress=False)
    return base / "work", base / "run" / "model.pt"


def _heat_config(work: Path, checkpoint: Path, **execution: Any) -> HeatmapConfig:
    return HeatmapConfig(checkpoint=str(checkpoint), data_dir=str(work),
                         batch_size=8, **execution)  # fmt: skip


def test_heatmaps_begun_on_the_cpu_resume_on_another_device_and_thread_count(
    stage1_work: tuple[Path, Path], tmp_path: Path, monkeypatch: Any
) -> None:
    work, checkpoint = stage1_work
    reference = tmp_path / "reference"
    for stage in ("vectors", "goals"):
        shutil.copytree(work / stage, reference / stage)
    quiet = RunOptions(progress=False)
    run_heatmaps(_heat_config(reference, checkpoint, device="cpu"), quiet)
    # job 0 of 2 on a CPU node, job 1 on a (simulated) GPU node with other threads, then the whole stage on the CPU
    run_heatmaps(_heat_config(work, checkpoint, device="cpu", threads_per_worker=1),
                 dataclasses.replace(quiet, shard_index=0, num_shards=2))  # fmt: skip
    with fake_cuda_runtime(monkeypatch):
        run_heatmaps(_heat_config(work, checkpoint, device="cuda:0", threads_per_worker=2),
                     dataclasses.replace(quiet, shard_index=1, num_shards=2))  # fmt: skip
    monkeypatch.undo()
    done = run_heatmaps(_heat_config(work, checkpoint, device="cpu", threads_per_worker=3), quiet)
    assert done.num_shards_reused == 2
    a, b = read_table(WorkDir(work).heatmaps), read_table(WorkDir(reference).heatmaps)
    assert a.column("sample_id").to_pylist() == b.column("sample_id").to_pylist()
    assert a.column("num_candidates").equals(b.column("num_candidates"))
    flat = [pa.compute.list_flatten(t.column("probs")).to_numpy() for t in (a, b)]
    assert flat[0] == pytest.approx(flat[1], rel=1e-5, abs=1e-8)


# -- 5: the resume payload -----------------------------------------------------------------------------------------


def test_ddp_resume_shares_a_cpu_payload_and_every_rank_moves_it_to_its_own_device(
    stage1_work: tuple[Path, Path], tmp_path: Path, monkeypatch: Any
) -> None:
    work, _ = stage1_work
    run = tmp_path / "run"
    train_stage1(work, run, TrainConfig(epochs=1, batch_size=8, device="cpu"), Stage1Config(hidden=16), progress=False)
    meta = torch.load(run / "checkpoints" / "epoch-001.pt", map_location="cpu", weights_only=True)
    model_config = Stage1Config(**{**meta["model_config"]})
    config = TrainConfig(**meta["train_config"])
    shared: list[Any] = []
    monkeypatch.setattr(loop, "on_main", lambda ctx, action: action() if ctx.is_main else None)
    monkeypatch.setattr(loop, "broadcast", lambda ctx, value: shared.append(value) or shared[0])
    monkeypatch.setattr(loop, "wrap", lambda model, ctx, device: model)
    data_meta = {k: meta[k] for k in ("train_config", "model_config", "data_hashes")}
    with fake_cuda_runtime(monkeypatch):
        main = _new_state(model_config, config, CUDA0)
        loop.start_run(main, run, data_meta, loop_read, CUDA0, resume=True, overwrite=False,
                       ctx=DistContext(rank=0, world_size=2))  # fmt: skip
        payload = shared[0]
        tensors = [*payload["state_dict"].values(), *_tensors(payload["optimizer"])]
        assert tensors and all(t.device == torch.device("cpu") for t in tensors)  # not rank 0's GPU
        other = _new_state(model_config, config, CUDA0)
        loop.start_run(other, run, data_meta, loop_read, CUDA0, resume=True, overwrite=False,
                       ctx=DistContext(rank=1, world_size=2, local_rank=1))  # fmt: skip
        assert other.epoch == main.epoch == 1
        for name, value in other.model.state_dict().items():
            assert value.device == CUDA0
            assert torch.equal(value.cpu(), meta["state_dict"][name])
        for state in other.optimizer.state.values():
            assert all(t.device == CUDA0 for t in _tensors(state))


def loop_read(path: Path, device: torch.device) -> dict[str, Any]:
    """The checkpoint reader, refusing to read anywhere but the CPU."""
    assert device == torch.device("cpu")
    from dtnt_pipeline.train.checkpoint import load_checkpoint

    return load_checkpoint(path, device)


def _tensors(value: Any) -> list[torch.Tensor]:
    out: list[torch.Tensor] = []

    def walk(v: Any) -> None:
        if isinstance(v, torch.Tensor):
            out.append(v)
        elif isinstance(v, dict):
            for x in v.values():
                walk(x)
        elif isinstance(v, list | tuple):
            for x in v:
                walk(x)

    walk(value)
    return out
