"""`dtnt predict` and `dtnt ablation` on Argoverse 1 samples, generated (data_samples/) and real: selectors, world
frame, probabilities, CLI (train-stage1, pseudo-label, train-setpred, predict, evaluate, ablation end to end)."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from dtnt_pipeline.dataset.pairs import open_dataset, read_pair
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.ablation import AblationConfig, run_ablation
from dtnt_pipeline.evaluation.evaluate import evaluate, world_to_sample_frames
from dtnt_pipeline.goals.heatmap import HeatmapBatch
from dtnt_pipeline.hashing import file_sha256
from dtnt_pipeline.model.inference import read_checkpoint
from dtnt_pipeline.model.loss import completion_error
from dtnt_pipeline.model.setpred_checkpoint import read_setpred_checkpoint
from dtnt_pipeline.model.setpred_net import SetPredictorConfig
from dtnt_pipeline.model.stage1_net import Stage1Config, Stage1Model
from dtnt_pipeline.optimize.settings import Budget
from dtnt_pipeline.predict.run import (
    BatchPrediction,
    PredictConfig,
    Predictor,
    file_endpoint,
    iter_batches,
    predict,
    shards_dir,
    to_world_frame,
)
from dtnt_pipeline.predict.selectors import Selector, explained_mass, make_selector, select_nms
from dtnt_pipeline.runner.errors_log import ERRORS_FILE
from dtnt_pipeline.runner.executor import LocalExecutor
from dtnt_pipeline.runner.fingerprint import FINGERPRINT_KEY, data_fingerprint, file_fingerprint
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.schemas import goals as gs
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.schemas import predictions as P
from dtnt_pipeline.schemas import pseudo_labels as PL
from dtnt_pipeline.schemas import vectors as vs
from dtnt_pipeline.train.checkpoint import save_checkpoint
from dtnt_pipeline.train.configs import SetpredTrainConfig, Stage1TrainConfig
from dtnt_pipeline.train.setpred_trainer import train_setpred
from dtnt_pipeline.train.stage1_trainer import train_stage1
from dtnt_pipeline.workdir import GOALS, PREDICTION_SHARDS, VECTORS, WorkDir
from tests.support import av1_work_dir, invoke, rewrite_shard, stage1_heatmaps

CPU = torch.device("cpu")
SETPRED = SetPredictorConfig(heads=4, k=6, hidden=16, max_goals=64)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory, av1_source: Path) -> Path:
    """A private copy of 16 samples (vectors + goals, two shards) to add heatmaps to."""
    shared = av1_work_dir(tmp_path_factory.getbasetemp(), av1_source, "av1_16", limit=16)
    path = tmp_path_factory.mktemp("predict") / "work"
    for stage in (VECTORS.name, GOALS.name):
        shutil.copytree(shared / stage, path / stage)
    return path


@pytest.fixture(scope="module")
def runs(work: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A 1-epoch tiny stage 1, its heatmaps in WORK/heatmaps, and a 1-epoch set predictor on them."""
    base = tmp_path_factory.mktemp("runs")
    train_stage1(
        work, base / "stage1", Stage1TrainConfig(epochs=1, batch_size=8, device="cpu"), Stage1Config(hidden=16)
    )
    stage1 = base / "stage1" / "model.pt"
    stage1_heatmaps(work, stage1)
    train_setpred(work, stage1, base / "setpred", SetpredTrainConfig(epochs=1, batch_size=8, device="cpu"), SETPRED)
    return {"stage1": stage1, "setpred": base / "setpred" / "model.pt"}


def _ground_truth(work: Path) -> pa.Table:
    return read_table(
        WorkDir(work).vectors, columns=[vs.SAMPLE_ID, vs.ORIGIN_X_M, vs.ORIGIN_Y_M, vs.THETA_RAD]
    ).sort_by(vs.SAMPLE_ID)


