"""Progress lines for batch jobs: done/total, rate and ETA, at most one per --progress-interval, -q silences them."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import pytest

from dtnt_pipeline.runner.progress_log import IntervalFilter, ProgressLog, configure_logging, log_level
from dtnt_pipeline.synth.run import SynthConfig, run_synth
from tests.support import invoke

pytestmark = pytest.mark.usefixtures("one_torch_thread")


class Clock:
    """A settable clock (seconds)."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Collect(logging.Handler):
    def __init__(self, interval_s: float, clock: Clock) -> None:
        super().__init__()
        self.lines: list[str] = []
        self.addFilter(IntervalFilter(interval_s, clock))

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


def _logger(name: str, handler: logging.Handler) -> logging.Logger:
    logger = logging.getLogger(name)
    logger.handlers = [handler]
    logger.setLevel(logging.INFO)
    logger.propagate = False
    return logger


def test_line_reports_done_total_rate_and_eta() -> None:
    clock = Clock()
    handler = Collect(0.0, clock)
    bar = ProgressLog(40, "preprocess", "shard", initial=4, clock=clock, logger=_logger("t.line", handler))
    clock.now += 6.0
    bar.set_postfix(rows=96)
    bar.update(12)  # 12 shards in 6 s: 2 shards/s; 24 left: 12 s
    assert handler.lines == ["preprocess: 16/40 shards (40%), 2 shards/s, ETA 0:00:12, rows=96"]


def test_at_most_one_line_per_interval_plus_first_and_last() -> None:
    clock = Clock()
    handler = Collect(30.0, clock)
    bar = ProgressLog(10, "epoch 1/2", "sample", clock=clock, logger=_logger("t.interval", handler))
    for step in range(10):
        clock.now += 7.0  # updates at 7, 14, ... 70 s: the first, then once 30 s have passed, then the last
        bar.update(1)
        del step
    bar.close()
    done = [int(re.match(r"epoch 1/2: (\d+)/10", line)[1]) for line in handler.lines]  # type: ignore[index]
    assert done == [1, 6, 10]  # 7 s; 42 s (35 s after 7); 70 s is the final one (28 s after 42)
    other = ProgressLog(5, "epoch 2/2", "sample", clock=clock, logger=logging.getLogger("t.interval"))
    other.update(1)  # another task's first line is not held back by the first task's
    assert handler.lines[-1].startswith("epoch 2/2: 1/5")


def test_levels() -> None:
    assert log_level(0, True) == logging.WARNING
    assert log_level(0, False) == logging.INFO
    assert log_level(1, False) == logging.DEBUG


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("progress") / "raw"
    run_synth(SynthConfig(format="waymo", num_scenarios=6, out_dir=str(out), seed=1, num_futures=4, chunk_size=3))
    return out


def test_a_non_terminal_run_logs_progress_and_quiet_silences_it(raw: Path, tmp_path: Path) -> None:
    work = str(tmp_path / "work")
    base = ["preprocess", "--format", "waymo", "--input", str(raw), "--data", work, "--shard-size", "1"]
    code, out = invoke(["--progress-interval", "0", *base])
    assert code == 0, out
    lines = re.findall(r"INFO vectors: (\d+)/6 shards \(\d+%\), [\d.e+]+ shards/s, ETA \d+:\d\d:\d\d, rows=\d+", out)
    assert [int(n) for n in lines] == [1, 2, 3, 4, 5, 6]
    code, out = invoke(["--progress-interval", "3600", *base, "--overwrite"])
    assert code == 0 and [int(n) for n in re.findall(r"INFO vectors: (\d+)/6", out)] == [1, 6]
    code, out = invoke(["-q", *base, "--overwrite"])
    assert code == 0 and "INFO" not in out and "samples written" in out
    code, out = invoke(["sample-goals", "--data", work])
    assert code == 0 and re.search(r"INFO goals: 6/6 shards", out), out
    code, out = invoke(["--progress-interval", "0", "train-stage1", "--data", work, "--out", str(tmp_path / "run"),
                        "--epochs", "1", "--hidden", "16", "--batch-size", "2", "--device", "cpu"])  # fmt: skip
    assert code == 0, out
    assert re.search(r"INFO epoch 1/1: \d+/\d+ samples \(100%\), .* samples/s, ETA 0:00:00", out), out
    configure_logging()  # back to the defaults for the tests that follow
