"""Beyond one machine and through faults: dask executor, array jobs + merge-manifests, SIGKILL, full disk."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import socket
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.io import shard_writer
from dtnt_pipeline.io.atomic import temp_path, write_json_atomic
from dtnt_pipeline.runner.executor import make_executor
from dtnt_pipeline.runner.manifest import read_manifest, read_partial_manifests
from dtnt_pipeline.runner.options import RunOptions
from dtnt_pipeline.runner.shards import ShardOutput, ShardTask, shard_path
from dtnt_pipeline.schemas import pseudo_labels as PL
from dtnt_pipeline.vectors import run as vectors_run
from dtnt_pipeline.vectors.run import PreprocessConfig, process_shard, run_preprocess
from dtnt_pipeline.workdir import GOALS, VECTORS, WorkDir
from tests.support import invoke, same_table, stage_rows

SHARD_SIZE = 7  # 43 samples -> 7 shards
NUM_SHARDS = 7


def _config(av1_dir: Path, **changes: object) -> PreprocessConfig:
    fields: dict = {
        "format": "argoverse1",
        "inputs": (str(av1_dir),),
        "map_dir": str(av1_dir / "map_files"),
        "shard_size": SHARD_SIZE,
    }
    return PreprocessConfig(**{**fields, **changes})


def _cli(av1_dir: Path, work: Path, *extra: str) -> tuple[int, str]:
    base = ["preprocess", "--format", "argoverse1", "--input", str(av1_dir), "--map-dir", str(av1_dir / "map_files")]
    return invoke([*base, "--data", str(work), "--shard-size", str(SHARD_SIZE), *extra])


@pytest.fixture(scope="module")
def reference(av1_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`vectors/` of one uninterrupted serial run: what every other way of running must reproduce."""
    work = tmp_path_factory.mktemp("reference")
    result = run_preprocess(_config(av1_dir), work, RunOptions(progress=False))
    assert result.num_rows == 43 and result.num_shards == NUM_SHARDS
    return WorkDir(work).vectors


def _names(directory: Path, pattern: str) -> list[str]:
    return sorted(p.name for p in directory.glob(pattern))


def _assert_same_output(out: Path, reference: Path) -> None:
    """Byte-identical shards, error log and manifest; every sample exactly once."""
    for i in range(NUM_SHARDS):
        assert shard_path(out, i).read_bytes() == shard_path(reference, i).read_bytes(), i
    assert _names(out, "part-*") == _names(reference, "part-*")
    assert (out / "_errors.jsonl").read_bytes() == (reference / "_errors.jsonl").read_bytes()
    assert read_manifest(out) == read_manifest(reference)
    rows = stage_rows(out)
    ids = rows.column("sample_id").to_pylist()
    assert len(ids) == len(set(ids)) == 43 and same_table(rows, stage_rows(reference))
    assert not list(out.glob(".*.incomplete"))


# --- dask ---------------------------------------------------------------------------------------------------