@pytest.mark.parametrize("selector", ["setpred", "optimize", "nms"])
def test_each_selector_writes_world_frame_predictions(
    work: Path, runs: dict[str, Path], tmp_path: Path, selector: str
) -> None:
    out = tmp_path / "predictions.parquet"
    choice = make_selector(selector, **({"time_ms": None, "max_evals": 200} if selector == "optimize" else {}))
    result = predict(work, runs["setpred"], out, PredictConfig(choice, batch_size=8, device="cpu"))
    assert result.rows == result.samples == 16 and result.skipped == 0 and result.path == out
    table = pq.read_table(out).sort_by(P.SAMPLE_ID)
    assert table.schema.names == P.ARROW_SCHEMA.names
    assert set(table.column(P.SELECTOR).to_pylist()) == {selector}
    probs = P.padded_vectors(table.column(P.PROBABILITIES))
    trajectories = P.padded_trajectories(table.column(P.TRAJECTORIES))
    goals = P.padded_vectors(table.column(P.GOALS), 2)
    assert probs.shape == (16, 6) and trajectories.shape == (16, 6, 30, 2) and goals.shape == (16, 6, 2)
    assert np.allclose(probs.sum(1), 1.0) and (probs >= 0).all()
    gt = _ground_truth(work)
    assert table.column(P.SAMPLE_ID).to_pylist() == gt.column(vs.SAMPLE_ID).to_pylist()
    origin = np.column_stack([gt.column(vs.ORIGIN_X_M).to_numpy(), gt.column(vs.ORIGIN_Y_M).to_numpy()])
    theta = gt.column(vs.THETA_RAD).to_numpy()
    local = world_to_sample_frames(goals, origin, theta)
    assert np.abs(local).max() < 200 and np.linalg.norm(origin, axis=1).min() > 200  # near the agent, city frame
    if selector == "nms":  # NMS picks candidates: back in the sample frame they sit exactly on the lattice
        assert np.abs(local - np.round(local)).max() < 1e-6
    # rotated back by hand (c dx - s dy, s dx + c dy), NMS goals are goal candidates of their own sample and the
    # optimiser's lie among them: a wrong rotation or a sample mix-up puts them elsewhere
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    dx, dy = goals[..., 0] - origin[:, :1], goals[..., 1] - origin[:, 1:]
    by_hand = np.stack([c * dx - s * dy, s * dx + c * dy], axis=-1)
    np.testing.assert_allclose(by_hand, local, atol=1e-6)
    if selector != "setpred":
        cands = read_table(WorkDir(work).goals, columns=["sample_id", "goals"]).sort_by("sample_id")
        for b, cand in enumerate(cands.column("goals").to_pylist()):
            d = np.hypot(*(np.asarray(cand)[None] - by_hand[b][:, None]).transpose(2, 0, 1)).min(axis=1)
            assert d.max() < (1e-4 if selector == "nms" else 1.5)
    report = evaluate(WorkDir(work).vectors, out)
    assert report["num_predicted"] == 16 and np.isfinite(report["k6"]["minFDE"])


def test_batch_size_one_gives_the_batched_predictions(work: Path, runs: dict[str, Path], tmp_path: Path) -> None:
    one, many = tmp_path / "one.parquet", tmp_path / "many.parquet"
    predict(work, runs["setpred"], one, PredictConfig(Selector("setpred"), batch_size=1, device="cpu"))
    predict(work, runs["setpred"], many, PredictConfig(Selector("setpred"), batch_size=16, device="cpu"))
    a, b = pq.read_table(one), pq.read_table(many)
    assert a.column(P.SAMPLE_ID).to_pylist() == b.column(P.SAMPLE_ID).to_pylist()
    assert np.allclose(P.padded_trajectories(a[P.TRAJECTORIES]), P.padded_trajectories(b[P.TRAJECTORIES]), atol=1e-3)
    assert np.allclose(P.padded_vectors(a[P.PROBABILITIES]), P.padded_vectors(b[P.PROBABILITIES]), atol=1e-5)


def test_worker_processes_and_dask_give_the_in_process_predictions(
    work: Path, runs: dict[str, Path], tmp_path: Path
) -> None:
    from distributed import LocalCluster

    from dtnt_pipeline.runner.dask_executor import DaskExecutor

    config = PredictConfig(Selector("nms"), batch_size=8, device="cpu")
    reference = tmp_path / "one.parquet"
    predict(work, runs["setpred"], reference, config)
    two = predict(work, runs["setpred"], tmp_path / "two.parquet", config,
                  RunOptions(executor=LocalExecutor(2), workers=2))  # fmt: skip
    assert two.rows == 16
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp://", host="127.0.0.1",
                           dashboard_address=None, local_directory=str(tmp_path / "dask-scratch"))  # fmt: skip
    with cluster:
        predict(work, runs["setpred"], tmp_path / "dask.parquet", config,
                RunOptions(executor=DaskExecutor(cluster.scheduler_address)))  # fmt: skip
    expected = pq.read_table(reference)
    assert pq.read_table(reference).num_rows == 16
    for other in ("two.parquet", "dask.parquet"):
        assert pq.read_table(tmp_path / other).equals(expected), other  # same rows, same (shard) order


