"""Device placement on a simulated CUDA device (tests/support_fake_cuda.py), and the stage-1 step on the meta device.

Every path a GPU run takes: both stages' training steps and runs (with validation, checkpoints and a resume
across devices), the heatmap worker and predict with each selector, on real Argoverse 1 samples. A tensor made
without its input's device, or a host sync per training step, fails these tests; the results must equal the
CPU run's (the simulated device computes with the same CPU kernels).
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from dtnt_pipeline.dataset.pairs import Stage1Stream, open_dataset, ordered_batches, read_pair
from dtnt_pipeline.goals.spacing import lattice_spacing_m
from dtnt_pipeline.io.arrow import ragged
from dtnt_pipeline.model import segments
from dtnt_pipeline.model.batch import collate
from dtnt_pipeline.model.loss import stage1_loss_terms
from dtnt_pipeline.model.setpred_net import SetPredictorConfig
from dtnt_pipeline.model.stage1_net import Stage1Config, Stage1Model
from dtnt_pipeline.predict.run import Predictor
from dtnt_pipeline.predict.selectors import Selector, make_selector
from dtnt_pipeline.pseudolabel.heatmaps import HeatmapConfig, process_shard
from dtnt_pipeline.runner.shards import ShardTask
from dtnt_pipeline.runtime.device import torch_threads
from dtnt_pipeline.train.configs import SetpredTrainConfig
from dtnt_pipeline.train.configs import Stage1TrainConfig as TrainConfig
from dtnt_pipeline.train.setpred_trainer import train_setpred
from dtnt_pipeline.train.stage1_trainer import _new_state, train_epoch, train_stage1
from dtnt_pipeline.train.validate import evaluate
from tests.support import av1_work_dir, stage1_heatmaps
from tests.support_fake_cuda import CUDA0, DeviceMixError, FakeCuda, fake_cuda_runtime

pytestmark = pytest.mark.usefixtures("one_torch_thread")

MODEL = Stage1Config(hidden=16, goal_chunk=64)  # small chunks: several per sample, so the layout matters
SETPRED = SetPredictorConfig(heads=3, k=6, hidden=16, max_goals=64)
CPU = torch.device("cpu")


class _Bar:
    """A hidden progress bar (the training loop reads no loss for it)."""

    disable = True

    def update(self, n: int) -> None:
        """Nothing."""

    def set_postfix(self, **values: Any) -> None:
        """A hidden bar never shows a loss: reading one would be a host sync."""
        raise AssertionError("a hidden bar got a loss")


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory, av1_dir: Path) -> Path:
    """A private copy of 16 real samples (vectors + goals, two shards)."""
    shared = av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_16", limit=16)
    path = tmp_path_factory.mktemp("placement") / "work"
    for stage in ("vectors", "goals"):
        shutil.copytree(shared / stage, path / stage)
    return path


@pytest.fixture(scope="module")
def cpu_runs(work: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Reference runs on the CPU: 1 epoch of stage 1 (with validation), its heatmaps, 1 epoch of stage 2."""
    base = tmp_path_factory.mktemp("cpu_runs")
    with torch_threads(1):  # as the tests (one_torch_thread): the same float sums
        return _cpu_runs(work, base)


def _cpu_runs(work: Path, base: Path) -> dict[str, Path]:
    train_stage1(work, base / "stage1", TrainConfig(epochs=1, batch_size=8, device="cpu"), MODEL, val_dir=work,
                 progress=False)  # fmt: skip
    stage1 = base / "stage1" / "model.pt"
    stage1_heatmaps(work, stage1)
    train_setpred(work, stage1, base / "setpred", SetpredTrainConfig(epochs=1, batch_size=8, device="cpu"), SETPRED,
                  progress=False)  # fmt: skip
    return {"stage1": stage1, "setpred": base / "setpred" / "model.pt", "stage1_dir": base / "stage1"}


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=False)["state_dict"]


def _batches(work: Path, count: int, chunks: tuple[int, int] | None = MODEL.goal_chunks) -> list[Any]:
    info = open_dataset(work)
    stream = Stage1Stream(info.pairs, 4, info.future_steps, MODEL.layout, seed=3, goal_chunks=chunks)
    return list(stream)[:count]


