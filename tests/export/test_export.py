"""dtnt export: each format parsed back independently and compared value by value in world coordinates.

Real samples: the Argoverse 2 scenario and the Waymo record, cut to their observed part the way the test
split ships them (AV2: timesteps 0-49; Waymo: 11 states per track), so the export's test-split check passes;
generated data (`dtnt synth`) for the validation split. The Waymo file is read with a protobuf descriptor
written here from the official motion_submission.proto field numbers, not with the exporter's classes.
"""

from __future__ import annotations

import shutil
import tarfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.evaluate import load_ground_truth
from dtnt_pipeline.export import ExportConfig, export
from dtnt_pipeline.export.waymo import WaymoHeader
from dtnt_pipeline.raw import waymo_proto as raw_proto
from dtnt_pipeline.raw.tfrecord import iter_tfrecord, write_tfrecord
from dtnt_pipeline.runner.fingerprint import data_fingerprint, with_fingerprint
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.schemas.predictions import predictions_table
from dtnt_pipeline.synth.run import SynthConfig, run_synth
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.support import invoke

HEADER = WaymoHeader(account_name="someone@example.org", unique_method_name="dtnt-test", authors=("A", "B"),
                     affiliation="Somewhere")  # fmt: skip
AV2_TYPES = {
    "scenario_id": pa.string(),
    "track_id": pa.string(),
    "probability": pa.float64(),
    "predicted_trajectory_x": pa.list_(pa.float64()),
    "predicted_trajectory_y": pa.list_(pa.float64()),
}


# ------------------------------------------------------------------------------------------------ fixtures


def _preprocess(fmt: str, inputs: list[Path], out: Path, map_dir: Path | None = None) -> Path:
    config = PreprocessConfig(fmt, tuple(str(p) for p in inputs), None if map_dir is None else str(map_dir))
    run_preprocess(config, out, RunOptions(progress=False))
    return out