def test_predict_runs_on_the_stage_runner(work: Path, runs: dict[str, Path], tmp_path: Path) -> None:
    """One shard per vectors shard in OUT.shards/ (the common runner's manifest, error log and shard records),
    the file assembled from them in the vectors' order; a second run reuses every shard and writes the same file;
    other settings are refused until --overwrite replaces the shards (as every stage does)."""
    out = tmp_path / "p.parquet"
    config = PredictConfig(Selector("nms"), batch_size=8, device="cpu")
    first = predict(work, runs["stage1"], out, config, RunOptions(progress=False))
    vectors = VECTORS.open(WorkDir(work).vectors)
    assert shards_dir(out) == tmp_path / "p.parquet.shards" and first.stage.out_dir == shards_dir(out)
    assert first.stage.num_shards == len(vectors.shards) > 1 and first.stage.num_shards_reused == 0
    manifest = PREDICTION_SHARDS.require(shards_dir(out))
    assert manifest["counts"]["rows"] == first.rows == pq.read_metadata(out).num_rows == 16
    assert manifest["config"]["checkpoint_sha256"] == file_sha256(runs["stage1"])
    assert "device" not in manifest["config"]["predict"]  # execution-only: a run resumes on another device
    order = vectors.read_table([vs.SAMPLE_ID]).column(vs.SAMPLE_ID).to_pylist()
    assert pq.read_table(out).column(P.SAMPLE_ID).to_pylist() == order
    written = pq.read_table(out)
    out.unlink()  # the file is assembled again from the shards
    elsewhere = dataclasses.replace(config, device="auto")  # where it runs is not hashed: the shards are reused
    again = predict(work, runs["stage1"], out, elsewhere, RunOptions(progress=False))
    assert again.stage.num_shards_reused == first.stage.num_shards and pq.read_table(out).equals(written)
    fingerprint = pq.read_schema(out).metadata[FINGERPRINT_KEY].decode()
    assert file_endpoint(out) == "goal" and fingerprint == data_fingerprint(WorkDir(work).vectors)
    other = PredictConfig(make_selector("nms", k=3), batch_size=8, device="cpu")
    with pytest.raises(StageError, match=r"different configuration.*pass --overwrite"):
        predict(work, runs["stage1"], out, other, RunOptions(progress=False))
    replaced = predict(work, runs["stage1"], out, other, RunOptions(overwrite=True, progress=False))
    assert replaced.stage.num_shards_reused == 0
    assert {len(g) for g in pq.read_table(out).column(P.GOALS).to_pylist()} == {3}


def test_jobs_of_a_split_predict_write_their_shards_and_the_last_writes_the_file(
    work: Path, runs: dict[str, Path], tmp_path: Path
) -> None:
    """--shard-index / --num-shards: a job that is not the last writes only its shards (no file, the command
    says how to finish); the last job writes the file, equal to one run's."""
    whole, split = tmp_path / "whole.parquet", tmp_path / "split.parquet"
    config = PredictConfig(Selector("nms"), batch_size=8, device="cpu")
    predict(work, runs["stage1"], whole, config, RunOptions(progress=False))
    code, output = invoke(["predict", "--data", str(work), "--checkpoint", str(runs["stage1"]), "--out", str(split),
                           "--selector", "nms", "--batch-size", "8", "--device", "cpu", "--shard-index", "0",
                           "--num-shards", "2"])  # fmt: skip
    assert code == 0 and "without --shard-index / --num-shards" in output and not split.exists(), output
    last = predict(work, runs["stage1"], split, config, RunOptions(shard_index=1, num_shards=2, progress=False))
    assert last.complete and last.path == split and last.stage.complete and last.rows == last.samples == 16
    assert pq.read_table(split).equals(pq.read_table(whole))


def _without_candidates(table: pa.Table, row: int) -> pa.Table:
    """The goals shard `table` with the goal candidates of row `row` removed (what a sample off every lane has)."""
    rows = table.to_pylist()
    rows[row].update({gs.NUM_GOALS: 0, gs.GOALS: [], gs.GOAL_LANE: [], gs.GOAL_COVER_COUNT: [],
                      gs.GOAL_COVER_LANES: [], gs.GOAL_LABEL: -1, gs.GOAL_LABEL_DIST_M: float("nan")})  # fmt: skip
    return pa.Table.from_pylist(rows, schema=table.schema)


