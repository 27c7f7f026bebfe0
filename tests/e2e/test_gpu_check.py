"""bench/gpu_check.sh in its CPU mode, small, so that the prepared GPU check cannot rot."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_gpu_check_script_runs_every_step_in_cpu_mode(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHON": sys.executable, "PYTHONPATH": f"{REPO / 'src'}{os.pathsep}{REPO}"}
    command = ["bash", str(REPO / "bench" / "gpu_check.sh"), "--cpu", str(tmp_path / "check"), "--scenarios", "16"]
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=1200, check=False)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = json.loads((tmp_path / "check" / "gpu_check.json").read_text())
    stage1, stage2, ddp = report["stage1"], report["stage2"], report["data_parallel"]
    # the same start on the same device: the same first epoch, to the last digit
    assert stage1["loss_rel_diff"] == 0.0 and stage1["resumed_epochs"] == [2, 2]
    assert stage2["prediction_max_abs_diff_m"] == 0.0 and stage2["predict_ms_per_sample_device"] > 0
    assert ddp["kind"] == "1-rank gloo" and ddp["epochs"] == 3
    assert done.stdout.count(": ok ") == 3