@pytest.fixture(scope="module")
def av2_test_work(av2_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The real Argoverse 2 scenario as the test split has it: timesteps 0-49 only."""
    src = next(p for p in av2_dir.iterdir() if p.is_dir())
    raw = tmp_path_factory.mktemp("av2_test_raw") / src.name
    raw.mkdir()
    for f in src.glob("log_map_archive_*.json"):
        shutil.copy(f, raw / f.name)
    table = pq.read_table(next(src.glob("scenario_*.parquet")))
    table = table.filter(pc.less(table.column("timestep"), 50))
    if "num_timestamps" in table.column_names:
        i = table.column_names.index("num_timestamps")
        table = table.set_column(i, "num_timestamps", pa.array([50] * len(table), table.schema.field(i).type))
    if "end_timestamp" in table.column_names:  # the 50 steps span 4.9 s (checked by raw.time_base)
        i = table.column_names.index("end_timestamp")
        end = pc.add(table.column("start_timestamp"), pa.scalar(4.9e9, table.schema.field(i).type))
        table = table.set_column(i, "end_timestamp", end.cast(table.schema.field(i).type))
    pq.write_table(table, raw / f"scenario_{src.name}.parquet")
    return _preprocess("argoverse2", [raw.parent], tmp_path_factory.mktemp("av2_test_work"))


@pytest.fixture(scope="module")
def waymo_test_record(waymo_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The real Waymo record with every track cut to its 11 observed states (the test split's form)."""
    payload = next(iter(iter_tfrecord(waymo_file))).data
    scenario = raw_proto.decode_scenario(payload)
    for track in scenario.tracks:
        del track.states[11:]
    del scenario.timestamps_seconds[11:]
    path = tmp_path_factory.mktemp("waymo_test_raw") / "test.tfrecord"
    write_tfrecord(path, [raw_proto.encode_scenario(scenario)])
    return path


@pytest.fixture(scope="module")
def waymo_test_work(waymo_test_record: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _preprocess("waymo", [waymo_test_record], tmp_path_factory.mktemp("waymo_test_work"))


@pytest.fixture(scope="module")
def synth_work(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Generated scenarios of each format (with futures: a validation split), preprocessed."""
    out: dict[str, Path] = {}
    for fmt in ("argoverse2", "waymo", "argoverse1"):
        raw = tmp_path_factory.mktemp(f"synth_{fmt}")
        run_synth(SynthConfig(format=fmt, num_scenarios=3, out_dir=str(raw), seed=11, num_futures=4))
        work = tmp_path_factory.mktemp(f"synth_work_{fmt}")
        if fmt == "argoverse1":
            out[fmt] = _preprocess(fmt, [raw / "data"], work, raw / "map_files")
        else:
            out[fmt] = _preprocess(fmt, [raw], work)
    return out


def _predictions(
    work: Path, steps: int, k: int, path: Path, *, seed: int = 0, probs: np.ndarray | None = None
) -> dict[str, Any]:
    """Random world-frame predictions (K, steps, 2) per sample around its last observed position."""
    gt = load_ground_truth(WorkDir(work).vectors)
    rng = np.random.default_rng(seed)
    n = len(gt.sample_ids)
    trajectories = [
        to_world(np.cumsum(rng.normal(0.0, 1.0, (k, steps, 2)), axis=1), *gt.origin_m[b], gt.theta_rad[b])
        for b in range(n)
    ]
    p = rng.random((n, k)) + 0.1 if probs is None else np.broadcast_to(probs, (n, k))
    p = p / p.sum(axis=1, keepdims=True) if probs is None else p
    goals = [t[:, -1] for t in trajectories]
    table = predictions_table(list(gt.sample_ids), list(gt.scenario_ids), ["ignored"] * n, trajectories, list(p),
                              goals, "test")  # fmt: skip
    pq.write_table(table, path)
    return {"sample_ids": list(gt.sample_ids), "trajectories": trajectories, "probs": np.asarray(p)}


def _run(work: Path, preds: Path, fmt: str, out: Path, split: str = "test") -> Any:
    return export(ExportConfig(WorkDir(work).vectors, preds, fmt, out, split, HEADER))


def _vectors(work: Path) -> pa.Table:
    return read_table(WorkDir(work).vectors, columns=["sample_id", "scenario_id", "target_track_id", "source_path"])


# ------------------------------------------------------------------------------------------------ Argoverse 2


def _check_av2(table: pa.Table, work: Path, made: dict[str, Any]) -> None:
    assert {f.name: f.type for f in table.schema} == AV2_TYPES
    samples = _vectors(work).to_pylist()
    k = made["probs"].shape[1]
    assert table.num_rows == len(samples) * k
    rows = table.to_pylist()
    for sample in samples:
        mine = [r for r in rows if r["scenario_id"] == sample["scenario_id"]]
        assert [r["track_id"] for r in mine] == [sample["target_track_id"]] * k
        i = made["sample_ids"].index(sample["sample_id"])
        for j, r in enumerate(mine):
            assert r["probability"] == pytest.approx(made["probs"][i, j], abs=1e-12)
            assert np.array_equal(r["predicted_trajectory_x"], made["trajectories"][i][j, :, 0])
            assert np.array_equal(r["predicted_trajectory_y"], made["trajectories"][i][j, :, 1])
        assert sum(r["probability"] for r in mine) == pytest.approx(1.0)


def test_argoverse2_real_test_scenario(av2_test_work: Path, av2_dir: Path, tmp_path: Path) -> None:
    made = _predictions(av2_test_work, 60, 6, tmp_path / "p.parquet")
    result = _run(av2_test_work, tmp_path / "p.parquet", "argoverse2", tmp_path / "sub.parquet")
    assert result.num_samples == 1 and result.warnings == []
    table = pq.read_table(tmp_path / "sub.parquet")
    _check_av2(table, av2_test_work, made)
    # the ids are those of the raw file: its scenario_id and focal_track_id columns
    raw = pq.read_table(next(next(p for p in av2_dir.iterdir() if p.is_dir()).glob("scenario_*.parquet")))
    assert set(table.column("scenario_id").to_pylist()) == set(raw.column("scenario_id").to_pylist())
    assert set(table.column("track_id").to_pylist()) == set(raw.column("focal_track_id").to_pylist())


def test_argoverse2_synthetic_validation_split(synth_work: dict[str, Path], tmp_path: Path) -> None:
    work = synth_work["argoverse2"]
    made = _predictions(work, 60, 4, tmp_path / "p.parquet", seed=3)
    with pytest.raises(StageError, match="ground-truth future"):
        _run(work, tmp_path / "p.parquet", "argoverse2", tmp_path / "sub.parquet")
    _run(work, tmp_path / "p.parquet", "argoverse2", tmp_path / "sub.parquet", split="validation")
    _check_av2(pq.read_table(tmp_path / "sub.parquet"), work, made)


def test_probabilities_are_normalised_with_a_warning(av2_test_work: Path, tmp_path: Path) -> None:
    made = _predictions(av2_test_work, 60, 3, tmp_path / "p.parquet", probs=np.array([2.0, 1.0, 1.0]))
    result = _run(av2_test_work, tmp_path / "p.parquet", "argoverse2", tmp_path / "sub.parquet")
    assert len(result.warnings) == 1 and "normalised" in result.warnings[0]
    probs = pq.read_table(tmp_path / "sub.parquet").column("probability").to_pylist()
    assert probs == pytest.approx([0.5, 0.25, 0.25])
    assert made["probs"][0].tolist() == [2.0, 1.0, 1.0]


@pytest.mark.parametrize(
    ("steps", "k", "probs", "match"),
    [
        (60, 7, None, "K = 7"),
        (59, 6, None, "59 steps"),
        (60, 2, np.array([0.0, 0.0]), "summing to 0"),
        (60, 2, np.array([1.5, -0.5]), "negative"),
    ],
)
def test_refusals(av2_test_work: Path, tmp_path: Path, steps: int, k: int, probs: Any, match: str) -> None:
    _predictions(av2_test_work, steps, k, tmp_path / "p.parquet", probs=probs)
    with pytest.raises(StageError, match=match):
        _run(av2_test_work, tmp_path / "p.parquet", "argoverse2", tmp_path / "sub.parquet")
    assert not (tmp_path / "sub.parquet").exists()


def test_missing_prediction_and_wrong_dataset_are_refused(synth_work: dict[str, Path], tmp_path: Path) -> None:
    work = synth_work["argoverse2"]
    _predictions(work, 60, 6, tmp_path / "p.parquet")
    table = pq.read_table(tmp_path / "p.parquet")
    pq.write_table(table.slice(1), tmp_path / "fewer.parquet")
    with pytest.raises(StageError, match="1 sample\\(s\\) of --data have no prediction"):
        _run(work, tmp_path / "fewer.parquet", "argoverse2", tmp_path / "sub.parquet", "validation")
    with pytest.raises(StageError, match="this format takes waymo data only"):
        _run(work, tmp_path / "p.parquet", "waymo", tmp_path / "sub.tar.gz", "validation")


def test_cli_export_and_refusal(av2_test_work: Path, tmp_path: Path) -> None:
    _predictions(av2_test_work, 60, 6, tmp_path / "p.parquet")
    args = ["export", "--predictions", str(tmp_path / "p.parquet"), "--data", str(av2_test_work)]
    code, text = invoke([*args, "--format", "argoverse2", "--out", str(tmp_path / "s.parquet")])
    assert code == 0, text
    assert "1 targets in 1 scenarios" in text and (tmp_path / "s.parquet").exists()
    code, text = invoke([*args, "--format", "argoverse2", "--out", str(tmp_path / "v.parquet"), "--split",
                         "validation"])  # fmt: skip
    assert code == 1 and "not a validation split" in text


# ------------------------------------------------------------------------------------------------ Waymo


def _official_submission_class() -> Any:
    """MotionChallengeSubmission from the official field numbers (motion_submission.proto), written here."""
    f = descriptor_pb2.FieldDescriptorProto
    proto = descriptor_pb2.FileDescriptorProto(name="test_motion_submission.proto", package="t", syntax="proto2")

    def message(name: str, fields: list[tuple[str, int, int, str, bool]]) -> None:
        m = proto.message_type.add(name=name)
        for field_name, number, kind, type_name, repeated in fields:
            label = f.LABEL_REPEATED if repeated else f.LABEL_OPTIONAL
            added = m.field.add(name=field_name, number=number, type=kind, label=label)
            if type_name:
                added.type_name = type_name

    message("Trajectory", [("center_x", 2, f.TYPE_FLOAT, "", True), ("center_y", 3, f.TYPE_FLOAT, "", True)])
    message("ScoredTrajectory", [("trajectory", 1, f.TYPE_MESSAGE, ".t.Trajectory", False),
                                 ("confidence", 2, f.TYPE_FLOAT, "", False)])  # fmt: skip
    message("SingleObjectPrediction", [("object_id", 1, f.TYPE_INT32, "", False),
                                       ("trajectories", 2, f.TYPE_MESSAGE, ".t.ScoredTrajectory", True)])  # fmt: skip
    message("PredictionSet", [("predictions", 1, f.TYPE_MESSAGE, ".t.SingleObjectPrediction", True)])
    message("ChallengeScenarioPredictions", [
        ("scenario_id", 1, f.TYPE_STRING, "", False),
        ("single_predictions", 2, f.TYPE_MESSAGE, ".t.PredictionSet", False),
    ])  # fmt: skip
    message("MotionChallengeSubmission", [
        ("scenario_predictions", 1, f.TYPE_MESSAGE, ".t.ChallengeScenarioPredictions", True),
        ("submission_type", 2, f.TYPE_INT32, "", False),  # an enum on the wire: a varint
        ("account_name", 3, f.TYPE_STRING, "", False), ("unique_method_name", 4, f.TYPE_STRING, "", False),
        ("authors", 5, f.TYPE_STRING, "", True), ("uses_lidar_data", 9, f.TYPE_BOOL, "", False),
        ("uses_camera_data", 10, f.TYPE_BOOL, "", False),
    ])  # fmt: skip
    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("t.MotionChallengeSubmission"))


def _read_waymo_archive(path: Path) -> list[Any]:
    cls = _official_submission_class()
    shards = []
    with tarfile.open(path, "r:gz") as archive:
        names = sorted(archive.getnames())
        for name in names:
            shard = cls()
            member = archive.extractfile(name)
            assert member is not None
            shard.ParseFromString(member.read())
            shards.append(shard)
    assert names == [f"submission.binproto-{i:05d}-of-{len(names):05d}" for i in range(len(names))]
    return shards


def _check_waymo(shards: list[Any], work: Path, made: dict[str, Any], required: dict[str, list[int]]) -> None:
    samples = _vectors(work).to_pylist()
    seen: dict[str, list[int]] = {}
    index = (np.arange(16) + 1) * 5 - 1  # scenario steps 15, 20, ..., 90 with the current step at 10
    for shard in shards:
        assert shard.account_name == HEADER.account_name and shard.unique_method_name == HEADER.unique_method_name
        assert list(shard.authors) == ["A", "B"] and shard.submission_type == 1
        assert not shard.uses_lidar_data and not shard.uses_camera_data
        for scenario in shard.scenario_predictions:
            for obj in scenario.single_predictions.predictions:
                seen.setdefault(scenario.scenario_id, []).append(obj.object_id)
                sample = next(s for s in samples if s["scenario_id"] == scenario.scenario_id
                              and int(s["target_track_id"]) == obj.object_id)  # fmt: skip
                i = made["sample_ids"].index(sample["sample_id"])
                assert len(obj.trajectories) == made["probs"].shape[1]
                for j, scored in enumerate(obj.trajectories):
                    want = made["trajectories"][i][j, index].astype(np.float32)
                    assert np.array_equal(np.array(scored.trajectory.center_x, np.float32), want[:, 0])
                    assert np.array_equal(np.array(scored.trajectory.center_y, np.float32), want[:, 1])
                    assert scored.confidence == pytest.approx(made["probs"][i, j], rel=1e-6)
    assert {s: sorted(v) for s, v in seen.items()} == {s: sorted(v) for s, v in required.items()}


def _required_ids(record: Path) -> dict[str, list[int]]:
    """scenario_id -> the ids of its tracks_to_predict, read from the raw records."""
    out = {}
    for item in iter_tfrecord(record):
        scenario = raw_proto.decode_scenario(item.data)
        out[scenario.scenario_id] = [scenario.tracks[r.track_index].id for r in scenario.tracks_to_predict]
    return out


def test_waymo_real_test_record(waymo_test_work: Path, waymo_test_record: Path, tmp_path: Path) -> None:
    made = _predictions(waymo_test_work, 80, 6, tmp_path / "p.parquet")
    result = _run(waymo_test_work, tmp_path / "p.parquet", "waymo", tmp_path / "sub.tar.gz")
    assert (result.num_samples, result.num_scenarios) == (3, 1)
    shards = _read_waymo_archive(tmp_path / "sub.tar.gz")
    assert len(shards) == 1
    _check_waymo(shards, waymo_test_work, made, _required_ids(waymo_test_record))


def test_waymo_synthetic_shards(synth_work: dict[str, Path], tmp_path: Path) -> None:
    work = synth_work["waymo"]
    made = _predictions(work, 80, 5, tmp_path / "p.parquet", seed=5)
    config = ExportConfig(WorkDir(work).vectors, tmp_path / "p.parquet", "waymo", tmp_path / "s.tar.gz", "validation",
                          HEADER, scenarios_per_shard=2)  # fmt: skip
    export(config)
    shards = _read_waymo_archive(tmp_path / "s.tar.gz")
    assert [len(s.scenario_predictions) for s in shards] == [2, 1]
    raw = sorted(Path(_vectors(work).column("source_path")[0].as_py()).parent.glob("synthetic.tfrecord-*"))
    required: dict[str, list[int]] = {}
    for f in raw:
        required.update(_required_ids(f))
    _check_waymo(shards, work, made, required)


def test_waymo_needs_account_and_method(waymo_test_work: Path, tmp_path: Path) -> None:
    _predictions(waymo_test_work, 80, 6, tmp_path / "p.parquet")
    config = ExportConfig(WorkDir(waymo_test_work).vectors, tmp_path / "p.parquet", "waymo", tmp_path / "s.tar.gz")
    with pytest.raises(StageError, match="--account-name and --method-name"):
        export(config)
    _predictions(waymo_test_work, 91, 6, tmp_path / "p91.parquet")
    with pytest.raises(StageError, match="91 steps"):
        _run(waymo_test_work, tmp_path / "p91.parquet", "waymo", tmp_path / "s.tar.gz")


def test_waymo_warns_about_empty_authors_and_affiliation(waymo_test_work: Path, tmp_path: Path) -> None:
    _predictions(waymo_test_work, 80, 6, tmp_path / "p.parquet")
    result = _run(waymo_test_work, tmp_path / "p.parquet", "waymo", tmp_path / "s.tar.gz")
    base = result.warnings  # the test record's own warnings (inputs preprocess skipped); HEADER has both fields
    assert not any("Waymo submission" in w for w in base)
    for header, expected in (
        (replace(HEADER, authors=(), affiliation=""), "authors and affiliation are empty"),
        (replace(HEADER, authors=()), "authors is empty"),
        (replace(HEADER, affiliation=""), "affiliation is empty"),
    ):
        config = ExportConfig(WorkDir(waymo_test_work).vectors, tmp_path / "p.parquet", "waymo",
                              tmp_path / "s.tar.gz", waymo_header=header)  # fmt: skip
        warnings = [w for w in export(config).warnings if w not in base]
        assert len(warnings) == 1 and expected in warnings[0] and "submission form needs them" in warnings[0]
        assert ("--author" in warnings[0]) == (not header.authors)
        assert ("--affiliation" in warnings[0]) == (not header.affiliation)
    args = ["export", "--predictions", str(tmp_path / "p.parquet"), "--data", str(waymo_test_work), "--format",
            "waymo", "--out", str(tmp_path / "c.tar.gz"), "--account-name", "a@b.c", "--method-name", "m"]  # fmt: skip
    code, text = invoke(args)
    assert code == 0 and "warning: the Waymo submission's authors and affiliation are empty" in text, text
    assert "set --author and --affiliation (repeat --author for each)" in text
    code, text = invoke([*args, "--author", "A", "--affiliation", "X"])
    assert code == 0 and "Waymo submission's" not in text, text


def test_the_summary_line_names_every_check(waymo_test_work: Path, av2_test_work: Path, tmp_path: Path) -> None:
    _predictions(waymo_test_work, 80, 6, tmp_path / "p.parquet", probs=np.arange(1.0, 7.0))
    code, text = invoke(["export", "--predictions", str(tmp_path / "p.parquet"), "--data", str(waymo_test_work),
                         "--format", "waymo", "--out", str(tmp_path / "w.tar.gz"), "--account-name", "a@b.c",
                         "--method-name", "m", "--author", "A", "--affiliation", "X"])  # fmt: skip
    assert code == 0, text
    summary = next(line for line in text.splitlines() if "waymo submission" in line)
    assert summary.endswith(
        "checked: waymo data, no data fingerprint (matched by sample id), one prediction per target, none for "
        "another sample, test split (targets without a future), as many probabilities as trajectories, "
        "1 <= K <= 6, 80 steps, finite points, points within float32, probabilities finite, >= 0, not all 0 "
        "(3 rows normalised), "
        "account and method name set, int32 object ids, 16 points at 2 Hz"
    ), summary
    _predictions(av2_test_work, 60, 6, tmp_path / "a.parquet")
    code, text = invoke(["export", "--predictions", str(tmp_path / "a.parquet"), "--data", str(av2_test_work),
                         "--format", "argoverse2", "--out", str(tmp_path / "a2.parquet")])  # fmt: skip
    summary = next(line for line in text.splitlines() if "argoverse2 submission" in line)
    assert code == 0 and summary.endswith("60 steps, finite points, points within float32, probabilities finite, "
                                          ">= 0, not all 0, av2 ChallengeSubmission columns"), text  # fmt: skip
    # a file `dtnt predict` wrote (with the data fingerprint) is checked against --data
    table = pq.read_table(tmp_path / "a.parquet")
    schema = with_fingerprint(table.schema, data_fingerprint(WorkDir(av2_test_work).vectors))
    pq.write_table(table.replace_schema_metadata(schema.metadata), tmp_path / "f.parquet")
    code, text = invoke(["export", "--predictions", str(tmp_path / "f.parquet"), "--data", str(av2_test_work),
                         "--format", "argoverse2", "--out", str(tmp_path / "f2.parquet")])  # fmt: skip
    assert code == 0 and "checked: argoverse2 data, predictions made from --data, one prediction" in text, text


# ------------------------------------------------------------------------------------------------ Argoverse 1


def test_argoverse1_h5(av1_source: Path, tmp_path: Path) -> None:
    h5py = pytest.importorskip("h5py")
    work = _preprocess("argoverse1", [av1_source / "forecasting_sample"], tmp_path / "w", av1_source / "map_files")
    made = _predictions(work, 30, 6, tmp_path / "p.parquet")
    _run(work, tmp_path / "p.parquet", "argoverse1", tmp_path / "sub.h5", split="validation")
    with h5py.File(tmp_path / "sub.h5", "r") as handle:
        assert list(handle.keys()) == ["argoverse_forecasting"]
        data = handle["argoverse_forecasting"]
        assert data.compression == "gzip" and data.compression_opts == 9
        rows = data[()]
    assert rows.dtype == np.float64 and rows.shape == (5 * 6 * 30, 4)
    for b, sample in enumerate(_vectors(work).to_pylist()):
        block = rows[b * 180 : (b + 1) * 180]
        assert (block[:, 0] == int(sample["scenario_id"])).all()
        i = made["sample_ids"].index(sample["sample_id"])
        want = made["trajectories"][i].reshape(-1, 2).astype(np.float32).astype(np.float64)
        assert np.array_equal(block[:, 1:3], want)
        assert np.allclose(block[:, 3], np.repeat(made["probs"][i], 30))


def test_argoverse1_without_h5py_says_how_to_install(
    synth_work: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import builtins

    real_import = builtins.__import__

    def no_h5py(name: str, *args: Any, **kwargs: Any) -> Any:
        if name == "h5py":
            raise ImportError("no h5py")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_h5py)
    work = synth_work["argoverse1"]
    _predictions(work, 30, 6, tmp_path / "p.parquet")
    with pytest.raises(StageError, match=r"dtnt-pipeline\[argoverse1\]"):
        _run(work, tmp_path / "p.parquet", "argoverse1", tmp_path / "sub.h5", split="validation")
    assert not (tmp_path / "sub.h5").exists()


def test_inputs_skipped_by_preprocess_are_warned_about(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    (raw / "broken.tfrecord").write_bytes(b"\x01\x02\x03")  # a truncated record: skipped by preprocess
    run_synth(SynthConfig(format="waymo", num_scenarios=1, out_dir=str(tmp_path / "syn"), seed=2, num_futures=2))
    for f in (tmp_path / "syn").glob("synthetic.tfrecord-*"):
        shutil.copy(f, raw / f.name)
    work = tmp_path / "w"
    run_preprocess(PreprocessConfig("waymo", (str(raw),)), work, RunOptions(progress=False))
    _predictions(work, 80, 6, tmp_path / "p.parquet")
    result = _run(work, tmp_path / "p.parquet", "waymo", tmp_path / "s.tar.gz", "validation")
    assert len(result.warnings) == 1 and "1 input(s) were skipped" in result.warnings[0]
    assert "broken.tfrecord" in result.warnings[0]


def test_rows_with_fewer_candidates(synth_work: dict[str, Path], tmp_path: Path) -> None:
    """Rows may hold different K (e.g. NMS finding fewer goals): each exports its own candidates."""
    work = synth_work["waymo"]
    made = _predictions(work, 80, 6, tmp_path / "p.parquet", seed=9)
    ks = [1 + (i % 6) for i in range(len(made["sample_ids"]))]
    trajectories = [t[:k] for t, k in zip(made["trajectories"], ks, strict=True)]
    probs = [np.arange(1.0, k + 1.0) for k in ks]  # not normalised: a warning, then p / sum(p) per row
    ids = made["sample_ids"]
    table = predictions_table(ids, ["-"] * len(ids), ["-"] * len(ids), trajectories, probs,
                              [t[:, -1] for t in trajectories], "test")  # fmt: skip
    pq.write_table(table, tmp_path / "ragged.parquet")
    result = _run(work, tmp_path / "ragged.parquet", "waymo", tmp_path / "s.tar.gz", "validation")
    assert any("normalised" in w for w in result.warnings)
    shards = _read_waymo_archive(tmp_path / "s.tar.gz")
    samples = _vectors(work).to_pylist()
    for scenario in shards[0].scenario_predictions:
        for obj in scenario.single_predictions.predictions:
            sample = next(s for s in samples if s["scenario_id"] == scenario.scenario_id
                          and int(s["target_track_id"]) == obj.object_id)  # fmt: skip
            i = ids.index(sample["sample_id"])
            want = probs[i] / probs[i].sum()
            assert [t.confidence for t in obj.trajectories] == pytest.approx(want.tolist(), rel=1e-6)
            index = (np.arange(16) + 1) * 5 - 1
            for j, scored in enumerate(obj.trajectories):
                assert np.array_equal(np.array(scored.trajectory.center_x, np.float32),
                                      trajectories[i][j, index, 0].astype(np.float32))  # fmt: skip
    _run(synth_work["argoverse2"], _ragged_av2(synth_work["argoverse2"], tmp_path), "argoverse2",
         tmp_path / "s.parquet", "validation")  # fmt: skip
    counts = pq.read_table(tmp_path / "s.parquet").group_by("scenario_id").aggregate([("probability", "count")])
    assert sorted(counts.column("probability_count").to_pylist()) == [1, 2, 3]


def _ragged_av2(work: Path, tmp_path: Path) -> Path:
    made = _predictions(work, 60, 3, tmp_path / "p3.parquet", seed=4)
    ids = made["sample_ids"]
    trajectories = [t[: 1 + i] for i, t in enumerate(made["trajectories"])]
    probs = [np.full(1 + i, 1.0 / (1 + i)) for i in range(len(ids))]
    table = predictions_table(ids, ["-"] * len(ids), ["-"] * len(ids), trajectories, probs,
                              [t[:, -1] for t in trajectories], "test")  # fmt: skip
    pq.write_table(table, tmp_path / "ragged_av2.parquet")
    return tmp_path / "ragged_av2.parquet"


def _with_point(path: Path, row: int, value: float) -> str:
    """Rewrite predictions `path` with one coordinate of row `row`'s first candidate set to `value`; its id."""
    table = pq.read_table(path)
    trajectories = table.column("trajectories").to_pylist()
    trajectories[row][0][3][0] = value
    i = table.column_names.index("trajectories")
    table = table.set_column(i, "trajectories", pa.array(trajectories, table.schema.field(i).type))
    pq.write_table(table, path)
    return str(table.column("sample_id")[row].as_py())


@pytest.mark.parametrize(("fmt", "steps", "suffix"), [("argoverse2", 60, "parquet"), ("waymo", 80, "tar.gz")])
def test_points_beyond_float32_are_refused_naming_the_sample(
    synth_work: dict[str, Path], tmp_path: Path, fmt: str, steps: int, suffix: str
) -> None:
    """1e300 would be inf in a float32 file: refused in one line naming the sample, nothing written; the
    largest float32 itself (3.4028235e38) still fits and is exported."""
    work = synth_work[fmt]
    _predictions(work, steps, 6, tmp_path / "p.parquet")
    sample = _with_point(tmp_path / "p.parquet", 1, 1e300)
    out = tmp_path / f"sub.{suffix}"
    with pytest.raises(StageError, match="float32") as caught:
        _run(work, tmp_path / "p.parquet", fmt, out, "validation")
    assert sample in str(caught.value) and "\n" not in str(caught.value)
    assert not out.exists()
    _with_point(tmp_path / "p.parquet", 1, float(np.finfo(np.float32).max))
    _run(work, tmp_path / "p.parquet", fmt, out, "validation")
    assert out.exists()


def test_argoverse1_refuses_points_beyond_float32(synth_work: dict[str, Path], tmp_path: Path) -> None:
    """The Argoverse 1 h5 (float32 points, as generate_forecasting_h5): the same one-line refusal, exit 1."""
    work = synth_work["argoverse1"]
    _predictions(work, 30, 6, tmp_path / "p.parquet")
    sample = _with_point(tmp_path / "p.parquet", 0, -1e300)
    preds, out = str(tmp_path / "p.parquet"), str(tmp_path / "sub.h5")
    args = ["--format", "argoverse1", "--out", out, "--split", "validation"]
    code, text = invoke(["export", "--data", str(work), "--predictions", preds, *args])
    assert code == 1 and "float32" in text and sample in text and "Traceback" not in text
    assert not (tmp_path / "sub.h5").exists()


def test_preprocess_warnings_are_not_counted_as_skipped_inputs(waymo_test_work: Path, tmp_path: Path) -> None:
    """The real Waymo record: its _errors.jsonl holds warnings only (parts dropped, nothing skipped), and the
    export says nothing about skipped inputs; a skipped record added beside them is counted alone."""
    import json

    errors = WorkDir(waymo_test_work).vectors / "_errors.jsonl"
    records = [json.loads(line) for line in errors.read_text().splitlines() if line.strip()]
    assert records and not any(r["skipped"] for r in records)  # the setting: warnings only
    _predictions(waymo_test_work, 80, 6, tmp_path / "p.parquet")
    result = _run(waymo_test_work, tmp_path / "p.parquet", "waymo", tmp_path / "s.tar.gz")
    assert not any("skipped" in w for w in result.warnings)
    copy = tmp_path / "copy"
    shutil.copytree(waymo_test_work, copy)
    extra = {"stage": "vectors", "path": "x.tfrecord", "kind": "bad_value", "reason": "r", "scenario_id": "S9",
             "sample_id": None, "skipped": True}  # fmt: skip
    with open(WorkDir(copy).vectors / "_errors.jsonl", "a") as handle:
        handle.write(json.dumps(extra) + "\n")
    result = _run(copy, tmp_path / "p.parquet", "waymo", tmp_path / "s2.tar.gz")
    skipped = [w for w in result.warnings if "skipped" in w]
    assert len(skipped) == 1 and skipped[0].startswith("1 input(s) were skipped") and "S9" in skipped[0]