def test_samples_without_goal_candidates_are_warnings_in_the_error_log(
    work: Path, runs: dict[str, Path], tmp_path: Path
) -> None:
    """A sample whose goals row holds no candidate is left out of the file and recorded (kind no_goals, a
    warning: --max-error-rate counts skipped inputs only, so predict exits 0 as before)."""
    data = tmp_path / "data"
    for stage in (VECTORS.name, GOALS.name):
        shutil.copytree(work / stage, data / stage)
    goals_view = GOALS.open(WorkDir(data).goals)
    shard = goals_view.shards[0].path
    table = pq.read_table(shard)
    victim = table.column(gs.SAMPLE_ID)[0].as_py()
    rewrite_shard(shard, _without_candidates(table, 0))
    result = predict(data, runs["stage1"], tmp_path / "p.parquet", PredictConfig(Selector("nms"), device="cpu"))
    assert (result.samples, result.rows, result.skipped) == (16, 15, 1)
    assert victim not in pq.read_table(tmp_path / "p.parquet").column(P.SAMPLE_ID).to_pylist()
    errors = [json.loads(line) for line in (shards_dir(tmp_path / "p.parquet") / ERRORS_FILE).read_text().splitlines()]
    assert [(e["kind"], e["sample_id"], e["skipped"]) for e in errors] == [("no_goals", victim, False)]
    assert result.stage.num_warnings == 1 and result.stage.error_rate == 0.0


def _overfit_completion(work: Path, like: Path, out: Path) -> Path:
    """A stage-1 checkpoint whose completion head fits the first shard's futures (teacher forcing)."""
    config = Stage1Config(hidden=32)
    vectors, goals = read_pair(*open_dataset(work).pairs[0])
    from dtnt_pipeline.model.batch import collate

    batch = collate(vectors, goals, 30, config.layout)
    torch.manual_seed(0)
    model = Stage1Model(config)
    optimizer = torch.optim.Adam(model.parameters(), lr=5e-3)
    for _ in range(150):
        loss = completion_error(model.complete(model.encode(batch), batch.endpoint[:, None])[:, 0], batch).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    meta = read_checkpoint(like)
    meta["model_config"] = {**meta["model_config"], "hidden": 32}
    save_checkpoint(out, {**meta, "state_dict": model.state_dict()})
    return out


def _csv_endpoints(work: Path) -> dict[str, np.ndarray]:
    """sample_id -> the AGENT's last position in the raw Argoverse 1 CSV (world frame, metres)."""
    table = read_table(WorkDir(work).vectors, columns=[vs.SAMPLE_ID, vs.SOURCE_PATH]).to_pydict()
    out = {}
    for sid, path in zip(table[vs.SAMPLE_ID], table[vs.SOURCE_PATH], strict=True):
        frame = pd.read_csv(path)
        agent = frame[frame["OBJECT_TYPE"] == "AGENT"].sort_values("TIMESTAMP")
        out[sid] = agent[["X", "Y"]].to_numpy()[-1]
    return out


def test_perfect_goals_complete_to_the_true_endpoint_in_the_world_frame(
    work: Path, runs: dict[str, Path], tmp_path: Path
) -> None:
    checkpoint = _overfit_completion(work, runs["stage1"], tmp_path / "overfit.pt")
    predictor = Predictor.load(checkpoint, CPU)
    item = next(iter_batches(open_dataset(work), 8, 30, predictor.stage1.config.layout))
    ctx, _ = predictor.heatmaps(item.batch)
    perfect = item.batch.endpoint[:, None].expand(-1, 6, -1).contiguous()
    paths = predictor.complete(ctx, perfect).numpy().astype(np.float64)
    pred = BatchPrediction(item.batch.sample_ids, paths, perfect.numpy().astype(np.float64), np.full((8, 6), 1 / 6))
    world = to_world_frame(pred, item.frames)
    truth = _csv_endpoints(work)
    for b, sid in enumerate(world.sample_ids):
        assert np.linalg.norm(world.goals[b, 0] - truth[sid]) < 1e-3  # the normalised frame round trip
        assert np.linalg.norm(world.trajectories[b, 0, -1] - truth[sid]) < 2.0  # the completion lands there