def _future_config(work: Path) -> Stage1Config:
    return dataclasses.replace(MODEL, future_steps=open_dataset(work).future_steps)


# -- the harness itself -------------------------------------------------------------------------------------------


def test_the_simulated_device_flags_cpu_tensors_made_without_the_inputs_device(monkeypatch: Any) -> None:
    with fake_cuda_runtime(monkeypatch) as mode:
        x = torch.arange(6.0).to("cuda")
        assert x.device == CUDA0 and x.is_cuda
        ok = x + torch.ones(6, device=x.device) + torch.tensor(2.0)  # a CPU scalar is allowed, as on a GPU
        assert ok.device == CUDA0
        with pytest.raises(DeviceMixError):
            _ = x + torch.ones(6)  # made without the input's device
        with pytest.raises(DeviceMixError):
            x.index_select(0, torch.arange(3))
        with pytest.raises(TypeError):
            x.numpy()
        assert mode.total_syncs() == 0
        float(x.sum()), x.cpu(), torch.nonzero(x > 2), x[x > 2], x.tolist()
        assert mode.syncs == {"__float__": 1, "cpu(cpu)": 1, "nonzero": 1, "bool_index": 1, "tolist": 1}
        assert x.cpu().device == CPU and not x.cpu().is_cuda


def test_a_tensor_made_on_the_cpu_inside_the_model_fails_the_training_step(work: Path, monkeypatch: Any) -> None:
    """The placement tests below would catch a model op that forgets its input's device."""
    batches = _batches(work, 1)

    def careless(counts: torch.Tensor, width: int) -> torch.Tensor:
        return torch.arange(width)[None, :] < counts[:, None]

    monkeypatch.setattr("dtnt_pipeline.model.vectornet.padding_mask", careless)
    with fake_cuda_runtime(monkeypatch), pytest.raises(DeviceMixError):
        state = _new_state(_future_config(work), TrainConfig(), CUDA0)
        train_epoch(state, batches, CUDA0, _Bar())


# -- stage 1 ------------------------------------------------------------------------------------------------------


def _epoch(work: Path, device: torch.device, batches: list[Any], mode: FakeCuda | None = None) -> tuple[Any, int]:
    state = _new_state(_future_config(work), TrainConfig(), device)
    before = mode.total_syncs() if mode else 0
    record = train_epoch(state, batches, device, _Bar())
    return (record, state.model.state_dict()), (mode.total_syncs() - before if mode else 0)


def test_stage1_training_steps_run_on_the_device_without_a_host_sync_per_step(work: Path, monkeypatch: Any) -> None:
    batches = _batches(work, 3)
    (cpu_record, cpu_weights), _ = _epoch(work, CPU, batches)
    with fake_cuda_runtime(monkeypatch) as mode:
        _, syncs_one = _epoch(work, CUDA0, batches[:1], mode)
        (three, weights), syncs_three = _epoch(work, CUDA0, batches, mode)
        assert all(w.device == CUDA0 for w in weights.values())
    assert syncs_three == syncs_one <= 2, mode.syncs  # the epoch's sums, read once at the end
    for key in ("loss", "lane", "goal", "completion"):
        assert three[key] == pytest.approx(cpu_record[key], rel=1e-6)
    for name, value in cpu_weights.items():
        torch.testing.assert_close(weights[name].cpu(), value, rtol=1e-6, atol=1e-7)


def test_host_goal_layout_gives_the_device_layouts_logits(work: Path) -> None:
    """The host layout of collate equals the device path's chunk_layout / key_buckets (same logits)."""
    with_layout, without = _batches(work, 2), _batches(work, 2, None)
    torch.manual_seed(0)
    model = Stage1Model(_future_config(work)).eval()
    for a, b in zip(with_layout, without, strict=True):
        assert a.goal_layout is not None and b.goal_layout is None
        pos, chunk_sample = segments.chunk_layout(b.goal_sample, b.num_samples, MODEL.goal_chunk)
        assert torch.equal(a.goal_layout.position, pos) and torch.equal(a.goal_layout.chunk_sample, chunk_sample)
        keys = segments.key_buckets(torch.from_numpy(np.diff(a.polyline_offsets.numpy()))[chunk_sample])
        assert [(i.tolist(), w) for i, w in a.goal_layout.groups] == [(i.tolist(), w) for i, w in keys]
        with torch.no_grad():
            torch.testing.assert_close(model(a).goal_logits, model(b).goal_logits, rtol=1e-5, atol=1e-5)


