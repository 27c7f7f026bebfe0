"""Issue 18, "never a silent wrong answer": the corpus of tests/e2e/make_corpus.py through every stage.

Each test fails on the code before the fix: a value cast to inf, a model used on another dataset, predictions
of another work directory, duplicate ids, an off-grid timestamp, one bad Waymo record, a traceback.
"""

from __future__ import annotations

import errno
import itertools
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
import torch

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.evaluate import evaluate
from dtnt_pipeline.export import format_spec
from dtnt_pipeline.export.checks import load_submission
from dtnt_pipeline.goals.run import GoalConfig, run_sample_goals
from dtnt_pipeline.model.inference import read_checkpoint
from dtnt_pipeline.model.stage1_net import Stage1Config
from dtnt_pipeline.predict.run import PredictConfig, predict
from dtnt_pipeline.predict.selectors import Selector
from dtnt_pipeline.pseudolabel.heatmaps import HeatmapConfig, run_heatmaps
from dtnt_pipeline.raw import argoverse1_grid, waymo
from dtnt_pipeline.raw.validate import MAX_SPEED_MPS
from dtnt_pipeline.runner.errors_log import ERRORS_FILE, read_errors
from dtnt_pipeline.runner.fingerprint import FINGERPRINT_KEY, data_fingerprint
from dtnt_pipeline.runner.lock import exclusive
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.schemas import predictions as P
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.synth.run import SynthConfig, run_synth
from dtnt_pipeline.train.checkpoint import checkpoint_path, save_checkpoint
from dtnt_pipeline.train.configs import Stage1TrainConfig
from dtnt_pipeline.train.finite import NonFiniteError
from dtnt_pipeline.train.stage1_trainer import train_stage1
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.viz.run import PlotConfig, plot
from dtnt_pipeline.workdir import WorkDir
from tests.e2e import make_corpus as corpus
from tests.support import av1_work_dir, invoke, poison_first_shard

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = Stage1Config(hidden=16)
QUIET = RunOptions(progress=False)
FAST = Stage1TrainConfig(epochs=1, batch_size=4, device="cpu")
GOOD = ("1", "2", "3")
FLOAT_LISTS = (S.AGENT_VECTORS, S.MAP_VECTORS, S.TIMESTAMPS_S)
SCALARS = (S.ORIGIN_X_M, S.ORIGIN_Y_M, S.THETA_RAD, S.DT_S, S.TARGET_SPEED_MPS)


# ------------------------------------------------------------------------------------------------ helpers
def _av1(inputs: Path, av1_dir: Path, work: Path) -> tuple[pa.Table, list[dict]]:
    config = PreprocessConfig(format="argoverse1", inputs=(str(inputs),), map_dir=str(av1_dir / "map_files"))
    run_preprocess(config, work, QUIET)
    return read_table(WorkDir(work).vectors), read_errors(WorkDir(work).vectors / ERRORS_FILE)


def _run(fmt: str, inputs: Path, work: Path) -> tuple[pa.Table, list[dict]]:
    run_preprocess(PreprocessConfig(format=fmt, inputs=(str(inputs),)), work, QUIET)
    errors = read_errors(WorkDir(work).vectors / ERRORS_FILE)
    try:
        return read_table(WorkDir(work).vectors), errors
    except StageError:  # no shard with rows
        return S.ARROW_SCHEMA.empty_table(), errors


def _good_dir(av1_dir: Path, dest: Path) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    for name in GOOD:
        shutil.copy(av1_dir / "train_like" / f"{name}.csv", dest / f"{name}.csv")
    return dest


def _flat(table: pa.Table, column: str) -> np.ndarray:
    values = table.column(column).combine_chunks()
    while pa.types.is_list(values.type) or pa.types.is_fixed_size_list(values.type):
        values = pc.list_flatten(values)
    return values.to_numpy(zero_copy_only=False).astype(np.float64)


def _assert_all_finite(table: pa.Table) -> None:
    """Every written float finite; the target's trajectory NaN only at invalid steps."""
    for column in (*FLOAT_LISTS, *SCALARS):
        assert np.isfinite(_flat(table, column)).all(), column
    future = _flat(table, S.TARGET_FUTURE).reshape(-1, 2)
    valid = _flat(table, S.TARGET_FUTURE_VALID).astype(bool)
    assert np.isfinite(future[valid]).all()
    assert not np.isinf(_flat(table, S.TARGET_HISTORY)).any()
    assert not np.isinf(_flat(table, S.TARGET_FUTURE_HEADING_RAD)).any()