def test_goal_probabilities_explained_mass_and_nms() -> None:
    goals = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [10.0, 0.0], [30.0, 0.0]]])
    probs = torch.tensor([[0.3, 0.3, 0.3, 0.1]])
    heat = HeatmapBatch.from_padded(["a"], goals, probs, torch.ones(1, 4, dtype=torch.bool))
    mass = explained_mass(heat, torch.tensor([[[0.5, 0.0], [10.0, 1.0], [50.0, 0.0]]]), 2.0)
    assert torch.allclose(mass, torch.tensor([[2 / 3, 1 / 3, 0.0]]))
    nothing = explained_mass(heat, torch.tensor([[[90.0, 0.0], [99.0, 0.0]]]), 2.0)
    assert torch.allclose(nothing, torch.tensor([[0.5, 0.5]]))
    chosen, p = select_nms(heat, make_selector("nms", k=3, nms_threshold_m=2.0))
    assert chosen[0].tolist() == [[0.0, 0.0], [10.0, 0.0], [30.0, 0.0]]
    assert torch.allclose(p, torch.tensor([[3 / 7, 3 / 7, 1 / 7]]))
    few, p_few = select_nms(heat, make_selector("nms", k=6, nms_threshold_m=2.0))
    assert few.shape == (1, 6, 2) and torch.allclose(p_few.sum(1), torch.ones(1)) and float(p_few[0, 5]) == 0.0


