"""Issue 24 part 4: hostile inputs that used to end in a traceback (or a segfault) or in an unbounded run.

Each case runs the real `dtnt` command in a subprocess (the tracebacks happened at the command line) and
asserts: a non-zero exit, exactly one `error:` line on stderr that names the file, no "Traceback", no
temporary `.incomplete` file left, and the valid data beside it untouched.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.evaluation.evaluate import load_ground_truth
from dtnt_pipeline.goals.bounds import lane_box_cells, window_cells
from dtnt_pipeline.goals.run import (
    GoalConfig,
    goals_table,
    iter_samples,
    largest_window_m,
    run_sample_goals,
    sample_lanes,
)
from dtnt_pipeline.io.naming import INCOMPLETE_SUFFIX
from dtnt_pipeline.raw.tfrecord import iter_tfrecord, write_tfrecord
from dtnt_pipeline.raw.waymo_proto import decode_scenario, encode_scenario
from dtnt_pipeline.runner.executor import make_executor
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.stage_reader import read_table
from dtnt_pipeline.schemas.predictions import predictions_table
from dtnt_pipeline.synth.run import SynthConfig, run_synth
from dtnt_pipeline.vectors import to_world
from dtnt_pipeline.vectors.run import PreprocessConfig, run_preprocess
from dtnt_pipeline.workdir import VECTORS, WorkDir

SRC = Path(__file__).resolve().parents[2] / "src"
STEPS = {"argoverse1": 30, "argoverse2": 60, "waymo": 80}


def dtnt(args: list[str], *, fsize_bytes: int | None = None) -> subprocess.CompletedProcess[str]:
    """`python -m dtnt_pipeline ARGS` in a subprocess (optionally under RLIMIT_FSIZE; Python ignores SIGXFSZ,
    so an oversized write fails with EFBIG instead of killing the process)."""

    def limit() -> None:
        if fsize_bytes is not None:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # as Python sets it; kept across exec
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize_bytes, fsize_bytes))

    env = {**os.environ, "PYTHONPATH": str(SRC)}
    return subprocess.run([sys.executable, "-m", "dtnt_pipeline", "-q", *args], preexec_fn=limit, env=env,
                          capture_output=True, text=True, timeout=120)  # fmt: skip


def in_process(args: list[str]) -> subprocess.CompletedProcess[str]:
    """The same command run in this process (click's runner, exceptions not caught: a traceback fails the
    test); for the cases that never were command-line tracebacks, to keep the module fast."""
    from click.testing import CliRunner

    from dtnt_pipeline.cli import main

    result = CliRunner().invoke(main, ["-q", *args], catch_exceptions=False)
    return subprocess.CompletedProcess(args, result.exit_code, result.stdout, result.stderr)


def one_error_line(result: subprocess.CompletedProcess[str], *names: str) -> str:
    """The single `error:` line of a refused run (exit 1, no traceback) that names every one of `names`."""
    assert result.returncode == 1, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr, result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, result.stderr
    for name in names:
        assert name in errors[0], errors[0]
    return errors[0]


def no_temp_files(root: Path) -> None:
    """No hidden temporary file of an atomic write is left anywhere under `root`."""
    assert not [p for p in root.rglob("*") if p.name.endswith(INCOMPLETE_SUFFIX)]


def write_predictions(work: Path, path: Path, seed: int = 0) -> Path:
    """Random world-frame predictions (6 candidates, the format's steps) for every sample of `work`."""
    gt = load_ground_truth(WorkDir(work).vectors)
    steps = gt.future_m.shape[1]
    rng = np.random.default_rng(seed)
    n = len(gt.sample_ids)
    trajectories = [
        to_world(np.cumsum(rng.normal(0.0, 1.0, (6, steps, 2)), axis=1), *gt.origin_m[b], gt.theta_rad[b])
        for b in range(n)
    ]
    table = predictions_table(list(gt.sample_ids), list(gt.scenario_ids), ["t"] * n, trajectories,
                              [np.full(6, 1 / 6)] * n, [t[:, -1] for t in trajectories], "test")  # fmt: skip
    pq.write_table(table, path)
    return path


@pytest.fixture(scope="module")
def works(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Tiny synthetic raw data and work dirs of each format (validation split: futures known)."""
    out: dict[str, Path] = {}
    for fmt in STEPS:
        raw = tmp_path_factory.mktemp(f"raw_{fmt}")
        run_synth(SynthConfig(format=fmt, num_scenarios=4, out_dir=str(raw), seed=3, num_futures=2))
        work = tmp_path_factory.mktemp(f"work_{fmt}")
        inputs = (str(raw / "data"),) if fmt == "argoverse1" else (str(raw),)
        maps = str(raw / "map_files") if fmt == "argoverse1" else None
        run_preprocess(PreprocessConfig(fmt, inputs, maps), work, RunOptions(progress=False))
        write_predictions(work, work / "predictions.parquet")
        out[fmt] = work
        out[f"raw_{fmt}"] = raw
    return out


# ---------------------------------------------------------------------------------------------- dtnt synth


def test_synth_with_a_broken_xml_map_is_one_line(works: dict[str, Path], tmp_path: Path) -> None:
    maps = tmp_path / "maps"
    maps.mkdir()
    good = sorted((works["raw_argoverse1"] / "map_files").glob("*.xml"))[0]
    broken = maps / good.name
    broken.write_bytes(good.read_bytes()[:500])  # cut mid-element
    result = dtnt(["synth", "--format", "argoverse1", "--scenarios", "2", "--out", str(tmp_path / "o"),
                   "--map-dir", str(maps)])  # fmt: skip
    assert "not valid XML" in one_error_line(result, str(broken))
    assert not (tmp_path / "o").exists()  # refused before anything was written


def test_synth_with_broken_json_map_is_one_line(tmp_path: Path) -> None:
    broken = tmp_path / "log_map_archive_x.json"
    broken.write_text("{bad")
    result = dtnt(["synth", "--format", "argoverse2", "--scenarios", "2", "--out", str(tmp_path / "o"),
                   "--map-file", str(broken)])  # fmt: skip
    assert "not valid JSON" in one_error_line(result, str(broken))
    assert not (tmp_path / "o").exists()


def test_synth_scenarios_above_the_table_are_a_usage_error(tmp_path: Path) -> None:
    """--scenarios above 2,000,000 (the bounds.py table) is refused while the command line is parsed (exit 2)."""
    args = ["synth", "--format", "waymo", "--scenarios", "1000000000000", "--out", str(tmp_path / "o")]
    result = dtnt(args)  # the MemoryError case as it was
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert "--scenarios" in result.stderr and "1<=x<=2000000" in result.stderr.replace(" ", "")
    assert not (tmp_path / "o").exists()


def test_synth_truth_draws_are_bounded_up_front(tmp_path: Path) -> None:
    args = ["synth", "--format", "waymo", "--scenarios", "1000000", "--futures", "100000", "--out", str(tmp_path / "o")]
    assert "100,000,000,000 truth draws" in one_error_line(in_process(args), "--scenarios")
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------------- dtnt plot


def test_plot_to_an_unknown_figure_format_is_refused_before_drawing(works: dict[str, Path], tmp_path: Path) -> None:
    work = works["argoverse1"]
    sample = load_ground_truth(WorkDir(work).vectors).sample_ids[0]
    out = tmp_path / "fig.xyz"
    result = dtnt(["plot", "--data", str(work), "--sample-id", str(sample), "--out", str(out)])
    assert ".png" in one_error_line(result, str(out), "'.xyz'")
    assert not out.exists()
    no_temp_files(tmp_path)


# ---------------------------------------------------------------------------------------------- dtnt evaluate


def test_evaluate_plots_with_another_datasets_predictions_is_one_line(works: dict[str, Path], tmp_path: Path) -> None:
    work, other = works["argoverse1"], works["argoverse2"]
    figures = tmp_path / "figs"
    result = dtnt(["evaluate", "--data", str(work), "--predictions", str(work / "predictions.parquet"),
                   "--also", str(other / "predictions.parquet"), "--plots", str(figures)])  # fmt: skip
    assert "none of its 4 samples" in one_error_line(result, str(other / "predictions.parquet"))
    assert not figures.exists()  # every file is checked before the first figure


# ---------------------------------------------------------------------------------------------- dtnt export


@pytest.mark.parametrize("fmt", list(STEPS))
def test_export_write_failure_names_the_file_and_leaves_no_temp_file(
    works: dict[str, Path], tmp_path: Path, fmt: str
) -> None:
    pytest.importorskip("h5py") if fmt == "argoverse1" else None
    work = works[fmt]
    out = tmp_path / "sub" / "submission.bin"
    args = ["export", "--predictions", str(work / "predictions.parquet"), "--data", str(work), "--format", fmt,
            "--out", str(out), "--split", "validation", "--account-name", "a@b.c", "--method-name", "m"]  # fmt: skip
    assert in_process(args).returncode == 0  # the export itself works: its size sets the limit below
    whole = out.read_bytes()
    out.write_bytes(whole[: len(whole) // 3])  # an earlier (valid, smaller) file at --out must be kept whole
    kept = out.read_bytes()
    result = dtnt(args, fsize_bytes=len(whole) // 2)
    assert "File too large" in one_error_line(result, str(out), "ulimit -f")  # not a segfault (139 in the shell)
    assert out.read_bytes() == kept
    no_temp_files(tmp_path)


# ---------------------------------------------------------------------------------------------- dtnt sample-goals


@pytest.fixture(scope="module")
def goals_work(works: dict[str, Path]) -> Path:
    """The Argoverse 1 work dir with a valid goals stage (the paper's settings)."""
    work = works["argoverse1"]
    run_sample_goals(GoalConfig(), work, RunOptions(progress=False))
    return work


@pytest.mark.parametrize("option", [["--spacing-m", "1e-6"], ["--spacing-m", "0.001"], ["--radius-m", "1000"]])
def test_sample_goals_lattice_is_bounded_before_any_work(goals_work: Path, option: list[str]) -> None:
    goals = WorkDir(goals_work).goals
    before = {p.name: p.read_bytes() for p in goals.iterdir() if p.is_file()}
    result = in_process(["sample-goals", "--data", str(goals_work), "--overwrite", *option])
    line = one_error_line(result, option[0], "--max-candidates", "above the limit of 2,000,000")
    count = line.split("makes up to ")[1].split(" goal candidates")[0]  # "22,763,567,376" or "about 10^16"
    assert count.startswith("about 10^") or int(count.replace(",", "")) > 2_000_000
    assert {p.name: p.read_bytes() for p in goals.iterdir() if p.is_file()} == before  # the valid stage kept


def test_a_sample_whose_lanes_exceed_the_cap_is_a_recorded_skip(goals_work: Path, tmp_path: Path) -> None:
    vectors = WorkDir(goals_work).vectors
    half = largest_window_m(VECTORS.open(vectors))
    cap = window_cells(half, 3.0, 1.0)  # the window bound fits: only samples whose lanes reach further are skipped
    config = GoalConfig(max_candidates=cap)
    rows = read_table(vectors)
    expected = []
    for sample in iter_samples(rows):
        lanes = sample_lanes(sample, config)
        points = np.concatenate([lanes.segments.reshape(-1, 2), lanes.ring_points.reshape(-1, 2)])
        if lane_box_cells(points, 3.0, 1.0) > cap:
            expected.append(sample.sample_id)
    table, errors = goals_table(rows, config, "test")
    assert sorted(e.sample_id for e in errors if e.kind == "too_large") == sorted(expected)
    assert table.num_rows == rows.num_rows - len(expected)


# ---------------------------------------------------------------------------------------------- messages


def test_a_duplicate_waymo_track_id_skips_only_its_scenario(works: dict[str, Path], tmp_path: Path) -> None:
    (source,) = sorted(works["raw_waymo"].glob("*.tfrecord*"))
    payloads = [record.data for record in iter_tfrecord(source)]
    broken = decode_scenario(payloads[1])
    twin = broken.tracks.add()
    twin.CopyFrom(broken.tracks[len(broken.tracks) - 2])  # a second track with that one's id
    payloads[1] = encode_scenario(broken)
    path = tmp_path / "raw" / source.name
    path.parent.mkdir()
    write_tfrecord(path, payloads)
    work = tmp_path / "work"
    result = in_process(["preprocess", "--format", "waymo", "--input", str(path.parent), "--data", str(work),
                   "--max-error-rate", "0.5"])  # fmt: skip
    assert result.returncode == 0, result.stderr
    (record,) = [json.loads(line) for line in (WorkDir(work).vectors / "_errors.jsonl").read_text().splitlines()]
    twin_id = str(broken.tracks[len(broken.tracks) - 1].id)
    assert record["kind"] == "duplicate" and record["skipped"]
    assert "record 1 at byte offset" in record["reason"] and f"2 tracks with id {twin_id}" in record["reason"]
    assert str(path) in record["reason"] and "two different scenarios" not in record["reason"]
    good = {decode_scenario(p).scenario_id for i, p in enumerate(payloads) if i != 1}
    assert set(read_table(WorkDir(work).vectors).column("scenario_id").to_pylist()) == good  # the others kept


def _broken_checkpoints(folder: Path) -> dict[str, tuple[Path, str]]:
    """Broken checkpoint files and what the message must say about each."""
    import torch

    folder.mkdir(parents=True, exist_ok=True)
    good = folder / "good.pt"
    torch.save({"format": "dtnt-stage1", "w": torch.zeros(2000)}, good)
    data = good.read_bytes()
    cases = {"truncated": (data[: len(data) // 2], "is truncated or corrupt"), "text": (b"101\n", "not a torch"),
             "empty": (b"", "is empty (0 bytes")}  # fmt: skip
    out = {}
    for name, (content, said) in cases.items():
        path = folder / f"{name}.pt"
        path.write_bytes(content)
        out[name] = (path, said)
    return out


@pytest.mark.parametrize("case", ["truncated", "text", "empty"])
def test_a_broken_checkpoint_says_what_is_wrong_with_which_file(goals_work: Path, tmp_path: Path, case: str) -> None:
    path, said = _broken_checkpoints(tmp_path / "ckpt")[case]
    args = ["predict", "--data", str(goals_work), "--checkpoint", str(path), "--out", str(tmp_path / "p.pq")]
    result = in_process(args)
    line = one_error_line(result, str(path), said, "train-stage1")
    assert "Errno" not in line and not (tmp_path / "p.pq").exists()
    run = tmp_path / "run"  # --resume from a broken epoch checkpoint
    (run / "checkpoints").mkdir(parents=True)
    epoch = run / "checkpoints" / "epoch-001.pt"
    epoch.write_bytes(path.read_bytes())
    result = in_process(["train-stage1", "--data", str(goals_work), "--out", str(run), "--resume", "--epochs", "2",
                   "--device", "cpu"])  # fmt: skip
    assert "delete it to resume" in one_error_line(result, str(epoch), said)
    assert epoch.read_bytes() == path.read_bytes()  # nothing deleted or rewritten


def test_a_city_maps_warnings_are_recorded_once_not_per_scenario(works: dict[str, Path], tmp_path: Path) -> None:
    raw = works["raw_argoverse1"]
    maps = tmp_path / "maps"
    shutil.copytree(raw / "map_files", maps)
    bad = [
        f'  <way lane_id="{990000 + i}">\n    <nd ref="999999{i}" />\n    <nd ref="0" />\n  </way>\n' for i in range(3)
    ]
    for path in maps.glob("*.xml"):  # three lanes naming an undefined node in every city map
        path.write_text(path.read_text().replace("</ArgoverseVectorMap>", "".join(bad) + "</ArgoverseVectorMap>"))
    work = tmp_path / "work"
    config = PreprocessConfig("argoverse1", (str(raw / "data"),), str(maps), shard_size=1)  # 4 shards, 2 processes
    result = run_preprocess(config, work, RunOptions(progress=False, executor=make_executor("local", 2, None)))
    assert result.num_rows == 4 and len(VECTORS.open(WorkDir(work).vectors).shards) == 4
    records = [json.loads(line) for line in (WorkDir(work).vectors / "_errors.jsonl").read_text().splitlines()]
    lanes = [r for r in records if r["kind"] == "bad_lane"]
    by_map = Counter(r["path"] for r in lanes)
    assert by_map == {str(p): 3 for p in maps.glob("*.xml")}  # 3 bad lanes once per map, not per scenario/shard
    assert all(r.get("scenario_id") is None and not r["skipped"] for r in lanes)