def test_dask_local_cluster_gives_the_same_shards(
    av1_dir: Path, reference: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from distributed import LocalCluster

    from dtnt_pipeline.runner.dask_executor import DaskExecutor

    cluster = LocalCluster(  # threads, but over TCP on loopback: tasks and results are still serialised
        n_workers=2,
        threads_per_worker=1,
        processes=False,
        protocol="tcp://",
        host="127.0.0.1",
        dashboard_address=None,
        local_directory=str(tmp_path / "dask-scratch"),
    )
    with cluster:
        executor = DaskExecutor(cluster.scheduler_address)
        result = run_preprocess(_config(av1_dir), tmp_path / "work", RunOptions(executor=executor, progress=False))
        assert result.num_rows == 43 and result.num_shards == NUM_SHARDS
        _assert_same_output(WorkDir(tmp_path / "work").vectors, reference)
        # errors are per task: a worker's full disk comes back as that task's StageError (the workers are threads
        # of this process here, so the patched writer reaches them)
        monkeypatch.setattr(shard_writer.ShardWriter, "commit", _disk_full_at_shard_2(shard_writer.ShardWriter.commit))
        with pytest.raises(StageError, match="No space left on device"):
            run_preprocess(_config(av1_dir), tmp_path / "full", RunOptions(executor=executor, progress=False))
    assert not shard_path(WorkDir(tmp_path / "full").vectors, 2).exists()


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_dask_unreachable_missing_or_uninstalled_is_a_clear_error(
    av1_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import dask

    from dtnt_pipeline.runner.dask_executor import DaskExecutor

    address = f"tcp://127.0.0.1:{_free_port()}"
    with pytest.raises(StageError, match=rf"cannot reach the dask scheduler at {address}.*dask worker"):
        list(DaskExecutor(address, connect_timeout_s=0.5).map(str, [1]))
    with dask.config.set({"distributed.comm.timeouts.connect": "0.5s"}):
        code, out = _cli(av1_dir, tmp_path / "work", "--executor", "dask", "--scheduler", address)
    assert code == 1 and f"error: cannot reach the dask scheduler at {address}" in out and "Traceback" not in out
    code, out = _cli(av1_dir, tmp_path / "work", "--executor", "dask")
    assert code == 1 and "error: --executor dask needs --scheduler tcp://HOST:PORT" in out
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(StageError, match=r"not installed: pip install 'dtnt-pipeline\[dask\]'"):
        make_executor("dask", scheduler=address)


# --- array jobs and merge-manifests ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def split_run(av1_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str]]:
    """`vectors/` written by 3 independent jobs through the CLI, and the CLI output of each job."""
    work = tmp_path_factory.mktemp("split")
    outputs = []
    for index in range(3):
        assert not (WorkDir(work).vectors / "_manifest.json").exists()  # jobs never write the stage manifest...
        code, out = _cli(av1_dir, work, "--shard-index", str(index), "--num-shards", "3")
        assert code == 0, out
        outputs.append(out)
    return WorkDir(work).vectors, outputs  # ...except the last one, which merges


def test_array_jobs_cover_every_input_once_and_merge_like_one_run(split_run: tuple, reference: Path) -> None:
    out, outputs = split_run
    assert "_manifest.shard-0-of-3.json written; when every job has finished run `dtnt merge-manifests" in outputs[0]
    assert "every job has finished" in outputs[2]
    jobs = read_partial_manifests(out)
    assert sorted(jobs) == [(0, 3), (1, 3), (2, 3)]
    names = [entry["name"] for manifest in jobs.values() for entry in manifest["shards"]]
    assert sorted(names) == [f"part-{i:05d}.parquet" for i in range(NUM_SHARDS)]  # each shard in one job only
    assert sum(m["counts"]["inputs"] for m in jobs.values()) == 43
    _assert_same_output(out, reference)


def test_merge_manifests_cli_is_idempotent(split_run: tuple, reference: Path, tmp_path: Path) -> None:
    out = WorkDir(tmp_path).vectors
    shutil.copytree(split_run[0], out)
    (out / "_manifest.json").unlink()
    (out / "_errors.jsonl").unlink()
    for _ in range(2):
        code, text = invoke(["merge-manifests", "--stage-dir", str(out)])
        assert code == 0 and "complete, 43 rows from 43 inputs in 7 shards, 0 skipped" in text
    _assert_same_output(out, reference)


def _break_missing_shard(out: Path) -> str:
    shard_path(out, 4).unlink()
    return "lacks 1 of 7 planned shards: part-00004.parquet (job 1)"


def _break_stray_shard(out: Path) -> str:
    shutil.copy(shard_path(out, 0), shard_path(out, 9))
    return "stray shard(s) that no job planned: part-00009.parquet"


def _break_missing_job(out: Path) -> str:
    (out / "_manifest.shard-2-of-3.json").unlink()
    return "job(s) 2 of 3 have no manifest"


def _break_unfinished_job(out: Path) -> str:
    path = out / "_manifest.shard-1-of-3.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "complete": False}))
    return "_manifest.shard-1-of-3.json did not finish"


def _break_config(out: Path) -> str:
    path = out / "_manifest.shard-0-of-3.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "config_hash": "0123456789abcdef"}))
    return "disagree on config_hash (0123456789abcdef in job(s) 0;"


@pytest.mark.parametrize(
    "damage",
    [_break_missing_shard, _break_stray_shard, _break_missing_job, _break_unfinished_job, _break_config],
)
def test_merge_manifests_refuses_an_incomplete_or_mixed_stage(split_run: tuple, tmp_path: Path, damage) -> None:
    out = WorkDir(tmp_path).vectors
    shutil.copytree(split_run[0], out)
    expected = damage(out)
    code, text = invoke(["merge-manifests", "--stage-dir", str(out)])
    assert code == 1 and "error: " in text and expected in text and "Traceback" not in text, text


def test_a_job_with_another_config_is_refused_then_overwrites_only_its_own(
    av1_dir: Path, split_run: tuple, tmp_path: Path
) -> None:
    work = tmp_path / "work"
    shutil.copytree(split_run[0], WorkDir(work).vectors)
    other = ["--shard-index", "1", "--num-shards", "3", "--window-m", "40"]
    code, text = _cli(av1_dir, work, *other)
    assert code == 1 and "different configuration" in text
    before = {i: shard_path(WorkDir(work).vectors, i).read_bytes() for i in (0, 2, 3)}
    code, text = _cli(av1_dir, work, *other, "--overwrite")
    assert code == 0 and "run `dtnt merge-manifests" in text  # the jobs now disagree: no merge
    assert not (WorkDir(work).vectors / "_manifest.json").exists()
    assert before == {i: shard_path(WorkDir(work).vectors, i).read_bytes() for i in (0, 2, 3)}
    code, text = invoke(["merge-manifests", "--stage-dir", str(WorkDir(work).vectors)])
    assert code == 1 and "disagree on config_hash" in text
    code, text = _cli(av1_dir, work, "--shard-index", "1")
    assert code == 1 and "--shard-index needs --num-shards" in text


# --- faults -------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class KillOnce:
    """A stage's process_shard (`real`), except that the worker given shard `index` first leaves a half-written
    shard behind and SIGKILLs itself, once (the flag file remembers). Never kills the test process itself."""

    flag: str
    index: int
    parent_pid: int
    real: Callable[[ShardTask], ShardOutput] = process_shard

    def __call__(self, task: ShardTask) -> ShardOutput:
        """Die on the chosen shard the first time; otherwise the real process_shard."""
        if task.index == self.index and not os.path.exists(self.flag):
            if os.getpid() == self.parent_pid:
                raise RuntimeError("KillOnce must run in a worker process")
            Path(self.flag).write_text(str(os.getpid()))
            temp_path(shard_path(Path(task.out_dir), task.index)).write_bytes(b"PAR1 half a shard")
            os.kill(os.getpid(), signal.SIGKILL)
        return self.real(task)


def _pittsburgh(av1_dir: Path, tmp_path: Path) -> list[str]:
    """CLI options for the 21 Pittsburgh samples, with a map directory holding only the (smaller) PIT map."""
    maps = tmp_path / "pit-map"
    maps.mkdir()
    pit_map = next((av1_dir / "map_files").glob("pruned_argoverse_PIT_*.xml"))
    (maps / pit_map.name).symlink_to(pit_map)
    csvs = [p for p in sorted(av1_dir.rglob("*.csv")) if p.read_text().splitlines()[1].endswith(",PIT")]
    assert len(csvs) == 21
    options = ["preprocess", "--format", "argoverse1", "--map-dir", str(maps), "--shard-size", "4"]
    return options + [arg for csv in csvs for arg in ("--input", str(csv))]


def test_sigkilled_worker_then_rerun_gives_the_same_rows(
    av1_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    base = _pittsburgh(av1_dir, tmp_path)
    code, out = invoke([*base, "--data", str(tmp_path / "uninterrupted")])
    assert code == 0 and "21 samples written from 21 inputs" in out, out
    expected = WorkDir(tmp_path / "uninterrupted").vectors
    flag = tmp_path / "killed"
    monkeypatch.setattr(vectors_run, "process_shard", KillOnce(str(flag), 3, os.getpid()))
    out_dir = WorkDir(tmp_path / "work").vectors
    command = [*base, "--data", str(tmp_path / "work"), "--workers", "2"]
    code, out = invoke(command)
    assert flag.exists(), "the worker was not killed"
    assert code == 1 and "error: a worker process died" in out and "run the same command again" in out, out
    assert "Traceback" not in out and not shard_path(out_dir, 3).exists()
    assert read_manifest(out_dir)["complete"] is False
    code, out = invoke(command)
    assert code == 0 and "21 samples written from 21 inputs" in out, out
    assert _names(out_dir, "part-*") == _names(expected, "part-*")
    for path in expected.glob("part-*.parquet"):
        assert (out_dir / path.name).read_bytes() == path.read_bytes(), path.name
    assert read_manifest(out_dir) == read_manifest(expected) and not list(out_dir.glob(".*.incomplete"))
    ids = stage_rows(out_dir).column("sample_id").to_pylist()
    assert len(ids) == len(set(ids)) == 21


def test_sigkilled_pseudo_label_worker_then_rerun_gives_the_same_rows(
    av1_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dtnt_pipeline.model.stage1_net import Stage1Config
    from dtnt_pipeline.pseudolabel import goal_sets as pl_run
    from dtnt_pipeline.train.configs import Stage1TrainConfig
    from dtnt_pipeline.train.stage1_trainer import train_stage1
    from tests.support import av1_work_dir

    shared = av1_work_dir(tmp_path, av1_dir, "av1_16x4", limit=16, shard_size=4)  # 4 shards
    train_stage1(
        shared, tmp_path / "s1", Stage1TrainConfig(epochs=1, batch_size=8, device="cpu"), Stage1Config(hidden=8)
    )
    works = {}
    checkpoint = str(tmp_path / "s1" / "model.pt")
    for name in ("uninterrupted", "work"):
        for stage in (VECTORS.name, GOALS.name):
            shutil.copytree(shared / stage, tmp_path / name / stage)
        works[name] = ["pseudo-label", "--data", str(tmp_path / name), "--checkpoint", checkpoint,
                       "--max-evals", "100", "--k", "3", "--device", "cpu"]  # fmt: skip
    code, out = invoke(works["uninterrupted"])
    assert code == 0, out
    expected = WorkDir(tmp_path / "uninterrupted").pseudo_labels
    flag = tmp_path / "killed"
    monkeypatch.setattr(pl_run, "process_shard", KillOnce(str(flag), 2, os.getpid(), pl_run.process_shard))
    out_dir = WorkDir(tmp_path / "work").pseudo_labels
    code, out = invoke([*works["work"], "--workers", "2"])
    assert flag.exists(), "the worker was not killed"
    assert code == 1 and "error: a worker process died" in out and "run the same command again" in out, out
    assert "Traceback" not in out and not shard_path(out_dir, 2).exists()
    code, out = invoke([*works["work"], "--workers", "2"])
    assert code == 0 and "16 pseudo-labels written from 16 inputs" in out, out
    assert _names(out_dir, "part-*") == _names(expected, "part-*")
    for path in expected.glob("part-*.parquet"):  # every column but the optimiser's wall-clock time
        a, b = (pq.read_table(f).drop_columns([PL.TIME_MS]) for f in (out_dir / path.name, path))
        assert same_table(a, b), path.name
    ids = stage_rows(out_dir).column("sample_id").to_pylist()
    assert len(ids) == len(set(ids)) == 16 and not list(out_dir.glob(".*.incomplete"))


def _disk_full_at_shard_2(real_commit: Callable[..., object]) -> Callable[..., object]:
    """A shard commit that finds the disk full half-way through shard 2 (and commits the others normally)."""

    def commit(self: shard_writer.ShardWriter, metadata: object = None, record_path: object = None) -> object:
        if "part-00002" in str(self.path):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.path))
        return real_commit(self, metadata, record_path)

    return commit


def test_full_disk_is_a_clear_error_and_keeps_earlier_shards(
    av1_dir: Path, reference: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(shard_writer.ShardWriter, "commit", _disk_full_at_shard_2(shard_writer.ShardWriter.commit))
    out_dir = WorkDir(tmp_path / "work").vectors
    code, out = _cli(av1_dir, tmp_path / "work")
    assert code == 1 and f"error: cannot write to {out_dir}: No space left on device" in out, out
    assert "Traceback" not in out and not list(out_dir.glob(".*.incomplete"))
    assert _names(out_dir, "part-*.parquet") == ["part-00000.parquet", "part-00001.parquet"]
    for i in (0, 1):
        assert shard_path(out_dir, i).read_bytes() == shard_path(reference, i).read_bytes()
    monkeypatch.undo()
    code, out = _cli(av1_dir, tmp_path / "work")
    assert code == 0 and "2 shards reused" in out
    _assert_same_output(out_dir, reference)


def test_unwritable_output_directory_is_a_clear_error(av1_dir: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "a-regular-file"  # root may write anywhere, but not below a file
    blocker.write_text("")
    code, out = _cli(av1_dir, blocker / "work")
    expected = f"error: cannot create output directory {WorkDir(blocker / 'work').vectors}: Not a directory"
    assert code == 1 and expected in out and "Traceback" not in out, out


def test_concurrent_atomic_writers_never_collide(tmp_path: Path) -> None:
    target = tmp_path / "_manifest.json"
    payloads = [{"writer": i, "padding": "x" * 20_000} for i in range(4)]

    def write_many(payload: dict) -> None:
        for _ in range(25):
            write_json_atomic(target, payload)

    with ThreadPoolExecutor(4) as pool:
        list(pool.map(write_many, payloads))
    assert json.loads(target.read_text()) in payloads
    assert list(tmp_path.iterdir()) == [target]
