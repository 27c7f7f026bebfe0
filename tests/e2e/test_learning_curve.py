"""bench/experiments/learning_curve.py (issue 25 part 1) end to end at a tiny size: the table holds one row per
size, the figure is a PNG, a second run resumes without running any command, and the fit's crossing is the
hand-worked one."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from bench.experiments import learning_curve as lc

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_the_curve_end_to_end_at_a_tiny_size_and_its_resume(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    args = lc.parse(["--out", str(tmp_path), "--sizes", "40,20", "--val", "10", "--stage1-epochs", "1",
                     "--setpred-epochs", "1", "--hidden", "16", "--time-ms", "5", "--pseudo-max-evals", "200",
                     "--train-futures", "1"])  # fmt: skip
    payload = lc.run(args)
    table = (tmp_path / "learning_curve.md").read_text()
    rows = [line for line in table.splitlines() if line.startswith("| 20 |") or line.startswith("| 40 |")]
    assert [r.split(" | ")[0] for r in rows] == ["| 20", "| 40"]  # one row per size, smallest first
    assert (tmp_path / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [r["size"] for r in payload["rows"]] == [20, 40]
    assert set(payload["baselines"]) == {"NMS (best MR threshold)", "optimiser, 5 ms", "optimiser, 6,000 evaluations"}
    for r in payload["rows"]:
        opt = payload["baselines"]["optimiser, 5 ms"]["MR"]
        assert 0 <= r["setpred"]["MR"] <= 1 and r["ratio"] == (r["setpred"]["MR"] / opt if opt else math.inf)
    # nested training sets: the 20-scenario set is the first 20 files of the 40-scenario one
    small = sorted(p.name for p in (tmp_path / "train_20" / "input").iterdir())
    assert small == [f"{i}.csv" for i in sorted(range(1, 21), key=str)]
    assert all((tmp_path / "train_20" / "input" / n).resolve() == (tmp_path / "train_40" / "input" / n).resolve()
               for n in small)  # fmt: skip
    assert json.loads((tmp_path / "learning_curve.json").read_text())["sizes"] == [20, 40]

    def refuse(*cmd: str) -> None:
        raise AssertionError(f"resumed run ran dtnt {cmd[0]}")

    monkeypatch.setattr(lc, "dtnt", refuse)
    assert lc.run(args)["rows"] == payload["rows"]  # every stage complete: nothing runs again


def test_the_fit_crosses_where_worked_by_hand() -> None:
    # ratio 1.5 at 1,000 and 1.3 at 10,000: -0.2 per decade, so 1.1 two decades on, at 100,000
    fit = lc.fit_crossing([1000, 10000], [1.5, 1.3])
    assert fit["crossing_n"] == pytest.approx(100_000, rel=1e-9) and fit["b"] == pytest.approx(-0.2 / math.log(10))
    assert lc.fit_crossing([1000, 10000], [1.3, 1.4])["crossing_n"] is None  # rising: no crossing
    assert lc.fit_crossing([1000], [1.3])["b"] is None