def test_stage1_run_with_validation_on_the_device_and_resumed_there_from_a_cpu_start(
    work: Path, cpu_runs: dict[str, Path], tmp_path: Path, monkeypatch: Any
) -> None:
    cpu_dir = cpu_runs["stage1_dir"]
    with fake_cuda_runtime(monkeypatch):
        train_stage1(work, tmp_path / "cuda", TrainConfig(epochs=1, batch_size=8, device="cuda"), MODEL,
                     val_dir=work, progress=False)  # fmt: skip
        # a CPU run's checkpoint resumed on the device (its payload is read onto the CPU, then moved)
        shutil.copytree(cpu_dir, tmp_path / "resumed")
        resumed = train_stage1(work, tmp_path / "resumed", TrainConfig(epochs=2, batch_size=8, device="cuda:0"),
                               MODEL, val_dir=work, resume=True, progress=False)  # fmt: skip
    for name, value in _weights(cpu_dir / "model.pt").items():
        torch.testing.assert_close(_weights(tmp_path / "cuda" / "model.pt")[name], value, rtol=1e-6, atol=1e-7)
    assert resumed.epochs_run == 1 and resumed.last_record["epoch"] == 2
    assert np.isfinite(resumed.last_record["val"]["goal_nll"])


def test_validation_on_the_device_reads_its_sums_once_and_matches_the_cpu(
    work: Path, cpu_runs: dict[str, Path], monkeypatch: Any
) -> None:
    from dtnt_pipeline.model.inference import load_stage1

    info = open_dataset(work)

    def run(device: torch.device, batch_size: int) -> dict[str, float]:
        model = load_stage1(cpu_runs["stage1"], device)
        layout = (model.config.layout, model.config.future_steps)
        return evaluate(model, ordered_batches(info, batch_size, *layout, goal_chunks=model.config.goal_chunks), device)

    reference = run(CPU, 4)
    with fake_cuda_runtime(monkeypatch) as mode:
        on_device = run(CUDA0, 4)
        run(CUDA0, 2)
    # the sums are read once per run (tolist); per batch only the heatmap's selection of kept goals syncs
    assert mode.syncs["tolist"] == 2 and not {"__float__", "item", "cpu(cpu)"} & set(mode.syncs), mode.syncs
    assert on_device == pytest.approx(reference, rel=1e-6)


# -- stage 2, heatmaps, predict -----------------------------------------------------------------------------------


def test_setpred_training_and_validation_on_the_device_match_the_cpu(
    work: Path, cpu_runs: dict[str, Path], tmp_path: Path, monkeypatch: Any
) -> None:
    with fake_cuda_runtime(monkeypatch):
        done = train_setpred(work, cpu_runs["stage1"], tmp_path / "setpred",
                             SetpredTrainConfig(epochs=1, batch_size=8, device="cuda"), SETPRED, val_dir=work,
                             progress=False)  # fmt: skip
    assert np.isfinite(done.last_record["val"]["expected_minFDE"])
    for name, value in _weights(cpu_runs["setpred"]).items():
        torch.testing.assert_close(_weights(tmp_path / "setpred" / "model.pt")[name], value, rtol=1e-5, atol=1e-6)