def test_selector_and_dataset_mismatches_are_stage_errors(work: Path, runs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "p.parquet"
    with pytest.raises(StageError, match="needs a set-predictor checkpoint"):
        predict(work, runs["stage1"], out, PredictConfig(Selector("setpred"), device="cpu"))
    with pytest.raises(StageError, match="K=6"):
        predict(work, runs["setpred"], out, PredictConfig(make_selector("setpred", k=3), device="cpu"))
    short = read_checkpoint(runs["stage1"])
    short["model_config"] = {**short["model_config"], "future_steps": 10}
    short["state_dict"] = Stage1Model(Stage1Config(hidden=16, future_steps=10)).state_dict()
    save_checkpoint(tmp_path / "short.pt", short)
    with pytest.raises(StageError, match="futures of 30 steps"):
        predict(work, tmp_path / "short.pt", out, PredictConfig(Selector("nms"), device="cpu"))
    with pytest.raises(StageError, match="vectors"):
        predict(tmp_path, runs["stage1"], out, PredictConfig(Selector("nms"), device="cpu"))
    with pytest.raises(StageError, match="checkpoint"):
        predict(work, WorkDir(work).vectors / "_manifest.json", out, PredictConfig(Selector("nms"), device="cpu"))
    assert not out.exists()


def _truth_file(work: Path, path: Path) -> Path:
    """A truth.parquet (scenario_id, future_endpoints world) around each sample's true endpoint."""
    table = read_table(WorkDir(work).vectors).to_pydict()
    rng = np.random.default_rng(0)
    rows = []
    for sid, scenario, path_csv in zip(table[vs.SAMPLE_ID], table[vs.SCENARIO_ID], table[vs.SOURCE_PATH], strict=True):
        del sid
        frame = pd.read_csv(path_csv)
        agent = frame[frame["OBJECT_TYPE"] == "AGENT"].sort_values("TIMESTAMP")[["X", "Y"]].to_numpy()
        rows.append((scenario, (agent[-1] + rng.normal(0, 1.5, (20, 2))).tolist(), agent[19].tolist()))  # now: 2 s
    columns = {"scenario_id": [r[0] for r in rows], "future_endpoints": [r[1] for r in rows],
               "target_now": [r[2] for r in rows]}  # fmt: skip
    pq.write_table(pa.table(columns), path)
    return path


def test_ablation_writes_the_table(work: Path, runs: dict[str, Path], tmp_path: Path) -> None:
    truth = _truth_file(work, tmp_path / "truth.parquet")
    config = AblationConfig(
        nms_thresholds_m=(1.0, 2.0, 3.0),
        budget=Budget(time_ms=None, max_evals=100),
        batch_size=16,
        device="cpu",
    )
    payload = run_ablation(work, runs["setpred"], tmp_path / "abl", config, truth)
    methods = [r["method"] for r in payload["rows"]]
    assert methods == ["NMS (threshold best for minFDE)", "NMS (threshold best for MR)",
                       "optimisation (minFDE objective)", "optimisation (MR objective)",
                       "optimisation (MR objective, online budget: 6,000 evaluations)",
                       "goal set predictor (online)",
                       "goal set predictor (online), heads chosen on the heatmap",
                       "goal set predictor (online), heads chosen on the heatmap, as the start of the optimiser's "
                       "local search"]  # fmt: skip
    assert len(payload["sweep"]) == 9
    best_nms = min((r for r in payload["sweep"] if r["name"] == "nms"), key=lambda r: r["k6"]["minFDE"])
    assert payload["rows"][0]["minFDE"] == best_nms["k6"]["minFDE"]
    for row in payload["rows"]:
        assert {"minADE", "minFDE", "MR", "expected_MR", "expected_minFDE", "ms_per_sample"} <= set(row)
    text = (tmp_path / "abl" / "ablation.md").read_text()
    assert "| goal set predictor (online) | setpred |" in text and "E[MR]" in text
    assert json.loads((tmp_path / "abl" / "ablation.json").read_text())["rows"][5]["selector"] == "setpred"
    assert (
        json.loads((tmp_path / "abl" / "ablation.json").read_text())["rows"][6]["selector"] == "setpred(heads: heatmap)"
    )
    written = sorted(WorkDir(tmp_path / "abl").predictions.glob("*.parquet"))
    names = {p.name for p in written}
    assert len(written) == 9 and {"setpred-refined.parquet", "optimize-mr1-evals6000.parquet"} <= names
    # each carries the fingerprint of the data it was made from, as `dtnt predict` writes it (no warning)
    assert {file_fingerprint(p) for p in written} == {data_fingerprint(WorkDir(work).vectors)}
    # both endpoints (issue 25): every selector also ending at the completion's own point, scored in two columns
    raw = sorted((WorkDir(tmp_path / "abl").predictions / "raw_endpoint").glob("*.parquet"))
    assert [p.name for p in raw] == [p.name for p in written]
    assert {file_endpoint(p) for p in written} == {"goal"} and {file_endpoint(p) for p in raw} == {"raw"}
    assert "| MR (raw endpoint) | minFDE (raw endpoint) |" in text
    setpred_row = payload["rows"][5]
    for suffix, files in (("", written), ("_raw_endpoint", raw)):
        scored = evaluate(WorkDir(work).vectors, next(p for p in files if p.name == "setpred.parquet"))["k6"]
        assert (setpred_row["MR" + suffix], setpred_row["minFDE" + suffix]) == (scored["MR"], scored["minFDE"])


def test_cli_end_to_end(work: Path, tmp_path: Path) -> None:
    data = tmp_path / "data"
    for stage in (VECTORS.name, GOALS.name):
        shutil.copytree(work / stage, data / stage)
    code, output = invoke(["train-stage1", "--data", str(data), "--out", str(tmp_path / "s1"), "--epochs", "1",
                           "--batch-size", "8", "--hidden", "16", "--device", "cpu"])  # fmt: skip
    assert code == 0, output
    stage1 = str(tmp_path / "s1" / "model.pt")
    code, output = invoke(["pseudo-label", "--data", str(data), "--checkpoint", stage1, "--max-evals", "100",
                           "--k", "4", "--mr-weight", "0.5", "--device", "cpu"])  # fmt: skip
    assert code == 0, output
    _check_pseudo_labels(data, k=4, mr_weight=0.5, threshold=2.0)
    code, output = invoke(["train-setpred", "--data", str(data), "--checkpoint", stage1, "--out", str(tmp_path / "s2"),
                           "--epochs", "1", "--batch-size", "8", "--hidden", "16", "--heads", "3", "--k", "4",
                           "--mr-weight", "0.5", "--label-source", "offline", "--val-data", str(data),
                           "--device", "cpu"])  # fmt: skip
    assert code == 0, output
    assert read_setpred_checkpoint(tmp_path / "s2" / "model.pt")["train_config"]["objective"]["mr_weight"] == 0.5
    assert "epoch 1:" in output and "val E[MR]" in output and "offline optimum" in output
    assert (tmp_path / "s2" / "loss_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code, output = invoke(["train-setpred", "--data", str(data), "--checkpoint", str(tmp_path / "other.pt"),
                           "--out", str(tmp_path / "s3"), "--device", "cpu"])  # fmt: skip
    assert code == 1 and "error: --checkpoint" in output
    predictions = tmp_path / "predictions.parquet"
    code, output = invoke(["predict", "--data", str(data), "--checkpoint", str(tmp_path / "s2" / "model.pt"),
                           "--out", str(predictions), "--device", "cpu", "--workers", "2"])  # fmt: skip
    assert code == 0, output
    assert "16 predictions (setpred) for 16 samples" in output
    assert {len(t) for t in pq.read_table(predictions).column(P.TRAJECTORIES).to_pylist()} == {4}
    for args, k in ((["--selector", "nms", "--k", "2", "--nms-threshold-m", "4"], 2),
                    (["--selector", "optimize", "--k", "3", "--mr-weight", "0", "--time-ms", "5"], 3)):  # fmt: skip
        code, output = invoke(["predict", "--data", str(data), "--checkpoint", stage1, "--out",
                               str(tmp_path / "other.parquet"), "--device", "cpu", "--overwrite", *args])  # fmt: skip
        assert code == 0, output
        goals = P.padded_vectors(pq.read_table(tmp_path / "other.parquet").column(P.GOALS), 2)
        assert goals.shape[1:] == (k, 2) and np.isfinite(goals).all()
        if k == 2:  # NMS at 4 m: the two goals of every sample are at least 4 m apart
            assert (np.hypot(*(goals[:, 0] - goals[:, 1]).T) >= 4.0 - 1e-4).all()
    # --max-evals: the optimiser on an evaluation budget, no time limit: the same file twice, whatever the load
    runs = []
    for name in ("a.parquet", "b.parquet"):
        code, output = invoke(["predict", "--data", str(data), "--checkpoint", stage1, "--out", str(tmp_path / name),
                               "--device", "cpu", "--selector", "optimize", "--k", "3",
                               "--max-evals", "300"])  # fmt: skip
        assert code == 0, output
        runs.append(pq.read_table(tmp_path / name).column(P.GOALS).to_pylist())
    assert runs[0] == runs[1]
    code, output = invoke(["evaluate", "--data", str(data), "--predictions", str(predictions)])
    assert code == 0 and json.loads(output)["num_predicted"] == 16
    code, output = invoke(["predict", "--data", str(data), "--checkpoint", str(tmp_path / "s1" / "model.pt"),
                           "--out", str(predictions), "--device", "cpu"])  # fmt: skip
    assert code == 1 and "error: --selector setpred needs a set-predictor checkpoint" in output
    code, output = invoke(["ablation", "--data", str(data), "--checkpoint", str(tmp_path / "s2" / "model.pt"),
                           "--out", str(tmp_path / "abl"), "--time-ms", "2", "--nms-thresholds-m", "2",
                           "--device", "cpu"])  # fmt: skip
    assert code == 0, output
    assert "goal set predictor (online)" in (tmp_path / "abl" / "ablation.md").read_text()


