"""The optimiser's per-sample caps (docs/bounds.md), held by the one table of bounds (dtnt_pipeline.bounds):
each setting is accepted at its documented limit and refused just above it, by name, by the settings themselves
(so pseudo-label, predict --selector optimize and the ablation refuse it before any work) and on the command line
(a usage error that shows the range in --help)."""

from __future__ import annotations

import dataclasses

import pytest
from click.testing import CliRunner

from dtnt_pipeline.bounds import MAX_NMS_THRESHOLDS, BoundError
from dtnt_pipeline.cli import main as cli
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.evaluation.ablation import AblationConfig, check_ablation_bounds
from dtnt_pipeline.optimize.settings import DEFAULT_BUDGET, DEFAULT_OBJECTIVE
from dtnt_pipeline.predict.selectors import make_selector

# (field, the limit docs/bounds.md documents, the smallest refused value above it)
CASES = [("time_ms", 60_000.0, 60_000.001), ("max_evals", 10_000_000, 10_000_001), ("k", 64, 65),
         ("subdivide", 10, 11)]  # fmt: skip


def test_the_defaults_pass() -> None:
    AblationConfig()
    check_ablation_bounds(AblationConfig())


@pytest.mark.parametrize(("name", "limit", "above"), CASES)
def test_each_setting_at_and_above_its_limit(name: str, limit: float, above: float) -> None:
    owner = DEFAULT_BUDGET if name in ("time_ms", "max_evals") else DEFAULT_OBJECTIVE  # the Budget or the Objective
    dataclasses.replace(owner, **{name: limit})
    make_selector("optimize", **{name: limit})
    for build in (lambda: dataclasses.replace(owner, **{name: above}),
                  lambda: make_selector("optimize", **{name: above})):  # fmt: skip
        with pytest.raises(BoundError, match=rf"{name} must be an? .* <= {int(limit)}:") as info:
            build()
        assert isinstance(info.value, StageError) and f"{above!r} is out of range" in str(info.value)


@pytest.mark.parametrize(("args", "option", "shown"), [
    (["pseudo-label", "--time-ms", "60000.001"], "--time-ms", "0<x<=60000"),
    (["pseudo-label", "--max-evals", "10000001"], "--max-evals", "1<=x<=10000000"),
    (["predict", "--k", "65"], "--k", "1<=x<=64"),
])  # fmt: skip
def test_the_command_line_refuses_above_the_cap_and_shows_it(args: list[str], option: str, shown: str) -> None:
    result = CliRunner().invoke(cli, [*args, "--data", "nowhere", "--checkpoint", "nowhere.pt"])
    assert result.exit_code == 2 and option in result.output and "out of range" in result.output
    assert shown in CliRunner().invoke(cli, [args[0], "--help"]).output.replace(" ", "").replace("\n", "")


def test_the_ablation_sweep_is_bounded() -> None:
    assert MAX_NMS_THRESHOLDS == 32  # docs/bounds.md
    check_ablation_bounds(AblationConfig(nms_thresholds_m=tuple(float(t) for t in range(MAX_NMS_THRESHOLDS))))
    with pytest.raises(StageError, match=f"{MAX_NMS_THRESHOLDS + 1} thresholds, above the limit"):
        AblationConfig(nms_thresholds_m=tuple(float(t) for t in range(MAX_NMS_THRESHOLDS + 1)))
    with pytest.raises(BoundError, match="time_ms"):
        AblationConfig(budget=dataclasses.replace(DEFAULT_BUDGET, time_ms=1e9))
