"""bench/throughput/compare.sh (issue 28) against HEAD itself at a tiny size: every figure measured for both sides,
the goal counts equal (the same data), the table complete; and its summary helpers on hand-made figures."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from bench.throughput.compare import RATES, medians, missing, table

REPO = Path(__file__).resolve().parents[2]


def _figures(scale: float) -> dict[str, dict[str, float]]:
    rates = {name: {"wall": 10.0 * scale, "cpu": 20.0 * scale} for name in RATES}
    return {**rates, "goals": {"generated": 3.0, "kept": 2.0}}


def test_missing_names_every_zero_or_absent_figure() -> None:
    figures = _figures(1.0)
    assert missing(figures) == []
    figures["collate"]["cpu"] = 0.0
    del figures["preprocess"]
    figures["goals"].pop("kept")
    assert missing(figures) == ["collate cpu", "preprocess wall", "preprocess cpu", "goals kept"]


def test_medians_take_each_figure_over_the_rounds_and_count_a_lacking_round_as_zero() -> None:
    rounds = [_figures(1.0), _figures(3.0), _figures(2.0)]
    del rounds[2]["train"]
    out = medians(rounds)
    assert out["collate"] == {"wall": 20.0, "cpu": 40.0}
    assert out["train"] == {"wall": 10.0, "cpu": 20.0}  # median of 10, 30 and the missing round's 0
    assert out["goals"] == {"generated": 3.0, "kept": 2.0}


def test_table_gives_here_over_rev_per_wall_and_cpu_second() -> None:
    rows = table(("abc", "here"), _figures(1.0), _figures(2.5))
    train = next(r for r in rows if r.startswith("| stage-1 training step"))
    assert train.rstrip(" |").split(" | ")[1:7] == ["10", "25", "2.50x", "20", "50", "2.50x"]
    assert rows[-1].startswith("| goal candidates per sample, kept | 2 | 2 | 1.00x")
    assert table(("abc", "here"), {}, _figures(1.0))[2].count("n/a") == 2  # no division by a zero figure


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("git") is None or not (REPO / ".git").exists(), reason="needs a git checkout")
def test_compare_against_head_measures_every_figure_on_the_same_data(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHON": sys.executable}
    command = ["bash", str(REPO / "bench" / "throughput" / "compare.sh"), "HEAD", "--scenes", "6", "--rounds", "1",
               "--batch-size", "4", "--hidden", "16", "--steps", "1", "--preprocess-repeat", "1"]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=900, check=False)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "data: shared" in done.stdout  # HEAD reads this tree's shards
    rows = {r.split(" | ")[0].lstrip("| "): r.split(" | ")[1:] for r in done.stdout.splitlines() if r.startswith("| ")}
    for name in ("stage-1 training step", "stage-1 inference", "collate (Arrow", "preprocess AV1"):
        cells = next(v for k, v in rows.items() if k.startswith(name))
        assert all(float(c.replace(",", "")) > 0 for c in (cells[0], cells[1], cells[3], cells[4])), cells
        assert all(re.fullmatch(r"\d+\.\d\dx", c.strip(" |")) for c in (cells[2], cells[5])), cells
    for key in ("generated", "kept"):
        cells = rows[f"goal candidates per sample, {key}"]
        assert cells[0] == cells[1] and float(cells[0].replace(",", "")) > 0 and cells[2] == "1.00x"
    listed = subprocess.run(["git", "worktree", "list"], cwd=REPO, capture_output=True, text=True, check=True)
    assert "dtnt-compare-" not in listed.stdout  # the temporary worktree is gone