def _check_pseudo_labels(data: Path, *, k: int, mr_weight: float, threshold: float) -> None:
    """Every pseudo-label has k goals and reports its brute-force expected errors on its whole heatmap (the mass
    the cut-off drops and what the heatmaps stage did not store counted as missed)."""
    heat = {r[H.SAMPLE_ID]: r for r in read_table(WorkDir(data).heatmaps).to_pylist()}
    labels = read_table(WorkDir(data).pseudo_labels).to_pylist()
    assert len(labels) == len(heat)
    for row in labels:
        goals = np.asarray(row[PL.GOALS], dtype=np.float64)
        assert goals.shape == (k, 2) and row[PL.MR_WEIGHT] == mr_weight
        cells = np.asarray(heat[row[PL.SAMPLE_ID]][H.GOALS], dtype=np.float64)
        stored = np.asarray(heat[row[PL.SAMPLE_ID]][H.PROBS], dtype=np.float64)
        probs = stored / stored.sum()
        # kept: >= 1e-3 (1 m cells), and the most probable until 99% of the mass
        keep = probs >= 1e-3
        order = sorted(range(len(probs)), key=lambda i: (-probs[i], i))
        mass = 0.0
        for i in order:
            keep[i], mass = True, mass + probs[i]
            if mass >= 0.99:
                break
        offsets = np.array([(a, b) for a in (-1 / 3, 0, 1 / 3) for b in (-1 / 3, 0, 1 / 3)])

        def dist(cells_kept: np.ndarray, offsets: np.ndarray = offsets, goals: np.ndarray = goals) -> np.ndarray:
            points = (cells_kept[:, None] + offsets[None]).reshape(-1, 2)
            return np.hypot(*(points[:, None] - goals[None]).transpose(2, 0, 1)).min(axis=1)

        kept = probs[keep].sum()
        weights = np.repeat(probs[keep], 9) / (9 * kept)
        d = dist(cells[keep])
        dropped_fde = float(np.repeat(probs[~keep], 9) / 9 @ dist(cells[~keep])) if (~keep).any() else 0.0
        s_mass = min(1.0, stored.sum())  # never stored by the heatmaps stage: missed too
        miss = (1 - s_mass) + s_mass * ((1 - kept) + kept * float(weights @ (d > threshold)))
        fde = kept * float(weights @ d) + dropped_fde
        assert row[PL.EXPECTED_MISS_RATE] == pytest.approx(miss, abs=1e-6)
        assert row[PL.EXPECTED_FDE_M] == pytest.approx(fde, rel=1e-5)
        assert row[PL.EXPECTED_COST] == pytest.approx(mr_weight * miss + (1 - mr_weight) * fde, rel=1e-5, abs=1e-6)


