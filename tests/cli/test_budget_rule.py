"""One rule for --time-ms and --max-evals in `dtnt pseudo-label`, `dtnt predict` and `dtnt ablation`
(optimize.settings.Budget.from_options, docs/cli.md's table), the same in their --help; and a predict
`_config.yaml` of the older format (where --max-evals replaced --time-ms) refused with the fix, while a file of
the current format, or an older one whose meaning did not change, replays its budget."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from dtnt_pipeline.cli import main
from dtnt_pipeline.cli.config_file import FORMAT_LINE, write_config
from dtnt_pipeline.optimize.settings import Budget

# (options, the budget they mean: worked out by hand from docs/cli.md's table, not by the rule's code)
RULE = [
    ([], Budget(time_ms=100.0, max_evals=None, seed=3)),
    (["--time-ms", "40"], Budget(time_ms=40.0, max_evals=None, seed=3)),
    (["--max-evals", "300"], Budget(time_ms=None, max_evals=300, seed=3)),
    (["--time-ms", "40", "--max-evals", "300"], Budget(time_ms=40.0, max_evals=300, seed=3)),
]
COMMANDS = ("pseudo-label", "predict", "ablation")


class Captured(Exception):  # noqa: N818 - not an error: the budget a command built, before any work
    """Raised in place of a command's work, carrying the budget it was given."""

    def __init__(self, budget: Budget) -> None:
        super().__init__("captured")
        self.budget = budget


def _stop_before_work(command: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Replace the command's work by raising Captured(its budget)."""
    if command == "pseudo-label":
        from dtnt_pipeline.pseudolabel import run as pl_run

        real = pl_run.PseudoLabelConfig

        def config(*args: Any, **kw: Any) -> None:  # run_pseudo_label builds it before stage 1 runs
            raise Captured(real(*args, **kw).budget)

        monkeypatch.setattr(pl_run, "PseudoLabelConfig", config)
    elif command == "predict":
        from dtnt_pipeline.predict import run

        def predict(data: Path, checkpoint: Path, out: Path, config: Any, *args: Any, **kw: Any) -> None:
            raise Captured(config.selector.budget)

        monkeypatch.setattr(run, "predict", predict)
    else:
        from dtnt_pipeline.evaluation import ablation

        def run_ablation(data: Path, checkpoint: Path, out: Path, config: Any, *args: Any, **kw: Any) -> None:
            raise Captured(config.budget)

        monkeypatch.setattr(ablation, "run_ablation", run_ablation)


def _args(command: str, tmp_path: Path) -> list[str]:
    checkpoint = tmp_path / "model.pt"
    checkpoint.write_bytes(b"not read: the command stops before it")
    common = ["--data", str(tmp_path), "--checkpoint", str(checkpoint), "--device", "cpu"]
    if command == "predict":
        return [command, *common, "--out", str(tmp_path / "p.parquet"), "--selector", "optimize", "--k", "6"]
    if command == "ablation":
        return [command, *common, "--out", str(tmp_path / "abl")]
    return [command, *common]


def _budget(args: list[str], command: str, monkeypatch: pytest.MonkeyPatch) -> Budget:
    _stop_before_work(command, monkeypatch)
    result = CliRunner().invoke(main, args)
    assert isinstance(result.exception, Captured), result.output
    return result.exception.budget


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize(("options", "want"), RULE)
def test_every_command_combines_the_options_by_one_rule(
    command: str, options: list[str], want: Budget, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    got = _budget([*_args(command, tmp_path), *options, "--seed", "3"], command, monkeypatch)
    assert got == want


@pytest.mark.parametrize("command", COMMANDS)
def test_the_help_states_the_rule(command: str) -> None:
    text = "".join(CliRunner().invoke(main, [command, "--help"]).output.split())  # click wraps anywhere
    for said in ("[default: 100, or none when --max-evals is given]; with --max-evals as well, the search stops at "
                 "whichever limit it reaches first.",
                 "a true cap; without --time-ms the result depends only on the data and --seed."):  # fmt: skip
        assert "".join(said.split()) in text


def _old(path: Path, command: str, lines: str) -> Path:
    """A `_config.yaml` as written before the format line existed (its header, then `lines`)."""
    path.write_text(f"# dtnt {command}: the options of this run; replay with `dtnt {command} --config {path.name}`\n"
                    "# (options on the command line override these; overwrite / resume / shard options are not "
                    f"kept)\n{lines}")  # fmt: skip
    return path


def test_an_old_predict_file_with_both_limits_is_refused_with_the_fix(tmp_path: Path) -> None:
    old = _old(tmp_path / "p_config.yaml", "predict", 'selector: "optimize"\ntime-ms: 100.0\nmax-evals: 6000\n')
    result = CliRunner().invoke(main, [*_args("predict", tmp_path), "--config", str(old)])
    assert result.exit_code == 2 and result.exception is not None and not isinstance(result.exception, Captured)
    text = " ".join(result.output.split())
    assert "p_config.yaml: sets both time-ms and max-evals" in text
    assert "delete the time-ms line to replay the run as it ran" in text and FORMAT_LINE in text


@pytest.mark.parametrize(
    ("command", "lines", "want"),
    [
        ("predict", "time-ms: 100.0\nmax-evals: null\n", Budget(time_ms=100.0, max_evals=None)),  # meaning unchanged
        ("predict", "time-ms: null\nmax-evals: 6000\n", Budget(time_ms=None, max_evals=6000)),
        ("pseudo-label", "time-ms: 50.0\nmax-evals: 6000\n", Budget(time_ms=50.0, max_evals=6000)),  # its rule then
        ("ablation", "time-ms: 50.0\n", Budget(time_ms=50.0, max_evals=None)),  # no max-evals option then
    ],
)
def test_old_files_whose_meaning_did_not_change_still_replay(
    command: str, lines: str, want: Budget, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    old = _old(tmp_path / "old_config.yaml", command, lines)
    assert _budget([*_args(command, tmp_path), "--config", str(old)], command, monkeypatch) == want


def test_a_written_file_replays_both_limits(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    command = main.commands["predict"]
    written = write_config(tmp_path / "p_config.yaml", command, {"time_ms": 40.0, "max_evals": 300, "seed": 5})
    assert FORMAT_LINE in written.read_text().splitlines()
    got = _budget([*_args("predict", tmp_path), "--config", str(written)], "predict", monkeypatch)
    assert got == dataclasses.replace(Budget(time_ms=40.0, max_evals=300), seed=5)
