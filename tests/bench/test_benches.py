"""Every bench in bench/throughput (and bench/experiments/precision.py's check) runs at a tiny size on the generated
data in data_samples/, exits 0 and prints non-zero figures; on no input (or a zero size) it exits non-zero with a
message instead of printing 0 samples per second (issue 26 part 5: the preprocess bench timed a lazy generator).
The larger ones (predict, predict_e2e, train_ddp, memory_waymo) are marked slow."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pyarrow as pa
import pytest
from bench.common import consume_rows, measured

from tests.support import invoke

REPO = Path(__file__).resolve().parents[2]
SAMPLES = REPO / "data_samples"
NUMBER = r"([0-9][0-9,.]*)"


def bench(module: str, *args: str, timeout: int = 600) -> subprocess.CompletedProcess[str]:
    """`python -m bench.<module> ARGS` from the repository root, one thread; its completed process."""
    env = {**os.environ, "PYTHONPATH": f"{REPO / 'src'}{os.pathsep}{REPO}", "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", f"bench.{module}", *args]
    return subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout, check=False)


def ok(done: subprocess.CompletedProcess[str]) -> str:
    """The stdout of a bench that exited 0 (else the test fails with its output)."""
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stdout


def refused(done: subprocess.CompletedProcess[str], message: str) -> None:
    """The bench exited non-zero with `message` on stderr (SystemExit's text), not a traceback."""
    assert done.returncode != 0, done.stdout[-2000:]
    assert message in done.stderr and "Traceback" not in done.stderr, done.stderr[-2000:]


def figures(pattern: str, text: str) -> list[float]:
    """Every number the regex `pattern` (one NUMBER group) captures in `text`; fails when there is none."""
    found = [float(m.replace(",", "")) for m in re.findall(pattern, text)]
    assert found, f"no {pattern!r} in:\n{text}"
    return found


@pytest.fixture(scope="module")
def empty(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A samples folder with the three format folders and nothing in them."""
    root = tmp_path_factory.mktemp("no_samples")
    for name in ("argoverse1/map_files", "argoverse2", "waymo"):
        (root / name).mkdir(parents=True)
    return root


@pytest.fixture(scope="module")
def few(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A samples folder of 3 generated Argoverse 1 CSVs (links, + the city maps) and 1 Argoverse 2 scenario."""
    root = tmp_path_factory.mktemp("few_samples")
    (root / "argoverse1" / "data").mkdir(parents=True)
    (root / "argoverse1" / "map_files").symlink_to(SAMPLES / "argoverse1" / "map_files")
    for csv in sorted((SAMPLES / "argoverse1" / "data").glob("*.csv"))[:3]:
        (root / "argoverse1" / "data" / csv.name).symlink_to(csv)
    (root / "argoverse2").mkdir()
    scenario = sorted(p for p in (SAMPLES / "argoverse2").iterdir() if p.is_dir())[0]
    shutil.copytree(scenario, root / "argoverse2" / scenario.name)  # a copy: the reader does not follow links
    return root


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """vectors + goals of the 16 generated Argoverse 1 samples, a tiny stage 1 and a tiny set predictor on them."""
    work = tmp_path_factory.mktemp("bench") / "work"
    av1 = SAMPLES / "argoverse1"
    steps = [
        ["preprocess", "--format", "argoverse1", "--input", str(av1 / "data"), "--map-dir", str(av1 / "map_files"),
         "--data", str(work)],
        ["sample-goals", "--data", str(work)],
        ["train-stage1", "--data", str(work), "--out", str(work / "s1"), "--epochs", "1", "--hidden", "16",
         "--batch-size", "8", "--device", "cpu"],
        ["pseudo-label", "--data", str(work), "--checkpoint", str(work / "s1" / "model.pt"), "--max-evals", "100",
         "--device", "cpu"],
        ["train-setpred", "--data", str(work), "--checkpoint", str(work / "s1" / "model.pt"), "--out",
         str(work / "s2"), "--epochs", "1", "--hidden", "16", "--heads", "2", "--batch-size", "8", "--device", "cpu"],
    ]  # fmt: skip
    for args in steps:
        code, out = invoke([*args, "--workers", "1"] if args[0] in ("preprocess", "sample-goals") else args)
        assert code == 0, out
    return work


# --------------------------------------------------------------------------- the shared checks (bench/common.py)


def test_measured_is_the_rate_and_refuses_no_work() -> None:
    assert measured("x", 6, 2.0) == 3.0
    for count, seconds in ((0, 1.0), (5, 0.0), (5, -1.0), (float("nan"), 1.0), (5, float("inf"))):
        with pytest.raises(SystemExit, match=r"bench: x: measured no work"):
            measured("x", count, seconds)


def test_consume_rows_reads_the_streamed_batches() -> None:
    """The rows of a streaming shard output are counted by reading its lazy batches (the work they hold)."""
    read: list[int] = []

    def batches() -> Iterator[pa.Table]:
        for n in (2, 3):
            read.append(n)
            yield pa.table({"a": list(range(n))})

    class Output:
        table = pa.table({"a": [7]})

    lazy = Output()
    lazy.batches = batches()  # type: ignore[attr-defined]
    assert read == [] and consume_rows(lazy) == 1 + 2 + 3 and read == [2, 3]
    assert consume_rows(Output()) == 1  # an eager output: its table


# --------------------------------------------------------------------------- each bench, tiny, and on no input


def test_preprocess_bench_measures_rows_of_every_format(empty: Path) -> None:
    out = ok(bench("throughput.preprocess", "--real-samples", str(SAMPLES), "--repeat", "1"))
    assert min(figures(r"argoverse1: " + NUMBER + r" samples \(= scenarios\) per CPU second", out)) > 0
    for fmt in ("argoverse2", "waymo"):
        assert min(figures(fmt + r": " + NUMBER + r" samples per CPU second", out)) > 0
    refused(bench("throughput.preprocess", "--real-samples", str(empty), "--repeat", "1"), "bench: argoverse1")
    only_maps = empty.parent / "maps_only"
    (only_maps / "argoverse1").mkdir(parents=True)
    (only_maps / "argoverse1" / "map_files").symlink_to(SAMPLES / "argoverse1" / "map_files")
    refused(bench("throughput.preprocess", "--real-samples", str(only_maps), "--repeat", "1"), "no *.csv")


def test_goals_bench(few: Path, empty: Path) -> None:
    out = ok(bench("throughput.goals", "--real-samples", str(few), "--rounds", "1", "--repeat", "1"))
    assert out.startswith("3 real Argoverse 1 samples")
    rows = [line for line in out.splitlines() if line.startswith("| ") and "samples/s" not in line]
    assert len(rows) == 11  # 8 Argoverse 1 rows + 3 Argoverse 2 regions
    for row in rows:
        cells = [float(c) for c in row.strip("|").split("|")[1:]]
        assert min(cells) > 0, row
    refused(bench("throughput.goals", "--real-samples", str(empty), "--rounds", "1"), "bench: goals")


def test_av2_read_bench(empty: Path) -> None:
    out = ok(bench("throughput.av2_read", "--input", str(SAMPLES / "argoverse2"), "--repeat", "1", "--rounds", "1"))
    assert "inputs: 12 scenario(s)" in out
    assert min(figures(r"scenarios per CPU second: best " + NUMBER, out)) > 0
    refused(bench("throughput.av2_read", "--input", str(empty / "argoverse2")), "no scenario_*.parquet")


def test_waymo_read_bench() -> None:
    record = str(next((SAMPLES / "waymo").glob("*.tfrecord*")))
    out = ok(bench("throughput.waymo_read", "--sample", record, "--copies", "2", "--rounds", "1"))
    assert len(rates := figures(NUMBER + r" records/s", out)) == 4 and min(rates) > 0
    refused(bench("throughput.waymo_read", "--sample", record, "--copies", "0"), "at least 1")


def test_synth_bench() -> None:
    out = ok(bench("throughput.synth", "--scenarios", "2", "--per-format", "1", "--workers", "1"))
    assert min(figures(NUMBER + r" per CPU second", out)) > 0 and len(figures(r"\(" + NUMBER + " per CPU", out)) == 3
    refused(bench("throughput.synth", "--scenarios", "0"), "at least 1")


def test_optimizer_bench() -> None:
    out = ok(bench("throughput.optimizer", "--count", "1", "--budgets", "20", "--milp-time-limit", "5"))
    assert "1/1 synth-000" in out
    refused(bench("throughput.optimizer", "--count", "0"), "bench: optimizer: no heatmap")


def test_train_bench(work: Path) -> None:
    args = ["--data", str(work), "--threads", "1", "--batch-size", "4", "--hidden", "16", "--steps", "1"]
    out = ok(bench("throughput.train", *args, "--e2e-copies", "1"))
    assert min(figures(r"(?:train|inference) " + NUMBER + " samples/s", out)) > 0
    assert min(figures(r"epoch end to end " + NUMBER + " samples/s", out)) > 0
    assert min(figures(r"finite check " + NUMBER + " CPU ms/step", out)) > 0
    refused(bench("throughput.train", *args[:-2], "--batch-size", "0"), "bench: train")


def test_memory_bench(empty: Path) -> None:
    args = ["--sizes", "3", "--workers", "1", "--stages", "preprocess", "sample-goals"]
    out = ok(bench("throughput.memory", "--real-samples", str(SAMPLES), *args))
    rows = [line for line in out.splitlines() if re.match(r"\| (preprocess|sample-goals) \| 3 \|", line)]
    assert len(rows) == 4 and all(int(row.split("|")[4]) > 0 for row in rows)  # each printed twice; MiB > 0
    refused(bench("throughput.memory", "--real-samples", str(SAMPLES), "--sizes", "0"), "bench: memory")


def test_predict_online_bench(empty: Path, tmp_path: Path) -> None:
    """Batch-1 CPU and wall percentiles of the default set predictor, every figure non-zero; no samples refused."""
    args = ["--real-samples", str(SAMPLES), "--repeat", "1", "--train-epochs", "1", "--hidden", "16", "--limit", "3"]
    out = ok(bench("throughput.predict_online", *args))
    assert "3 samples x 1" in out
    cpu = figures(r"CPU p50 " + NUMBER, out) + figures(r"CPU p50 [0-9.]+, p90 " + NUMBER, out)
    wall = figures(r"\(wall\) p50 " + NUMBER, out) + figures(r"\(wall\) p50 [0-9.]+, p90 " + NUMBER, out)
    assert len(cpu) == 2 and min(cpu) > 0 and cpu[0] <= cpu[1] and len(wall) == 2 and min(wall) > 0
    assert len(figures(r"(?:collate|stage1|select|complete) " + NUMBER, out)) == 4
    assert re.search(r"target p90 CPU < 15 ms: (met|NOT met)", out)
    refused(bench("throughput.predict_online", "--real-samples", str(empty)), "bench: predict")


def test_predict_online_summary_and_untrained_model(tmp_path: Path) -> None:
    from bench.throughput.predict_online import STEPS, stage1_model, summary

    runs = [{**dict.fromkeys(STEPS, k / 1000), "cpu": k / 1000, "wall": 2 * k / 1000} for k in range(1, 11)]
    s = summary(runs)  # 1..10 ms: numpy's linear percentiles, hand-worked
    assert s["cpu_p50"] == pytest.approx(5.5) and s["cpu_p90"] == pytest.approx(9.1) and s["cpu_max"] == 10
    assert s["wall_p90"] == pytest.approx(18.2) and s["select"] == pytest.approx(5.5)
    model = stage1_model(tmp_path, tmp_path, 0, 16)  # untrained: no training run, the asked width
    assert model.config.hidden == 16 and not (tmp_path / "stage1").exists()


@pytest.mark.slow
def test_predict_bench(empty: Path) -> None:
    out = ok(bench("throughput.predict", "--real-samples", str(SAMPLES), "--repeat", "1", "--train-epochs", "1"))
    rows = [row for row in out.splitlines() if "(ms/sample)" in row or "(samples/s)" in row]
    assert len(rows) == 2 * (5 + 4)  # two stage-1 models: 5 selectors at batch 1, 4 at batch 64
    assert min(float(row.split("|")[8]) for row in rows) > 0  # the total column
    refused(bench("throughput.predict", "--real-samples", str(empty)), "bench: predict")


@pytest.mark.slow
def test_predict_e2e_bench(work: Path) -> None:
    args = ["--data", str(work), "--checkpoint", str(work / "s2" / "model.pt"), "--workers", "1", "--repeat", "1"]
    out = ok(bench("throughput.predict_e2e", *args))
    assert min(figures(r"workers 1: " + NUMBER + " samples/s wall", out)) > 0 and "(16 samples in" in out


@pytest.mark.slow
def test_train_ddp_bench(work: Path) -> None:
    args = ["--data", str(work), "--copies", "1", "--nproc", "1", "--epochs", "1", "--hidden", "16"]
    out = ok(bench("throughput.train_ddp", *args))
    assert len(rates := figures(": " + NUMBER + " samples/s", out)) == 3 and min(rates) > 0


@pytest.mark.slow
def test_memory_waymo_bench() -> None:
    args = ["--scenarios-per-file", "2", "--files", "1", "--workers", "1", "--stages", "preprocess", "sample-goals"]
    out = ok(bench("throughput.memory_waymo", *args))
    rows = [line for line in out.splitlines() if re.match(r"\| (preprocess|sample-goals) \| 1 \|", line)]
    assert len(rows) == 4 and all(int(row.split("|")[5]) > 0 for row in rows)
