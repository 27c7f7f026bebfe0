"""Hostile inputs against the counting (issue 24 part 3): every number accounts for every target, and every
numeric option is refused outside its bounds before any work.

Counting: Argoverse 1 files moved 20 km off their city map are skipped by preprocess (no_lanes); evaluate and
ablation treat those targets as missing predictions. The reference counts come from the raw folder (one target
per Argoverse 1 CSV) and from the predictions the test writes itself.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import shutil
from pathlib import Path

import click
import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dtnt_pipeline.bounds import BOUNDS, BoundError, check_value
from dtnt_pipeline.cli import main
from dtnt_pipeline.cli.params import BoundedFloat, BoundedInt, BoundedList
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.evaluate import evaluate, load_ground_truth
from dtnt_pipeline.runner.errors_log import read_errors
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.schemas.predictions import predictions_table
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import WorkDir
from tests.support import invoke

MOVED = 2  # of the five real Argoverse 1 CSVs, the number moved 20 km away


def _move_csv(source: Path, target: Path, dx_m: float) -> None:
    """Copy an Argoverse 1 CSV with every X shifted by dx_m (off the city's vector map)."""
    with open(source, newline="") as handle:
        rows = list(csv.DictReader(handle))
    with open(target, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({**row, "X": repr(float(row["X"]) + dx_m)})


@pytest.fixture(scope="module")
def moved_work(av1_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    """A work dir of the five real CSVs, MOVED of them 20 km away; (work, number of raw CSVs)."""
    base = tmp_path_factory.mktemp("moved")
    raw = base / "raw"
    raw.mkdir()
    csvs = sorted((av1_dir / "forecasting_sample").glob("*.csv"))
    for i, path in enumerate(csvs):
        if i < MOVED:
            _move_csv(path, raw / path.name, 20_000.0)
        else:
            shutil.copy(path, raw / path.name)
    work = base / "work"
    config = PreprocessConfig("argoverse1", (str(raw),), str(av1_dir / "map_files"))
    run_preprocess(config, work, RunOptions(progress=False, max_error_rate=1.0))
    return work, len(csvs)


def _predictions(work: Path, shifts_m: list[float], name: str) -> Path:
    """One candidate per sample of the data: its ground truth shifted sideways by shifts_m[row]."""
    gt = load_ground_truth(WorkDir(work).vectors)
    trajectories = [
        to_world(gt.future_m[b][None] + np.array([0.0, shifts_m[b]]), gt.origin_m[b, 0], gt.origin_m[b, 1],
                 gt.theta_rad[b])
        for b in range(len(gt.sample_ids))
    ]  # fmt: skip
    table = predictions_table(list(gt.sample_ids), list(gt.scenario_ids), ["t"] * len(trajectories), trajectories,
                              [np.ones(1) for _ in trajectories], [t[:, -1] for t in trajectories], "test")  # fmt: skip
    path = work / name
    pq.write_table(table, path)
    return path


def test_preprocess_skipped_the_moved_files(moved_work: tuple[Path, int]) -> None:
    """The setting the counting tests rely on: the moved files are skipped records, the others samples."""
    work, num_csvs = moved_work
    skipped = [r for r in read_errors(WorkDir(work).vectors / "_errors.jsonl") if r["skipped"]]
    assert len(skipped) == MOVED
    assert len(load_ground_truth(WorkDir(work).vectors).sample_ids) == num_csvs - MOVED


def test_evaluate_refuses_skipped_targets_by_default(moved_work: tuple[Path, int]) -> None:
    """Every sample of the data predicted, but two targets never reached it: exit 1 naming the count and ids."""
    work, _ = moved_work
    path = _predictions(work, [0.0] * 3, "all-hit.parquet")
    code, text = invoke(["evaluate", "--data", str(work), "--predictions", str(path)])
    assert code == 1
    assert f"{MOVED} target(s) were skipped by preprocess" in text and "no_lanes" in text
    assert "Traceback" not in text
    with pytest.raises(StageError, match="--allow-missing"):
        evaluate(WorkDir(work).vectors, path)


def test_allow_missing_counts_skipped_targets_as_misses(moved_work: tuple[Path, int], tmp_path: Path) -> None:
    """One 3 m miss among the three predicted: MR 1/3 over the data; (1 + MOVED) / 5 over every raw target."""
    work, num_csvs = moved_work
    path = _predictions(work, [0.0, 3.0, 0.0], "one-miss.parquet")
    out = tmp_path / "metrics.json"
    code, text = invoke(["evaluate", "--data", str(work), "--predictions", str(path), "--allow-missing",
                         "--out", str(out)])  # fmt: skip
    assert code == 0, text
    report = json.loads(out.read_text())
    expected = (1 + MOVED) / num_csvs  # every raw CSV is one target
    for k in ("k6", "k1"):
        assert report[k]["MR"] == pytest.approx(1 / 3)
        assert report[k]["MR_all_samples"] == pytest.approx(expected)
        assert report[k]["num_targets"] == num_csvs
    assert report["num_skipped_by_preprocess"] == MOVED
    assert report["num_missing_with_future"] == MOVED


def test_ablation_refuses_skipped_targets_before_any_work(moved_work: tuple[Path, int], tmp_path: Path) -> None:
    """No checkpoint exists: the skipped-target refusal comes first (exit 1, nothing written); --allow-missing
    gets past it to the checkpoint's own error."""
    work, _ = moved_work
    out = tmp_path / "ablation"
    args = ["ablation", "--data", str(work), "--checkpoint", str(tmp_path / "none.pt"), "--out", str(out)]
    code, text = invoke(args)
    assert code == 1 and f"{MOVED} target(s) were skipped by preprocess" in text
    assert not out.exists()
    code, text = invoke([*args, "--allow-missing"])
    assert code == 1 and "skipped by preprocess" not in text and "Traceback" not in text


# ---- options: one table of bounds (dtnt_pipeline.bounds), shared by the CLI's types and the configs -----------

NUMBER_TYPES = (click.types.IntParamType, click.types.FloatParamType, BoundedList)


def _numeric_options() -> list[tuple[list[str], click.Option]]:
    """(command path, option) for every option of every command that takes a number (counts excepted)."""
    found: list[tuple[list[str], click.Option]] = []

    def walk(command: click.Command, path: list[str]) -> None:
        for p in command.params:
            if not isinstance(p, click.Option) or p.is_flag or p.count:
                continue
            default = p.default
            numeric_default = isinstance(default, int | float) and not isinstance(default, bool)
            if isinstance(p.type, NUMBER_TYPES) or numeric_default:
                found.append((path, p))
        if isinstance(command, click.Group):
            for name, sub in sorted(command.commands.items()):
                walk(sub, [*path, name])

    walk(main, [])
    return found


NUMERIC = _numeric_options()
IDS = [" ".join([*path, opt.opts[0]]) for path, opt in NUMERIC]


def test_the_enumeration_sees_every_command() -> None:
    """The walk reaches the numeric options of every command of the group (top-level ones included)."""
    commands = {path[0] for path, _ in NUMERIC if path}
    assert {"preprocess", "sample-goals", "train-stage1", "train-setpred", "pseudo-label", "predict", "ablation",
            "evaluate", "synth", "export", "plot", "merge-manifests"} <= commands  # fmt: skip
    assert len(NUMERIC) >= 60


@pytest.mark.parametrize(("path", "option"), NUMERIC, ids=IDS)
def test_every_numeric_option_has_a_bound_from_the_table(path: list[str], option: click.Option) -> None:
    """A numeric option of any command is one of the table's types: a new option without a bound fails here."""
    assert isinstance(option.type, BoundedFloat | BoundedInt | BoundedList), (path, option.opts)
    assert option.type.key in BOUNDS
    if isinstance(option.default, int | float) and not isinstance(option.type, BoundedList):
        check_value(option.type.key, option.default)  # the default itself is allowed


def _allowed(option: click.Option, value: float) -> bool:
    """The reference: finite (reals), integral (integers) and within the ends click's Range type shows."""
    t = option.type
    assert isinstance(t, BoundedFloat | BoundedInt)
    if isinstance(t, BoundedInt) and not float(value).is_integer():
        return False
    if not math.isfinite(value):
        return False
    low_ok = t.min is None or (value > t.min if t.min_open else value >= t.min)
    high_ok = t.max is None or (value < t.max if t.max_open else value <= t.max)
    return low_ok and high_ok


HOSTILE = st.one_of(
    st.sampled_from([float("nan"), float("inf"), float("-inf"), -1.0, 0.0, -0.0, 1e300, -1e300, 1e-300, 10**30]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**20), max_value=10**20),
)
SCALAR = [(p, o) for p, o in NUMERIC if not isinstance(o.type, BoundedList)]


def _text(value: float | int) -> str:
    return str(value) if isinstance(value, int) else repr(float(value))


@settings(max_examples=150, deadline=None)
@given(case=st.sampled_from(SCALAR), value=HOSTILE)
def test_hostile_values_are_usage_errors_naming_the_option_and_range(case, value) -> None:  # type: ignore[no-untyped-def]
    """nan, inf, negatives, zero, huge: refused by click (exit 2, the option's name and range in one message,
    before the command runs) exactly when the reference says so; an allowed value parses to itself."""
    path, option = case
    t = option.type
    text = _text(value)
    if isinstance(t, BoundedInt) and isinstance(value, float) and value.is_integer() and abs(value) < 1e18:
        text = str(int(value))
    allowed = _allowed(option, float(value)) and not (isinstance(t, BoundedInt) and "." in text)
    try:
        parsed = t.convert(text, option, None)
    except click.BadParameter as exc:
        assert not allowed, (option.opts, text, exc)
        assert "must be" in exc.format_message() and (
            "integer" in exc.format_message() or "finite" in exc.format_message()
        )
        code, out = invoke([*path, f"{option.opts[0]}={text}"])
        assert code == 2 and option.opts[0] in out and "Traceback" not in out
        return
    assert allowed, (option.opts, text, parsed)
    assert parsed == pytest.approx(float(text))


@pytest.mark.parametrize(
    ("args", "name"),
    [
        (["preprocess", "--max-error-rate", "nan"], "--max-error-rate"),
        (["predict", "--nms-threshold-m", "nan"], "--nms-threshold-m"),
        (["ablation", "--nms-thresholds-m=-1,2"], "--nms-thresholds-m"),
        (["ablation", "--nms-thresholds-m", "2,nan"], "--nms-thresholds-m"),
        (["ablation", "--nms-thresholds-m", ","], "--nms-thresholds-m"),
        (["pseudo-label", "--time-ms", "nan"], "--time-ms"),
        (["predict", "--mr-weight", "nan"], "--mr-weight"),
        (["train-stage1", "--lr", "nan"], "--lr"),
        (["train-setpred", "--lr", "inf"], "--lr"),
        (["pseudo-label", "--miss-threshold-m", "0"], "--miss-threshold-m"),
        (["evaluate", "--miss-threshold-m", "0"], "--miss-threshold-m"),
        (["sample-goals", "--spacing-m", "0"], "--spacing-m"),
        (["predict", "--seed", "-1"], "--seed"),
        (["--progress-interval", "nan", "synth"], "--progress-interval"),
    ],
)
def test_the_issue_cases_are_usage_errors(args: list[str], name: str, tmp_path: Path) -> None:
    """The values of the issue: exit 2 with the option's name and the allowed range, nothing done."""
    code, out = invoke([*args, "--data", str(tmp_path)] if args[0] != "--progress-interval" else args)
    assert code == 2 and name in out and "must be" in out and "Traceback" not in out
    assert list(tmp_path.iterdir()) == []


def test_ablation_thresholds_parse_to_floats() -> None:
    """The list type: every item checked, the value a tuple of floats (what AblationConfig takes)."""
    t = BoundedList("nms_thresholds_m")
    assert t.convert("1,2.5, 3", None, None) == (1.0, 2.5, 3.0)
    with pytest.raises(click.BadParameter, match="0 <= x <= 1000"):
        t.convert("1,-1", None, None)


def _configs() -> list[tuple[str, object]]:
    """A valid instance of every config dataclass that checks the table (the Python API's entry points)."""
    from dtnt_pipeline.evaluation.ablation import AblationConfig
    from dtnt_pipeline.export import ExportConfig
    from dtnt_pipeline.goals.run import GoalConfig
    from dtnt_pipeline.model.setpred_net import SetPredictorConfig
    from dtnt_pipeline.model.stage1_net import Stage1Config
    from dtnt_pipeline.optimize.settings import Budget, Objective
    from dtnt_pipeline.predict.run import PredictConfig
    from dtnt_pipeline.predict.selectors import Selector
    from dtnt_pipeline.pseudolabel.goal_sets import PseudoLabelConfig
    from dtnt_pipeline.pseudolabel.heatmaps import HeatmapConfig
    from dtnt_pipeline.synth.run import SynthConfig
    from dtnt_pipeline.train.configs import SetpredTrainConfig, Stage1TrainConfig

    made = [
        RunOptions(), PreprocessConfig("argoverse1", ("x",)), GoalConfig(), Stage1TrainConfig(), SetpredTrainConfig(),
        Objective(), Budget(), Selector("nms"), PseudoLabelConfig("h"), AblationConfig(),
        SynthConfig("waymo", 10, "out"), ExportConfig(Path("v"), Path("p"), "waymo", Path("o")),
        HeatmapConfig("c", "d"), PredictConfig(), Stage1Config(), SetPredictorConfig(),
    ]  # fmt: skip
    return [(type(c).__name__, c) for c in made]


CONFIG_FIELDS = [
    (name, config, f.name) for name, config in _configs() for f in dataclasses.fields(config) if f.name in BOUNDS
]


@pytest.mark.parametrize(("name", "config", "field"), CONFIG_FIELDS, ids=[f"{n}.{f}" for n, _, f in CONFIG_FIELDS])
def test_every_bounded_config_field_refuses_nan_and_out_of_range(name: str, config: object, field: str) -> None:
    """The Python API refuses what the CLI refuses: NaN, infinity and a value past either end (BoundError, a
    StageError and a ValueError, naming the field); the valid instance itself passed."""
    bound = BOUNDS[field]
    single = field != "nms_thresholds_m"
    bad = [float("nan"), float("inf"), 10**30, -(10**30)] if not bound.integer else [1.5, 10**30, -(10**30)]
    for value in bad:
        with pytest.raises(BoundError, match=field):
            dataclasses.replace(config, **{field: value if single else (1.0, value)})  # type: ignore[type-var]
    assert isinstance(BoundError("x"), StageError) and isinstance(BoundError("x"), ValueError)


def test_the_api_refuses_the_issue_values(moved_work: tuple[Path, int]) -> None:
    """evaluate(miss_threshold_m=0) and the configs behind --max-error-rate nan / --nms-thresholds-m -1,2."""
    from dtnt_pipeline.evaluation.ablation import AblationConfig

    work, _ = moved_work
    with pytest.raises(BoundError, match="miss_threshold_m"):
        evaluate(WorkDir(work).vectors, work / "none.parquet", miss_threshold_m=0.0)
    with pytest.raises(BoundError, match="max_error_rate"):
        RunOptions(max_error_rate=float("nan"))
    with pytest.raises(BoundError, match="nms_thresholds_m"):
        AblationConfig(nms_thresholds_m=(-1.0, 2.0))


# ---- the heatmap cut-off: every probability the optimiser did not search over counts as missed ---------------


def test_pseudo_labels_count_what_was_not_searched_as_missed(tmp_path: Path) -> None:
    """Two hand-built heatmaps through `dtnt pseudo-label`'s optimiser stage: a diffuse one (every cell below
    1e-3: it reported expected_miss_rate 0.000 with six goals within 0.75 m) and a blob whose stored mass is 0.9
    (the heatmaps stage did not store 10%). expected_miss_rate, expected_cost and kept_mass equal the
    brute-force figures of tests/optimize/test_objective_reference.py, the never-stored mass counted missed."""
    from tests.optimize.test_objective_reference import _brute_kept, _brute_report
    from tests.support import write_heatmaps, write_pseudo_labels

    lattice = np.array([(x, y) for x in range(40) for y in range(40)], dtype=np.float32)
    diffuse = np.full(len(lattice), 1.0 / len(lattice), dtype=np.float32)
    blob_goals = np.array([(x, y) for x in range(-5, 6) for y in range(-5, 6)], dtype=np.float32)
    blob = np.exp(-0.5 * (blob_goals**2).sum(axis=1) / 2.0**2)
    blob = (0.9 * blob / blob.sum()).astype(np.float32)
    write_heatmaps(tmp_path, [("diffuse", lattice, diffuse), ("partial", blob_goals, blob)])
    table = pq.read_table(write_pseudo_labels(tmp_path, k=6, max_evals=2000)).to_pylist()
    rows = {r["sample_id"]: r for r in table}
    for sid, goals, probs in (("diffuse", lattice, diffuse), ("partial", blob_goals, blob)):
        row = rows[sid]
        g, p = goals.astype(np.float64), probs.astype(np.float64)
        stored = float(p.sum())
        label = np.asarray(row["goals"], dtype=np.float64)
        miss, fde = _brute_report(label, g, p, 2.0)
        assert row["expected_miss_rate"] == pytest.approx((1 - stored) + stored * miss, abs=1e-6)
        assert row["expected_fde_m"] == pytest.approx(fde, abs=1e-5)
        assert row["expected_cost"] == pytest.approx(row["expected_miss_rate"], abs=1e-12)  # mr_weight 1
        kept = _brute_kept(p)
        assert row["kept_mass"] == pytest.approx(sum(p[i] for i in kept), abs=1e-6)
    assert rows["diffuse"]["expected_miss_rate"] > 0.9
    spread = np.asarray(rows["diffuse"]["goals"])
    gaps = np.linalg.norm(spread[:, None] - spread[None], axis=2)[np.triu_indices(6, 1)]
    assert gaps.min() > 0.75
    assert rows["partial"]["expected_miss_rate"] >= 0.1 and rows["partial"]["kept_mass"] <= 0.9 + 1e-6


@pytest.mark.parametrize("cell", [0.5, 1.0])
def test_the_heatmaps_stage_stores_by_density_and_mass(cell: float) -> None:
    """What a heatmap row stores (dataset/stage1_heatmaps.stored_cells): candidates at or above 1e-5 per 1 m^2
    (scaled by the cell area) and the most probable until 99.9% of the mass, as the brute force says; a heatmap
    of 100,000 candidates of 1e-5 each keeps 99.9% of its mass instead of whatever the threshold leaves."""
    from dtnt_pipeline.dataset.stage1_heatmaps import stored_cells
    from dtnt_pipeline.optimize.settings import cell_cutoff
    from tests.optimize.test_objective_reference import _brute_kept

    rng = np.random.default_rng(3)
    probs = rng.exponential(1.0, 400) ** 6
    probs /= probs.sum()
    want = _brute_kept(probs, 1e-5, cell, keep_mass=0.999)
    assert set(np.flatnonzero(stored_cells(probs, cell_cutoff(1e-5, cell)))) == want
    flat = np.full(100_000, 1e-5)
    assert flat[stored_cells(flat, cell_cutoff(1e-5, 2.0))].sum() >= 0.999 - 1e-9
