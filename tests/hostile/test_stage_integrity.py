"""Issue 24 part 1: a stage reads only what its manifest vouches for.

Broken variants of every stage folder of a small synthetic run (8 Argoverse 1 scenarios: vectors, goals,
heatmaps, pseudo_labels, a 1-epoch stage 1 and set predictor, their predictions) go to every consumer of that
stage through the command line. Each must exit 1 with exactly one `error:` line naming the broken file (and no
traceback), and leave the work directory byte for byte as it was (valid data kept, nothing written). A stray
shard is ignored; an output path inside a stage folder and another run's truth file are refused.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dtnt_pipeline.schemas import goals as G
from dtnt_pipeline.schemas import heatmaps as H
from dtnt_pipeline.schemas import pseudo_labels as PL
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.workdir import WorkDir
from tests.support import invoke, rewrite_shard

SCENARIOS = 8
SHARD_SIZE = 4


@dataclass(frozen=True)
class Run:
    """The two work directories (a: the one broken, b: another run's, for foreign shards) and a's models."""

    base: Path
    a: Path
    b: Path
    stage1: Path
    setpred: Path
    predictions: Path
    truth_a: Path
    truth_b: Path
    sample_id: str


def _ok(args: list[str]) -> None:
    code, text = invoke(args)
    assert code == 0, text[-2000:]


def _work(base: Path, name: str, seed: int) -> tuple[Path, Path]:
    raw, work = base / f"raw_{name}", base / name
    _ok(["synth", "--format", "argoverse1", "--scenarios", str(SCENARIOS), "--out", str(raw), "--seed", str(seed)])
    _ok(["preprocess", "--format", "argoverse1", "--input", str(raw / "data"), "--map-dir", str(raw / "map_files"),
         "--data", str(work), "--shard-size", str(SHARD_SIZE)])  # fmt: skip
    _ok(["sample-goals", "--data", str(work)])
    return work, raw / "truth.parquet"


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    base = tmp_path_factory.mktemp("integrity")
    a, truth_a = _work(base, "a", 0)
    b, truth_b = _work(base, "b", 1)  # the same scenario ids, other scenarios
    _ok(["train-stage1", "--data", str(a), "--out", str(base / "s1"), "--epochs", "1", "--hidden", "8",
         "--batch-size", "4", "--device", "cpu"])  # fmt: skip
    stage1 = base / "s1" / "model.pt"
    for work in (a, b):
        _ok(["pseudo-label", "--data", str(work), "--checkpoint", str(stage1), "--max-evals", "50", "--device", "cpu"])
    _ok(["train-setpred", "--data", str(a), "--checkpoint", str(stage1), "--out", str(base / "sp"), "--epochs", "1",
         "--hidden", "8", "--batch-size", "4", "--device", "cpu", "--label-source", "offline"])  # fmt: skip
    setpred = base / "sp" / "model.pt"
    predictions = base / "predictions.parquet"
    _ok(["predict", "--data", str(a), "--checkpoint", str(setpred), "--out", str(predictions), "--device", "cpu"])
    sample_id = str(pq.read_table(predictions, columns=["sample_id"]).column(0)[0].as_py())
    return Run(base, a, b, stage1, setpred, predictions, truth_a, truth_b, sample_id)


def _snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}  # fmt: skip


def _one_error(code: int, text: str, names: str) -> str:
    """The one `error:` line of a failed command, checked to name `names` (a file) and to carry no traceback."""
    assert code == 1, text[-2000:]
    assert "Traceback" not in text, text[-3000:]
    errors = [line for line in text.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, text[-2000:]
    assert names in errors[0], errors[0]
    return errors[0]


# ---------------------------------------------------------------- the consumers of each stage

Consumer = Callable[[Run, Path, Path], list[str]]  # (run, work dir, scratch dir) -> dtnt arguments


def _predict(r: Run, w: Path, t: Path) -> list[str]:
    return ["predict", "--data", str(w), "--checkpoint", str(r.setpred), "--out", str(t / "p.parquet"),
            "--device", "cpu"]  # fmt: skip


def _train1(r: Run, w: Path, t: Path) -> list[str]:
    return ["train-stage1", "--data", str(w), "--out", str(t / "run"), "--epochs", "1", "--hidden", "8",
            "--device", "cpu"]  # fmt: skip


def _setpred(r: Run, w: Path, t: Path, *extra: str) -> list[str]:
    return ["train-setpred", "--data", str(w), "--checkpoint", str(r.stage1), "--out", str(t / "run"), "--epochs",
            "1", "--hidden", "8", "--device", "cpu", *extra]  # fmt: skip


def _plot(r: Run, w: Path, t: Path, *extra: str) -> list[str]:
    return ["plot", "--data", str(w), "--sample-id", r.sample_id, *extra, "--out", str(t / "f.png")]


def _preprocess(r: Run, w: Path, t: Path) -> list[str]:
    """A resume of preprocess (its config names the raw files, not the work directory: a copy resumes)."""
    raw = r.base / "raw_a"
    return ["preprocess", "--format", "argoverse1", "--input", str(raw / "data"), "--map-dir",
            str(raw / "map_files"), "--data", str(w), "--shard-size", str(SHARD_SIZE)]  # fmt: skip


# Every consumer of each stage (the first one also gets the bad manifests); `preprocess` and the goals'
# `sample-goals` resume their own stage, checking each committed shard before reusing it.
# fmt: off
CONSUMERS: dict[str, dict[str, Consumer]] = {
    "vectors": {
        "sample-goals": lambda r, w, t: ["sample-goals", "--data", str(w), "--overwrite"],
        "train-stage1": _train1,
        "predict": _predict,
        "evaluate": lambda r, w, t: ["evaluate", "--data", str(w), "--predictions", str(r.predictions)],
        "export": lambda r, w, t: ["export", "--data", str(w), "--predictions", str(r.predictions), "--format",
                                   "argoverse2", "--split", "validation", "--out", str(t / "sub.parquet")],
        "plot": _plot,
        "preprocess": _preprocess,
    },
    "goals": {
        "train-stage1": _train1,
        "pseudo-label": lambda r, w, t: ["pseudo-label", "--data", str(w), "--checkpoint", str(r.stage1),
                                         "--max-evals", "50", "--device", "cpu", "--overwrite"],
        "predict": _predict,
        "plot": _plot,
        "sample-goals": lambda r, w, t: ["sample-goals", "--data", str(w)],
    },
    "heatmaps": {
        "train-setpred": _setpred,
        "plot": lambda r, w, t: _plot(r, w, t, "--heatmaps"),
    },
    "pseudo_labels": {
        "train-setpred": lambda r, w, t: _setpred(r, w, t, "--label-source", "offline"),
    },
}
# fmt: on
COLUMN = {"vectors": S.TARGET_FUTURE_VALID, "goals": G.GOALS, "heatmaps": H.PROBS, "pseudo_labels": PL.GOALS}
SHARD = "part-00000.parquet"


def _break_shard(r: Run, work: Path, stage: str, variant: str) -> Path:
    """Break shard 0 of `stage` in `work`; the path broken (what the error must name)."""
    path = work / stage / SHARD
    if variant == "truncate":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif variant == "drop_column":  # rewritten behind the manifest's back
        pq.write_table(pq.read_table(path).drop_columns([COLUMN[stage]]), path)
    elif variant == "drop_column_vouched":  # its record and manifest follow: the consumer's column check
        rewrite_shard(path, pq.read_table(path).drop_columns([COLUMN[stage]]))
    elif variant == "foreign":  # the same shard of another run
        shutil.copy(r.b / stage / SHARD, path)
    return path


def _break_manifest(work: Path, stage: str, variant: str) -> Path:
    path = work / stage / "_manifest.json"
    if variant == "no_hash":  # a manifest of an older version: no shard records
        manifest = json.loads(path.read_text())
        manifest["shards"] = [{"name": e["name"], "rows": e["rows"], "inputs": e["inputs"]} for e in manifest["shards"]]
        path.write_text(json.dumps(manifest))
    else:
        path.write_text({"bad_json": "{bad", "list_json": "[1, 2]"}[variant])
    return path


def _fresh(r: Run, tmp_path: Path) -> Path:
    work = tmp_path / "w"
    shutil.copytree(r.a, work)
    return work


def _refused(r: Run, tmp_path: Path, work: Path, broken: Path, consumer: Consumer) -> None:
    before = _snapshot(work)
    scratch = tmp_path / "out"
    scratch.mkdir()
    _one_error(*invoke(consumer(r, work, scratch)), names=str(broken.relative_to(tmp_path)))
    assert _snapshot(work) == before  # valid data kept: nothing in the work directory changed
    assert not [p for p in scratch.rglob("*") if p.is_file() and p.suffix in (".parquet", ".png", ".pt")]


SHARD_CASES = [(stage, variant, consumer) for stage, consumers in CONSUMERS.items() for consumer in consumers
               for variant in ("truncate", "drop_column", "drop_column_vouched", "foreign")]  # fmt: skip


@pytest.mark.parametrize("stage,variant,consumer", SHARD_CASES)
def test_a_broken_shard_is_one_error_line_and_changes_nothing(
    run: Run, tmp_path: Path, stage: str, variant: str, consumer: str
) -> None:
    work = _fresh(run, tmp_path)
    broken = _break_shard(run, work, stage, variant)
    _refused(run, tmp_path, work, broken, CONSUMERS[stage][consumer])


MANIFEST_CASES = [(stage, variant, next(iter(consumers))) for stage, consumers in CONSUMERS.items()
                  for variant in ("bad_json", "list_json", "no_hash")]  # fmt: skip
MANIFEST_CASES += [("vectors", variant, c) for variant in ("bad_json", "no_hash") for c in ("evaluate", "plot")]


@pytest.mark.parametrize("stage,variant,consumer", MANIFEST_CASES)
def test_a_bad_manifest_is_one_error_line_and_changes_nothing(
    run: Run, tmp_path: Path, stage: str, variant: str, consumer: str
) -> None:
    work = _fresh(run, tmp_path)
    broken = _break_manifest(work, stage, variant)
    _refused(run, tmp_path, work, broken, CONSUMERS[stage][consumer])


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fraction=st.floats(0.0, 0.9999))
def test_truncation_at_any_offset_is_refused(
    run: Run, tmp_path_factory: pytest.TempPathFactory, fraction: float
) -> None:
    tmp_path = tmp_path_factory.mktemp("cut")
    work = _fresh(run, tmp_path)
    path = WorkDir(work).vectors / SHARD
    path.write_bytes(path.read_bytes()[: int(fraction * path.stat().st_size)])
    _refused(run, tmp_path, work, path, CONSUMERS["vectors"]["evaluate"])


def test_sample_goals_overwrite_on_a_truncated_vectors_shard_keeps_the_goals(run: Run, tmp_path: Path) -> None:
    """The issue's case: `truncate -s 50000 vectors/part-00000.parquet; dtnt sample-goals --overwrite`."""
    work = _fresh(run, tmp_path)
    path = WorkDir(work).vectors / SHARD
    with open(path, "r+b") as handle:
        handle.truncate(min(50000, path.stat().st_size - 1))
    goals = _snapshot(WorkDir(work).goals)
    line = _one_error(*invoke(["sample-goals", "--data", str(work), "--overwrite"]), names=str(path))
    assert "its manifest says" in line and "dtnt preprocess" in line
    assert _snapshot(WorkDir(work).goals) == goals


@pytest.mark.parametrize("stage,consumer", [("vectors", "evaluate"), ("vectors", "sample-goals"), ("heatmaps", "plot")])
def test_a_stray_shard_is_ignored(run: Run, tmp_path: Path, stage: str, consumer: str) -> None:
    work = _fresh(run, tmp_path)
    shutil.copy(run.b / stage / SHARD, work / stage / "part-00007.parquet")
    scratch = tmp_path / "out"
    scratch.mkdir()
    code, text = invoke(CONSUMERS[stage][consumer](run, work, scratch))
    assert code == 0, text[-2000:]
    if consumer == "evaluate":
        assert json.loads(text[text.index("{") :])["num_samples"] == SCENARIOS  # not 12: the stray is not read
    if consumer == "sample-goals":
        assert not (WorkDir(work).goals / "part-00007.parquet").exists()
        assert json.loads((WorkDir(work).goals / "_manifest.json").read_text())["counts"]["rows"] == SCENARIOS


@pytest.mark.parametrize(
    "args",
    [
        lambda r, w: [
            "predict",
            "--data",
            str(w),
            "--checkpoint",
            str(r.setpred),
            "--out",
            str(WorkDir(w).vectors / SHARD),
            "--device",
            "cpu",
        ],
        lambda r, w: [
            "evaluate",
            "--data",
            str(w),
            "--predictions",
            str(r.predictions),
            "--out",
            str(WorkDir(w).goals / "m.json"),
        ],
        lambda r, w: [
            "evaluate",
            "--data",
            str(w),
            "--predictions",
            str(r.predictions),
            "--plots",
            str(WorkDir(w).heatmaps),
        ],
        lambda r, w: [
            "export",
            "--data",
            str(w),
            "--predictions",
            str(r.predictions),
            "--format",
            "argoverse2",
            "--split",
            "validation",
            "--out",
            str(WorkDir(w).vectors / "sub.parquet"),
        ],
        lambda r, w: [
            "plot",
            "--data",
            str(w),
            "--sample-id",
            r.sample_id,
            "--out",
            str(WorkDir(w).pseudo_labels / "f.png"),
        ],
        lambda r, w: [
            "ablation",
            "--data",
            str(w),
            "--checkpoint",
            str(r.setpred),
            "--out",
            str(WorkDir(w).vectors),
            "--device",
            "cpu",
        ],
        lambda r, w: _train1(r, w, WorkDir(w).goals),
        lambda r, w: [
            "synth",
            "--format",
            "argoverse1",
            "--scenarios",
            "2",
            "--out",
            str(WorkDir(w).vectors),
            "--overwrite",
        ],
    ],
    ids=["predict", "evaluate-out", "evaluate-plots", "export", "plot", "ablation", "train-stage1", "synth"],
)
def test_an_output_inside_a_stage_folder_is_refused(run: Run, tmp_path: Path, args: Callable) -> None:
    work = _fresh(run, tmp_path)
    before = _snapshot(work)
    line = _one_error(*invoke(args(run, work)), names="a stage folder of a work directory")
    assert str(work) in line
    assert _snapshot(work) == before


def test_another_runs_truth_is_refused(run: Run) -> None:
    args = ["evaluate", "--data", str(run.a), "--predictions", str(run.predictions), "--truth"]
    code, text = invoke([*args, str(run.truth_a)])
    assert code == 0, text[-2000:]
    report = json.loads(text[text.index("{") :])
    assert report["expected"]["k6"]["expected_minFDE"] is not None
    line = _one_error(*invoke([*args, str(run.truth_b)]), names=str(run.truth_b))
    assert "does not describe these samples" in line
    code, text = invoke(["ablation", "--data", str(run.a), "--checkpoint", str(run.setpred), "--out",
                         str(run.base / "abl"), "--truth", str(run.truth_b), "--device", "cpu"])  # fmt: skip
    _one_error(code, text, names=str(run.truth_b))
    assert not (run.base / "abl").exists()  # refused before any prediction


FOLDER_CASES = [("goals", "train-stage1"), ("goals", "plot"), ("heatmaps", "plot"), ("heatmaps", "train-setpred"),
                ("pseudo_labels", "train-setpred")]  # fmt: skip


@pytest.mark.parametrize("stage,consumer", FOLDER_CASES)
def test_a_whole_stage_folder_of_another_run_is_refused(run: Run, tmp_path: Path, stage: str, consumer: str) -> None:
    """A stage folder copied with its own manifest from another work directory: its shards match their records,
    but the hash of the upstream manifest it was made from is not this work directory's."""
    work = _fresh(run, tmp_path)
    shutil.rmtree(work / stage)
    shutil.copytree(run.b / stage, work / stage)
    _refused(run, tmp_path, work, work / stage, CONSUMERS[stage][consumer])