def test_heatmap_worker_on_the_device_writes_the_cpu_rows(
    work: Path, cpu_runs: dict[str, Path], monkeypatch: Any
) -> None:
    name = open_dataset(work).pairs[0][0].name

    def shard(device: str) -> Any:
        config = HeatmapConfig(checkpoint=str(cpu_runs["stage1"]), data_dir=str(work), batch_size=8, device=device,
                               cell_size_m=lattice_spacing_m(work))  # fmt: skip
        return process_shard(ShardTask(index=0, units=(name,), config=config, out_dir=work)).table

    reference = shard("cpu")
    with fake_cuda_runtime(monkeypatch):
        on_device = shard("cuda:0")
    assert on_device.column("sample_id").to_pylist() == reference.column("sample_id").to_pylist()
    for column in ("probs", "goals"):
        (off_a, a), (off_b, b) = ragged(on_device.column(column)), ragged(reference.column(column))
        np.testing.assert_array_equal(off_a, off_b)
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("selector", [make_selector("setpred", k=6), make_selector("optimize", k=6, time_ms=None,
                                      max_evals=300), make_selector("nms", k=6)])  # fmt: skip
def test_predict_on_the_device_gives_the_cpu_predictions(
    work: Path, cpu_runs: dict[str, Path], selector: Selector, monkeypatch: Any
) -> None:
    vectors, goals = read_pair(*open_dataset(work).pairs[0])

    def predict(device: torch.device, rows: int = 6) -> Any:
        predictor = Predictor.load(cpu_runs["setpred"], device)
        config = predictor.stage1.config
        batch = collate(vectors.slice(0, rows), goals.slice(0, rows), config.future_steps, config.layout)
        return predictor.predict_batch(batch, [selector])[selector]

    reference = predict(CPU)
    with fake_cuda_runtime(monkeypatch) as mode:
        on_device = predict(CUDA0)
        syncs_six = mode.total_syncs()
        predict(CUDA0, rows=2)
        syncs_two = mode.total_syncs() - syncs_six
    assert on_device.sample_ids == reference.sample_ids
    for field in ("trajectories", "goals", "probs"):
        np.testing.assert_allclose(getattr(on_device, field), getattr(reference, field), rtol=1e-5, atol=1e-5)
    # host copies per batch, not per sample (the optimiser used to copy each heatmap to the host four times)
    assert syncs_six == syncs_two, mode.syncs


# -- the meta device ----------------------------------------------------------------------------------------------


def test_stage1_training_forward_and_backward_run_on_the_meta_device(work: Path) -> None:
    """Meta tensors have no data: any host sync or host-made tensor in the step raises."""
    batch = _batches(work, 1)[0].to("meta")
    model = Stage1Model(_future_config(work)).to("meta")
    sums, counts = stage1_loss_terms(model(batch), batch)
    (sums / counts.clamp_min(1)).sum().backward()
    assert sums.device.type == "meta" and sums.shape == (3,)
    assert all(p.grad is not None and p.grad.device.type == "meta" for p in model.parameters())


def test_predict_with_workers_on_the_device_runs_in_one_process(
    work: Path, cpu_runs: dict[str, Path], tmp_path: Path, monkeypatch: Any
) -> None:
    """Worker processes would each load the model on the GPU (here: they have no GPU and would fail)."""
    from dtnt_pipeline.predict.run import PredictConfig, predict
    from dtnt_pipeline.runner.executor import LocalExecutor
    from dtnt_pipeline.runner.options import RunOptions

    config = PredictConfig(make_selector("nms", k=6), batch_size=8, device="cpu")
    predict(work, cpu_runs["setpred"], tmp_path / "cpu.parquet", config, RunOptions(progress=False))
    with fake_cuda_runtime(monkeypatch):
        gpu = dataclasses.replace(config, device="cuda")
        done = predict(work, cpu_runs["setpred"], tmp_path / "gpu.parquet", gpu,
                       RunOptions(executor=LocalExecutor(2), workers=2, progress=False))  # fmt: skip
    assert done.samples == 16
    a, b = (pq.read_table(tmp_path / f"{n}.parquet") for n in ("gpu", "cpu"))
    assert a.column("sample_id").equals(b.column("sample_id"))
    np.testing.assert_allclose(np.asarray(a.column("goals").to_pylist()), np.asarray(b.column("goals").to_pylist()),
                               rtol=1e-5, atol=1e-5)  # fmt: skip