def _kinds(errors: list[dict], name: str) -> list[tuple[str, bool]]:
    return [(e["kind"], e["skipped"]) for e in errors if Path(e["path"]).name == name or name in e["path"]]


BASELINE_KINDS = {"bad_lane", "bad_polyline"}  # what the real Waymo record already has (lanes with one point)


def _new(errors: list[dict]) -> list[dict]:
    """The records beyond those the unchanged real Waymo record gives."""
    return [e for e in errors if e["kind"] not in BASELINE_KINDS]


def _one_line_error(code: int, output: str, *needles: str) -> None:
    assert code == 1, output
    assert "Traceback" not in output
    lines = [line for line in output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, output
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


# ------------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def av1_work(tmp_path_factory: pytest.TempPathFactory, av1_dir: Path) -> Path:
    """16 real Argoverse 1 samples with goals (shared with the other stage-1 test modules)."""
    return av1_work_dir(tmp_path_factory.getbasetemp(), av1_dir, "av1_16", limit=16)


def _synth_work(base: Path, fmt: str, seed: int) -> Path:
    raw = base / f"synth-{fmt}-{seed}"
    run_synth(SynthConfig(format=fmt, num_scenarios=6, out_dir=str(raw), seed=seed, num_futures=4))
    work = base / f"work-{fmt}-{seed}"
    maps = str(raw / "map_files") if fmt == "argoverse1" else None
    run_preprocess(
        PreprocessConfig(format=fmt, inputs=(str(raw / "data") if maps else str(raw),), map_dir=maps),
        work,
        QUIET,
    )
    run_sample_goals(GoalConfig(), work, QUIET)
    return work


@pytest.fixture(scope="module")
def av2_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1-epoch tiny stage 1 trained on a synthetic Argoverse 2 set."""
    base = tmp_path_factory.mktemp("av2synth")
    train_stage1(_synth_work(base, "argoverse2", 0), base / "run", FAST, TINY)
    return base / "run" / "model.pt"


@pytest.fixture(scope="module")
def av1_synth(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two synthetic Argoverse 1 work directories of the same sample ids (seeds 0 and 1)."""
    base = tmp_path_factory.mktemp("av1synth")
    return {"a": _synth_work(base, "argoverse1", 0), "b": _synth_work(base, "argoverse1", 1)}


@pytest.fixture(scope="module")
def av1_model(av1_work: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1-epoch tiny stage 1 on the Argoverse 1 samples (its run directory)."""
    run = tmp_path_factory.mktemp("av1run") / "run"
    train_stage1(av1_work, run, FAST, TINY)
    return run


# ------------------------------------------------------------------------------------------------ 1. bounds
def test_av1_others_value_of_1e39_is_dropped_not_cast_to_inf(av1_dir: Path, tmp_path: Path) -> None:
    inputs = _good_dir(av1_dir, tmp_path / "in")
    corpus.av1_value(av1_dir.parent, inputs / "4.csv", "OTHERS", "X", 1e39)
    table, errors = _av1(inputs, av1_dir, tmp_path / "work")
    assert sorted(table.column(S.SCENARIO_ID).to_pylist()) == ["1", "2", "3", "4"]
    _assert_all_finite(table)
    assert ("out_of_bounds", False) in _kinds(errors, "4.csv")


def test_av1_agent_glitch_skips_the_sample(av1_dir: Path, tmp_path: Path) -> None:
    inputs = _good_dir(av1_dir, tmp_path / "in")
    corpus.av1_value(av1_dir.parent, inputs / "4.csv", "AGENT", "X", 1e12, step=10)
    table, errors = _av1(inputs, av1_dir, tmp_path / "work")
    assert sorted(table.column(S.SCENARIO_ID).to_pylist()) == list(GOOD)
    assert _kinds(errors, "4.csv") == [("out_of_bounds", True)]
    _assert_all_finite(table)


def test_av1_agent_jump_within_the_map_is_caught_by_speed(av1_dir: Path, tmp_path: Path) -> None:
    frame = corpus.real_av1(av1_dir.parent)
    agent = frame[frame.OBJECT_TYPE == "AGENT"]
    jump = float(agent.X.iloc[12]) + 0.2 * MAX_SPEED_MPS  # 0.1 s steps: twice the speed bound
    corpus.av1_value(av1_dir.parent, tmp_path / "in" / "4.csv", "AGENT", "X", jump, step=12)
    table, errors = _av1(tmp_path / "in", av1_dir, tmp_path / "work")
    assert table.num_rows == 0 if table is not None else True
    assert _kinds(errors, "4.csv") == [("out_of_bounds", True)]
    assert "m/s" in errors[0]["reason"] and "np.float64" not in errors[0]["reason"]


def test_av2_values_of_1e300_and_a_nan_heading(av2_dir: Path, tmp_path: Path) -> None:
    other = corpus.av2_value(av2_dir.parent, tmp_path / "other", "position_x", 1e300, focal=False)
    table, errors = _run("argoverse2", other, tmp_path / "w1")
    assert table.num_rows == 1
    _assert_all_finite(table)
    assert [e["kind"] for e in errors] == ["out_of_bounds"] and not errors[0]["skipped"]
    heading = corpus.av2_value(av2_dir.parent, tmp_path / "heading", "heading", float("nan"), focal=True, step=70)
    table, errors = _run("argoverse2", heading, tmp_path / "w2")
    assert table.num_rows == 0
    assert [(e["kind"], e["skipped"]) for e in errors] == [("out_of_bounds", True)]
    assert "heading" in errors[0]["reason"]


def test_waymo_other_track_at_1e39_is_dropped(waymo_file: Path, tmp_path: Path) -> None:
    def far(scenario: object) -> None:
        targets = {r.track_index for r in scenario.tracks_to_predict}  # type: ignore[attr-defined]
        tracks = scenario.tracks  # type: ignore[attr-defined]
        row = next(i for i in range(len(tracks)) if i not in targets and tracks[i].states[10].valid)
        tracks[row].states[10].center_x = 1e39

    path = corpus.waymo_records(waymo_file.parents[1], tmp_path / "in" / "far.tfrecord", [far])
    table, errors = _run("waymo", path.parent, tmp_path / "work")
    clean, _ = _run("waymo", waymo_file, tmp_path / "clean")
    assert table.num_rows == clean.num_rows > 0
    _assert_all_finite(table)
    assert ("out_of_bounds", False) in [(e["kind"], e["skipped"]) for e in errors]


def test_training_stops_at_a_non_finite_loss_and_writes_nothing(av1_work: Path, tmp_path: Path) -> None:
    work = tmp_path / "work"
    for stage in ("vectors", "goals"):
        shutil.copytree(av1_work / stage, work / stage)
    poisoned = poison_first_shard(work)
    run = tmp_path / "run"
    with pytest.raises(NonFiniteError, match="training stopped in epoch 1") as caught:
        train_stage1(work, run, Stage1TrainConfig(epochs=2, batch_size=4, device="cpu"), TINY)
    assert poisoned in str(caught.value)
    assert not (run / "model.pt").exists() and not checkpoint_path(run, 1).exists()


def test_a_non_finite_checkpoint_is_never_written(tmp_path: Path) -> None:
    path = tmp_path / "model.pt"
    with pytest.raises(NonFiniteError, match="weight w is not finite"):
        save_checkpoint(path, {"state_dict": {"w": torch.tensor([1.0, float("nan")])}})
    assert not path.exists()


def _truth_predictions(work: Path, path: Path, shift_m: float = 0.0, metadata: dict | None = None) -> Path:
    """A predictions file (no fingerprint unless given) from the true futures, world frame, K=1."""
    from dtnt_pipeline.vectors.frame import to_world

    table = read_table(WorkDir(work).vectors).to_pydict()
    trajectories = []
    for i in range(len(table[S.SAMPLE_ID])):
        future = np.nan_to_num(np.asarray(table[S.TARGET_FUTURE][i], dtype=np.float64).reshape(-1, 2))
        world = to_world(future, table[S.ORIGIN_X_M][i], table[S.ORIGIN_Y_M][i], table[S.THETA_RAD][i]) + shift_m
        trajectories.append(world[None])
    out = P.predictions_table(
        table[S.SAMPLE_ID],
        table[S.SCENARIO_ID],
        table[S.TARGET_TRACK_ID],
        trajectories,
        [np.ones(1)] * len(trajectories),
        [t[:, -1] for t in trajectories],
        "nms",
    )
    if metadata:
        out = out.replace_schema_metadata(metadata)
    pq.write_table(out, path)
    return path


def test_evaluate_refuses_non_finite_predictions(av1_work: Path, tmp_path: Path) -> None:
    path = _truth_predictions(av1_work, tmp_path / "p.parquet")
    table = pq.read_table(path)
    trajectories = table.column(P.TRAJECTORIES).to_pylist()
    trajectories[2][0][5][1] = float("nan")
    column = pa.array(trajectories, type=P.ARROW_SCHEMA.field(P.TRAJECTORIES).type)
    pq.write_table(table.set_column(table.schema.get_field_index(P.TRAJECTORIES), P.TRAJECTORIES, column), path)
    sid = table.column(P.SAMPLE_ID)[2].as_py()
    with pytest.raises(StageError, match=f"{sid} has a non-finite trajectory point"):
        evaluate(WorkDir(av1_work).vectors, path)


@pytest.mark.filterwarnings("error::RuntimeWarning")  # nor warns about the empty means on its way
def test_evaluate_never_writes_nan_into_json(av1_work: Path, tmp_path: Path) -> None:
    predictions = _truth_predictions(av1_work, tmp_path / "p.parquet")
    vectors = read_table(WorkDir(av1_work).vectors, columns=[S.SCENARIO_ID, S.ORIGIN_X_M, S.ORIGIN_Y_M])
    scenarios = vectors.column(S.SCENARIO_ID).to_pylist()
    truth = pa.table(
        {
            "scenario_id": scenarios,
            "future_endpoints": pa.array([[] for _ in scenarios], pa.list_(pa.list_(pa.float64(), 2))),
            "target_now": [
                list(xy)
                for xy in zip(*(vectors.column(c).to_pylist() for c in (S.ORIGIN_X_M, S.ORIGIN_Y_M)), strict=True)
            ],
        }
    )
    pq.write_table(truth, tmp_path / "truth.parquet")
    out = tmp_path / "m.json"
    code, output = invoke(
        [
            "evaluate",
            "--data",
            str(av1_work),
            "--predictions",
            str(predictions),
            "--truth",
            str(tmp_path / "truth.parquet"),
            "--out",
            str(out),
        ]
    )
    assert code == 0, output

    def refuse(name: str) -> None:
        raise AssertionError(f"{name} in the JSON")

    report = json.loads(out.read_text(), parse_constant=refuse)
    assert report["k6"]["minFDE"] == pytest.approx(0.0, abs=1e-6)
    assert report["expected"]["k6"]["expected_MR"] is None


# ------------------------------------------------------------------------------------------------ 2. time base
def test_a_model_of_another_dataset_is_refused(av2_model: Path, av1_work: Path, tmp_path: Path) -> None:
    model = av2_model
    recorded = read_checkpoint(model)["time_base"]
    assert recorded == {"dataset": "argoverse2", "num_observed_steps": 50, "dt_s": 0.1, "future_steps": 60}
    with pytest.raises(StageError, match=r"trained on argoverse2, 50 observed \+ 60 future steps of 0\.1 s"):
        predict(av1_work, model, tmp_path / "p.parquet", PredictConfig(Selector("nms"), device="cpu"))
    assert not (tmp_path / "p.parquet").exists()
    work = tmp_path / "work"
    for stage in ("vectors", "goals"):
        shutil.copytree(av1_work / stage, work / stage)
    config = HeatmapConfig(checkpoint=str(model), data_dir=str(work), device="cpu")
    with pytest.raises(StageError, match=r"argoverse1, 20 observed \+ 30 future"):
        run_heatmaps(config, QUIET)


# ------------------------------------------------------------------------------------------------ 3. fingerprint
def test_predictions_of_another_work_directory_are_refused(
    av1_synth: dict[str, Path], av1_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a, b = av1_synth["a"], av1_synth["b"]
    ids_a = set(read_table(WorkDir(a).vectors, columns=[S.SAMPLE_ID]).column(0).to_pylist())
    ids_b = set(read_table(WorkDir(b).vectors, columns=[S.SAMPLE_ID]).column(0).to_pylist())
    assert ids_a == ids_b  # the ids match, so only the fingerprint tells the two apart
    path = tmp_path / "p.parquet"
    predict(a, av1_model / "model.pt", path, PredictConfig(Selector("nms"), device="cpu"))
    stored = pq.ParquetFile(path).schema_arrow.metadata[FINGERPRINT_KEY].decode()
    assert stored == data_fingerprint(WorkDir(a).vectors) != data_fingerprint(WorkDir(b).vectors)
    assert evaluate(WorkDir(a).vectors, path)["num_predicted"] == len(ids_a)
    with pytest.raises(StageError, match="was made from other data"):
        evaluate(WorkDir(b).vectors, path)
    spec = format_spec("argoverse1")
    assert len(load_submission(WorkDir(a).vectors, path, spec, "validation").scenario_ids) == len(ids_a)
    with pytest.raises(StageError, match="was made from other data"):
        load_submission(WorkDir(b).vectors, path, spec, "validation")  # dtnt export
    sid = sorted(ids_a)[0]
    with pytest.raises(StageError, match="was made from other data"):
        plot(PlotConfig(data_dir=b, out=tmp_path / "f.png", sample_id=sid, predictions=(path,)))
    plain = tmp_path / "plain.parquet"
    pq.write_table(pq.read_table(path).replace_schema_metadata(None), plain)
    capsys.readouterr()
    assert evaluate(WorkDir(b).vectors, plain)["num_predicted"] == len(ids_b)
    warned = [line for line in capsys.readouterr().err.splitlines() if "records no data fingerprint" in line]
    assert len(warned) == 1
    assert len(load_submission(WorkDir(b).vectors, plain, spec, "validation").scenario_ids) == len(ids_b)
    assert "records no data fingerprint" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------ 4. duplicates
def test_one_waymo_file_under_two_names_is_read_once(waymo_file: Path, tmp_path: Path) -> None:
    inputs = corpus.copies(waymo_file, tmp_path / "in", ("a.tfrecord", "b.tfrecord"))
    table, errors = _run("waymo", inputs, tmp_path / "work")
    clean, _ = _run("waymo", waymo_file, tmp_path / "clean")
    ids = table.column(S.SAMPLE_ID).to_pylist()
    assert sorted(ids) == sorted(clean.column(S.SAMPLE_ID).to_pylist()) and len(set(ids)) == len(ids)
    duplicates = [e for e in errors if e["kind"] == "duplicate"]
    assert len(duplicates) == 1 and duplicates[0]["path"].endswith("b.tfrecord") and not duplicates[0]["skipped"]


def test_two_scenarios_with_one_id_are_an_error_naming_both(av1_dir: Path, tmp_path: Path) -> None:
    inputs = corpus.av1_same_name_dirs(av1_dir.parent, tmp_path / "in")
    work = tmp_path / "work"
    with pytest.raises(StageError, match="comes from two different scenarios") as caught:
        _av1(inputs, av1_dir, work)
    assert str(inputs / "a" / "1.csv") in str(caught.value) and str(inputs / "b" / "1.csv") in str(caught.value)
    with pytest.raises(StageError, match="unusable"):
        run_sample_goals(GoalConfig(), work, QUIET)


def test_a_repeated_tracks_to_predict_entry_gives_one_sample(waymo_file: Path, tmp_path: Path) -> None:
    path = corpus.waymo_records(waymo_file.parents[1], tmp_path / "in" / "r.tfrecord", [corpus.repeat_first_target])
    table, errors = _run("waymo", path, tmp_path / "work")
    clean, _ = _run("waymo", waymo_file, tmp_path / "clean")
    ids = table.column(S.SAMPLE_ID).to_pylist()
    assert len(ids) == len(set(ids)) == clean.num_rows
    assert [e["kind"] for e in _new(errors)] == ["duplicate"]


# ------------------------------------------------------------------------------------------------ 5. time grid
def test_an_off_grid_row_does_not_move_the_split(av1_dir: Path, tmp_path: Path) -> None:
    clean, _ = _av1(av1_dir / "train_like" / "4.csv", av1_dir, tmp_path / "clean")
    path = corpus.av1_off_grid(av1_dir.parent, tmp_path / "in" / "4.csv")
    table, errors = _av1(path, av1_dir, tmp_path / "work")
    for column in (S.ORIGIN_X_M, S.ORIGIN_Y_M, S.THETA_RAD, S.TARGET_HISTORY, S.TARGET_FUTURE, S.TIMESTAMPS_S):
        assert table.column(column).to_pylist() == clean.column(column).to_pylist(), column
    assert len(table.column(S.TARGET_FUTURE)[0].as_py()) == 30
    assert [(e["kind"], e["skipped"]) for e in errors] == [("off_grid", False)]


def test_per_file_work_is_bounded(av1_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    inputs = _good_dir(av1_dir, tmp_path / "in")
    corpus.av1_many_agent_steps(av1_dir.parent, inputs / "steps.csv", argoverse1_grid.MAX_TIMESTAMPS + 1)
    cells = argoverse1_grid.MAX_GRID_CELLS // 50 + 1
    corpus.av1_many_tracks(av1_dir.parent, inputs / "tracks.csv", cells)
    table, errors = _av1(inputs, av1_dir, tmp_path / "work")
    assert sorted(table.column(S.SCENARIO_ID).to_pylist()) == list(GOOD)
    assert _kinds(errors, "steps.csv") == [("too_large", True)]
    assert _kinds(errors, "tracks.csv") == [("too_large", True)]
    monkeypatch.setattr(argoverse1_grid, "MAX_FILE_BYTES", 1000)
    table, errors = _av1(inputs / "1.csv", av1_dir, tmp_path / "small")
    assert [(e["kind"], "bytes" in e["reason"]) for e in errors] == [("too_large", True)]


# ------------------------------------------------------------------------------------------------ 6. Waymo records
def test_one_bad_waymo_record_skips_only_itself(waymo_file: Path, tmp_path: Path) -> None:
    path = corpus.waymo_records(
        waymo_file.parents[1], tmp_path / "in" / "three.tfrecord", [None, corpus.difficulty(1000), None]
    )
    table, errors = _run("waymo", path, tmp_path / "work")
    scenarios = set(table.column(S.SCENARIO_ID).to_pylist())
    base = corpus.waymo_scenario(waymo_file.parents[1]).scenario_id
    assert scenarios == {f"{base}-0", f"{base}-2"}
    skipped = [e for e in errors if e["skipped"]]
    assert [e["kind"] for e in skipped] == ["bad_value"]
    assert "record 1 at byte offset" in skipped[0]["reason"] and "1000" in skipped[0]["reason"]


def test_an_unexpected_failure_in_one_record_keeps_the_others(
    waymo_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = corpus.waymo_records(waymo_file.parents[1], tmp_path / "three.tfrecord", [None, None, None])
    real = waymo._traffic_controlled_lanes

    def failing(meta: object, columns: object, current: int) -> set[int]:
        if str(meta.scenario_id).endswith("-1"):  # type: ignore[attr-defined]
            raise ZeroDivisionError("injected")
        return real(meta, columns, current)  # type: ignore[arg-type]

    monkeypatch.setattr(waymo, "_traffic_controlled_lanes", failing)
    items = list(waymo.read_waymo(str(path)))
    assert [type(i).__name__ for i in items] == ["Scenario", "InputError", "Scenario"]
    assert items[1].kind == "bad_record" and "record 1 at byte offset" in items[1].message  # type: ignore[union-attr]


def test_an_out_of_range_object_type_is_a_recorded_bad_value(waymo_file: Path, tmp_path: Path) -> None:
    path = corpus.waymo_records(waymo_file.parents[1], tmp_path / "in" / "t.tfrecord", [corpus.object_type(99)])
    table, errors = _run("waymo", path, tmp_path / "work")
    assert table.num_rows > 0
    assert [(e["kind"], e["skipped"]) for e in _new(errors)] == [("bad_value", False)]
    assert "99" in _new(errors)[0]["reason"]


def test_a_gzip_compressed_tfrecord_says_so(waymo_file: Path, tmp_path: Path) -> None:
    path = corpus.gzip_tfrecord(waymo_file.parents[1], tmp_path / "in" / "g.tfrecord")
    _, errors = _run("waymo", path, tmp_path / "work")
    assert [e["kind"] for e in errors] == ["compressed"] and "gunzip" in errors[0]["reason"]


# ------------------------------------------------------------------------------------------------ 7. messages
def test_evaluate_and_plot_give_one_line_for_bad_files(av1_work: Path, tmp_path: Path) -> None:
    text = tmp_path / "p.txt"
    text.write_text("not parquet\n")
    data = ["--data", str(av1_work)]
    _one_line_error(*invoke(["evaluate", *data, "--predictions", str(text)]), str(text), "not a readable Parquet")
    _one_line_error(*invoke(["evaluate", *data, "--predictions", str(tmp_path)]), "is a directory")
    good = _truth_predictions(av1_work, tmp_path / "good.parquet")
    _one_line_error(*invoke(["evaluate", *data, "--predictions", str(good), "--truth", str(text)]), str(text))
    for truth, needle in ((tmp_path, "is a directory"), (tmp_path / "none.parquet", "not found")):
        _one_line_error(*invoke(["evaluate", *data, "--predictions", str(good), "--truth", str(truth)]), needle)
    table = pq.read_table(good)
    pq.write_table(table.drop_columns([P.PROBABILITIES]), tmp_path / "noprob.parquet")
    _one_line_error(
        *invoke(["evaluate", *data, "--predictions", str(tmp_path / "noprob.parquet")]),
        "lacks the column(s) probabilities",
    )
    for name, probs in (("neg", [-0.5]), ("few", [])):
        column = pa.array([probs] * table.num_rows, pa.list_(pa.float64()))
        bad = table.set_column(table.schema.get_field_index(P.PROBABILITIES), P.PROBABILITIES, column)
        pq.write_table(bad, tmp_path / f"{name}.parquet")
        want = "negative or non-finite probability" if name == "neg" else "0 probabilities for 1 trajectories"
        _one_line_error(*invoke(["evaluate", *data, "--predictions", str(tmp_path / f"{name}.parquet")]), want)
    sid = table.column(P.SAMPLE_ID)[0].as_py()
    code, output = invoke(
        ["plot", *data, "--sample-id", sid, "--predictions", str(text), "--out", str(tmp_path / "f.png")]
    )
    _one_line_error(code, output, str(text))


def test_bad_checkpoints_give_one_line(av1_work: Path, av1_model: Path, tmp_path: Path) -> None:
    work = tmp_path / "work"
    for stage in ("vectors", "goals"):
        shutil.copytree(av1_work / stage, work / stage)
    payload = read_checkpoint(av1_model / "model.pt")
    no_state = {k: v for k, v in payload.items() if k != "state_dict"}
    torch.save(no_state, tmp_path / "no_state.pt")
    wrong = {**payload, "state_dict": {k: v[..., :1] for k, v in payload["state_dict"].items()}}
    torch.save(wrong, tmp_path / "wrong.pt")
    for name, want in (("no_state.pt", "has no state_dict"), ("wrong.pt", "does not fit its model")):
        code, output = invoke(
            ["pseudo-label", "--data", str(work), "--checkpoint", str(tmp_path / name), "--max-evals", "50"]
        )
        _one_line_error(code, output, str(tmp_path / name), want)
        code, output = invoke(
            [
                "predict",
                "--data",
                str(work),
                "--checkpoint",
                str(tmp_path / name),
                "--selector",
                "nms",
                "--out",
                str(tmp_path / "p.parquet"),
                "--device",
                "cpu",
            ]
        )
        _one_line_error(code, output, str(tmp_path / name))


def test_a_damaged_epoch_checkpoint_on_resume_gives_one_line(av1_work: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    args = [
        "train-stage1",
        "--data",
        str(av1_work),
        "--out",
        str(run),
        "--epochs",
        "1",
        "--batch-size",
        "4",
        "--hidden",
        "16",
        "--device",
        "cpu",
    ]
    assert invoke(args)[0] == 0
    epoch = checkpoint_path(run, 1)
    epoch.write_bytes(epoch.read_bytes()[:100])
    code, output = invoke([*args[:-6], "--epochs", "2", "--batch-size", "4", "--hidden", "16", "--resume"])
    _one_line_error(code, output, str(epoch), "delete it")


def test_a_full_disk_gives_one_line(
    av1_work: Path, av1_model: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import dtnt_pipeline.predict.run as predict_module
    import dtnt_pipeline.train.checkpoint as checkpoint_module

    def full(path: Path, *args: object, **kwargs: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(predict_module, "open_atomic", full)
    out = tmp_path / "p.parquet"
    code, output = invoke(
        [
            "predict",
            "--data",
            str(av1_work),
            "--checkpoint",
            str(av1_model / "model.pt"),
            "--selector",
            "nms",
            "--out",
            str(out),
            "--device",
            "cpu",
        ]
    )
    _one_line_error(code, output, str(out), "No space left on device", "free some space")
    monkeypatch.setattr(checkpoint_module, "write_bytes_atomic", full)
    code, output = invoke(
        [
            "train-stage1",
            "--data",
            str(av1_work),
            "--out",
            str(tmp_path / "run"),
            "--epochs",
            "1",
            "--hidden",
            "16",
            "--device",
            "cpu",
        ]
    )
    _one_line_error(code, output, "epoch-001.pt", "No space left on device")


def test_resume_over_a_damaged_shard_names_it(av1_dir: Path, tmp_path: Path) -> None:
    inputs = _good_dir(av1_dir, tmp_path / "in")
    work = tmp_path / "work"
    args = [
        "preprocess",
        "--format",
        "argoverse1",
        "--input",
        str(inputs),
        "--map-dir",
        str(av1_dir / "map_files"),
        "--data",
        str(work),
    ]
    assert invoke(args)[0] == 0
    shard = WorkDir(work).vectors / "part-00000.parquet"
    shard.write_bytes(shard.read_bytes()[:200])
    code, output = invoke(args)
    _one_line_error(code, output, str(shard), "--overwrite")
    assert invoke([*args, "--overwrite"])[0] == 0


# ------------------------------------------------------------------------------------------------ extras
def test_a_second_run_on_one_work_directory_is_refused(av1_dir: Path, tmp_path: Path) -> None:
    inputs = _good_dir(av1_dir, tmp_path / "in")
    work = tmp_path / "work"
    with exclusive(WorkDir(work).vectors), pytest.raises(StageError, match=r"another dtnt run \(process \d+\)"):
        _av1(inputs, av1_dir, work)
    table, _ = _av1(inputs, av1_dir, work)  # the lock goes with the run that held it
    assert table.num_rows == len(GOOD)


def test_hostile_files_get_proper_kinds(av1_dir: Path, av2_dir: Path, tmp_path: Path) -> None:
    inputs = _good_dir(av1_dir, tmp_path / "in")
    corpus.av1_utf16(av1_dir.parent, inputs / "utf16.csv")
    (inputs / "folder.csv").mkdir()
    table, errors = _av1(inputs, av1_dir, tmp_path / "work")
    assert sorted(table.column(S.SCENARIO_ID).to_pylist()) == list(GOOD)
    assert [(e["kind"], Path(e["path"]).name) for e in errors] == [("bad_encoding", "utf16.csv")]
    # a broken lane drops that lane alone (a warning, the sample is written); a broken archive skips the scenario
    expected = {"bigint": ("bad_lane", False), "nested": ("undecodable", True), "directory": ("missing_map", True),
                "successors": ("bad_lane", False)}  # fmt: skip
    for how, (kind, skipped) in expected.items():
        scenario = corpus.av2_map_archive(av2_dir.parent, tmp_path / how, how)
        table, errors = _run("argoverse2", scenario, tmp_path / f"work-{how}")
        assert [(e["kind"], e["skipped"]) for e in errors] == [(kind, skipped)], (how, errors)
        assert table.num_rows == (0 if skipped else 1), how
        assert "unexpected" not in errors[0]["reason"]
    assert "successors must be a list of lane ids, not 5" in errors[0]["reason"]


def test_a_second_training_run_on_one_run_directory_is_refused(av1_work: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    with exclusive(run, "train"), pytest.raises(StageError, match="another dtnt run"):
        train_stage1(av1_work, run, FAST, TINY)
    assert not (run / "model.pt").exists()


def test_step_speeds_match_a_brute_force_loop() -> None:
    from dtnt_pipeline.raw.validate import step_speeds

    rng = np.random.default_rng(3)
    for _ in range(100):
        tracks, steps = int(rng.integers(1, 6)), int(rng.integers(1, 12))
        positions = rng.normal(size=(tracks, steps, 2)) * 10
        valid = rng.random((tracks, steps)) < 0.6
        times = np.cumsum(rng.uniform(0.05, 0.2, steps))
        got = step_speeds(positions, valid, times)
        for a in range(tracks):
            seen = np.flatnonzero(valid[a])
            want = max(
                (
                    np.hypot(*(positions[a, j] - positions[a, i])) / (times[j] - times[i])
                    for i, j in itertools.pairwise(seen)
                ),
                default=0.0,
            )
            assert got[a] == pytest.approx(want)


def test_predict_refuses_to_write_non_finite_trajectories(av1_work: Path, av1_model: Path, tmp_path: Path) -> None:
    payload = read_checkpoint(av1_model / "model.pt")
    state = {k: v.clone() for k, v in payload["state_dict"].items()}
    for name, tensor in state.items():
        if "complet" in name and tensor.is_floating_point():
            tensor.fill_(float("nan"))  # a diverged completion head, saved by some other tool
    assert any(torch.isnan(t).any() for t in state.values() if t.is_floating_point())
    torch.save({**payload, "state_dict": state}, tmp_path / "nan.pt")
    out = tmp_path / "p.parquet"
    with pytest.raises(StageError, match="non-finite trajectory point"):
        predict(av1_work, tmp_path / "nan.pt", out, PredictConfig(Selector("nms"), device="cpu"))
    assert not out.exists()