def test_pseudo_label_cli_miss_threshold(work: Path, runs: dict[str, Path], tmp_path: Path) -> None:
    data = tmp_path / "data"
    for stage in (VECTORS.name, GOALS.name):
        shutil.copytree(work / stage, data / stage)
    code, output = invoke(["pseudo-label", "--data", str(data), "--checkpoint", str(runs["stage1"]),
                           "--max-evals", "200", "--k", "2", "--mr-weight", "1", "--miss-threshold-m", "3.5",
                           "--device", "cpu"])  # fmt: skip
    assert code == 0, output
    _check_pseudo_labels(data, k=2, mr_weight=1.0, threshold=3.5)


def test_train_setpred_refuses_heatmaps_of_another_stage1(work: Path, runs: dict[str, Path], tmp_path: Path) -> None:
    other = tmp_path / "other.pt"
    save_checkpoint(other, {**read_checkpoint(runs["stage1"]), "epoch": 99})
    with pytest.raises(StageError, match="another stage-1 checkpoint"):
        train_setpred(work, other, tmp_path / "run", SetpredTrainConfig(epochs=1, device="cpu"), SETPRED)


def test_the_heatmap_filter_keeps_the_mass_of_a_diffuse_heatmap() -> None:
    """The predictor's heatmap filter (`build_heatmaps`, the heatmaps stage's) against a brute force (the
    cut-off, and the most probable first, ties by index, until 99.9% of the mass): a flat row of 1e-6 each,
    where the 1e-5 threshold keeps nothing, keeps 99.9% of its mass; zero-probability candidates (lanes
    filtered out) are never kept; the cells keep their candidates' order and sample."""
    from dtnt_pipeline.dataset.stage1_heatmaps import build_heatmaps

    rng = np.random.default_rng(2)
    rows = [rng.exponential(1.0, 50) ** 4, np.full(50, 1e-6), np.r_[rng.random(20), np.zeros(30)]]
    rows = [rows[0] / rows[0].sum(), rows[1], rows[2] / rows[2].sum()]
    goals = torch.from_numpy(rng.normal(size=(150, 2)).astype(np.float32))
    batch = SimpleNamespace(sample_ids=["a", "b", "c"], goals=goals, goal_offsets=torch.tensor([0, 50, 100, 150]))
    heat = build_heatmaps(batch, torch.from_numpy(np.concatenate(rows).astype(np.float32)), 1e-5)
    for b, row in enumerate(rows):
        row = row.astype(np.float32).astype(np.float64)
        want, mass = {i for i in range(len(row)) if row[i] >= 1e-5}, 0.0
        for i in sorted(range(len(row)), key=lambda i: (-row[i], i)):
            if row[i] <= 0 or mass >= 0.999 * row.sum():
                break
            want.add(i)
            mass += row[i]
        kept = sorted(want)
        got_goals, got_probs = heat.heatmap(b)
        np.testing.assert_array_equal(got_goals, goals.numpy()[50 * b + np.array(kept)])
        np.testing.assert_array_equal(got_probs, row[kept])
    assert len(heat.heatmap(1).probs) == 50 and len(heat.heatmap(2).probs) <= 20
