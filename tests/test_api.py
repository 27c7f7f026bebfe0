"""dtnt_pipeline.api: load a model.pt, predict a work directory or a batch, world-frame trajectories; every name
in __all__ documented; the predictions file it writes is `dtnt predict`'s, field metadata included."""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline import api
from dtnt_pipeline.model.stage1_net import Stage1Config
from dtnt_pipeline.predict.run import PredictConfig, predict
from dtnt_pipeline.schemas import predictions as P
from dtnt_pipeline.train.configs import Stage1TrainConfig
from dtnt_pipeline.train.stage1_trainer import train_stage1
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.workdir import GOALS, VECTORS, WorkDir
from tests.support import av1_work_dir

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def model_pt(av1_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    work = av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_api", limit=6)
    run = tmp_path_factory.mktemp("api_run")
    train_stage1(work, run, Stage1TrainConfig(epochs=1, batch_size=4, device="cpu"), Stage1Config(hidden=16),
                 progress=False)  # fmt: skip
    return work, run / "model.pt"


def test_every_public_name_is_documented() -> None:
    for name in api.__all__:
        obj = getattr(api, name)
        if inspect.isclass(obj) or inspect.isfunction(obj):
            assert inspect.getdoc(obj), name
    for name, member in inspect.getmembers(api.Model, inspect.isfunction):
        if not name.startswith("_"):
            assert member.__doc__, name
            assert "return" in inspect.get_annotations(member), name


def test_predict_a_work_dir_equals_dtnt_predict(model_pt: tuple[Path, Path], tmp_path: Path) -> None:
    work, checkpoint = model_pt
    model = api.load_model(checkpoint, device="cpu")
    assert model.k == 6 and model.future_steps == 30
    selector = model.selector("nms")  # a stage-1 model: optimize (the default) or nms
    assert model.selector().name == "optimize"
    got = list(model.predict(work, selector, batch_size=4))
    reference = tmp_path / "cli.parquet"
    predict(work, checkpoint, reference, PredictConfig(selector, batch_size=4, device="cpu"))
    table = pq.read_table(reference)
    assert [p.sample_id for p in got] == table.column(P.SAMPLE_ID).to_pylist()
    trajectories = P.padded_trajectories(table.column(P.TRAJECTORIES))
    for row, p in enumerate(got):
        assert p.trajectories_m.shape == (6, 30, 2)
        np.testing.assert_allclose(p.trajectories_m, trajectories[row], rtol=0, atol=1e-9)
        assert p.probabilities.sum() == pytest.approx(1.0)
        assert p.scenario_id == table.column(P.SCENARIO_ID)[row].as_py()
    written = tmp_path / "api.parquet"
    summary = model.predict_file(work, written, selector, batch_size=4)
    assert summary.rows == len(got) and summary.path == written
    assert pq.read_table(written).equals(table)
    schema = pq.read_schema(written)  # the field metadata reach the file `dtnt predict` writes
    assert schema.field(P.TRAJECTORIES).metadata[b"frame"] == b"world"


def test_predict_a_batch_then_move_it_to_the_world_frame(model_pt: tuple[Path, Path]) -> None:
    work, checkpoint = model_pt
    model = api.load_model(checkpoint, device="cpu")
    selector = model.selector("nms")
    dataset = model.dataset(work)
    samples = [dataset[i] for i in range(3)]
    batch = model.batch(samples)
    assert isinstance(batch, api.Stage1Batch) and batch.sample_ids == [s.sample_id for s in samples]
    local = model.predict_batch(batch, selector)
    world = api.to_world(local, api.frames(samples))
    by_id = {p.sample_id: p for p in model.predict(work, selector)}
    for b, sid in enumerate(world.sample_ids):
        np.testing.assert_allclose(world.trajectories[b], by_id[sid].trajectories_m, atol=1e-6)
        row = samples[b].vectors.to_pylist()[0]  # the frame rotation written out: world = origin + R(-theta) p
        c, s = np.cos(row["theta_rad"]), np.sin(row["theta_rad"])
        p = local.trajectories[b]
        manual = np.stack([c * p[..., 0] + s * p[..., 1], -s * p[..., 0] + c * p[..., 1]], -1)
        origin = np.array([row["origin_x_m"], row["origin_y_m"]])
        np.testing.assert_allclose(world.trajectories[b], manual + origin, atol=1e-6)
        np.testing.assert_allclose(to_world(p, row["origin_x_m"], row["origin_y_m"], row["theta_rad"]),
                                   world.trajectories[b], atol=1e-9)  # fmt: skip


def test_a_selector_the_model_cannot_serve_and_a_bad_file_are_refused(
    model_pt: tuple[Path, Path], tmp_path: Path
) -> None:
    _, checkpoint = model_pt
    model = api.load_model(checkpoint, device="cpu")
    with pytest.raises(api.StageError, match="needs a set-predictor checkpoint"):
        model.selector("setpred")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(api.StageError, match=r"junk\.pt"):
        api.load_model(tmp_path / "junk.pt", device="cpu")


def test_read_stage_checks_the_manifest(model_pt: tuple[Path, Path], tmp_path: Path) -> None:
    work, _ = model_pt
    assert api.read_stage(WorkDir(work).goals, ["sample_id"]).num_rows == 6
    with pytest.raises(api.StageError, match="no stage manifest"):
        api.read_stage(tmp_path)
    copy = WorkDir(tmp_path).vectors
    copy.mkdir()
    for path in WorkDir(work).vectors.glob("part-*.parquet"):
        (copy / path.name).write_bytes(path.read_bytes())
    manifest = (WorkDir(work).vectors / "_manifest.json").read_text().replace('"complete": true', '"complete": false')
    (copy / "_manifest.json").write_text(manifest)
    with pytest.raises(api.StageError, match="incomplete"):
        api.read_stage(copy)


def test_the_stages_run_from_python_as_the_commands_run_them(
    generated_av1_dir: Path, tmp_path_factory: pytest.TempPathFactory, tmp_path: Path
) -> None:
    """train-stage1 -> pseudo-label -> train-setpred -> predict through `dtnt_pipeline.api` only (issue 26: the
    Python API covers every stage from training on), on generated data; `api.predict`'s file is the command's."""
    import shutil

    from tests.support import invoke

    shared = av1_work_dir(tmp_path_factory.getbasetemp(), generated_av1_dir, "av1_api_stages", limit=8, shard_size=4)
    work = tmp_path / "work"
    for stage in (VECTORS, GOALS):
        shutil.copytree(stage.dir(shared), stage.dir(work))
    quiet = api.RunOptions(progress=False)
    stage1 = api.train_stage1(work, tmp_path / "s1", api.Stage1TrainConfig(epochs=1, batch_size=4, device="cpu"),
                              api.Stage1Config(hidden=16), progress=False)  # fmt: skip
    assert isinstance(stage1, api.TrainResult) and stage1.epochs_run == 1 and stage1.last_record["epoch"] == 1
    checkpoint = stage1.run_dir / "model.pt"
    labels = api.run_pseudo_label(work, checkpoint, api.Objective(), api.Budget(time_ms=None, max_evals=100),
                                  batch_size=4, device="cpu", options=quiet)  # fmt: skip
    assert isinstance(labels, api.PseudoLabelResult)
    assert labels.heatmaps.num_rows == labels.pseudo_labels.num_rows == 8 and labels.heatmaps.num_shards == 2
    setpred = api.train_setpred(work, checkpoint, tmp_path / "s2",
                                api.SetpredTrainConfig(epochs=1, batch_size=4, device="cpu", label_source="offline"),
                                api.SetPredictorConfig(heads=2, k=6, hidden=16, max_goals=64),
                                progress=False)  # fmt: skip
    assert setpred.epochs_run == 1
    model = setpred.run_dir / "model.pt"
    config = api.PredictConfig(api.Selector("setpred"), batch_size=4, device="cpu")
    result = api.predict(work, model, tmp_path / "p.parquet", config, quiet)
    assert isinstance(result, api.PredictResult) and result.complete and result.path == tmp_path / "p.parquet"
    assert (result.rows, result.samples, result.skipped, result.endpoint) == (8, 8, 0, "goal")
    assert result.stage.num_shards == 2 and result.ms_per_sample == 1000.0 * result.elapsed_s / 8
    code, output = invoke(["predict", "--data", str(work), "--checkpoint", str(model), "--out",
                           str(tmp_path / "cli.parquet"), "--batch-size", "4", "--device", "cpu"])  # fmt: skip
    assert code == 0 and "8 predictions (setpred) for 8 samples, 0 without goal candidates" in output, output
    assert pq.read_table(tmp_path / "cli.parquet").equals(pq.read_table(result.path))
