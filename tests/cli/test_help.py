"""The command line explains itself: every option has help text, no stray `%%`, device names, plurals."""

from __future__ import annotations

import click
import pytest

from dtnt_pipeline.cli import main
from dtnt_pipeline.cli.common import plural
from dtnt_pipeline.runtime.device_option import DEVICE
from tests.support import invoke


def test_every_option_of_every_command_has_help_text() -> None:
    missing = [f"{name} {'/'.join(p.opts)}" for name, cmd in sorted(main.commands.items()) for p in cmd.params
               if isinstance(p, click.Option) and not p.help]  # fmt: skip
    missing += ["dtnt " + "/".join(p.opts) for p in main.params if isinstance(p, click.Option) and not p.help]
    assert missing == []


@pytest.mark.parametrize("command", sorted(main.commands))
def test_help_renders_without_printf_escapes(command: str) -> None:
    code, text = invoke([command, "--help"])
    assert code == 0 and "%%" not in text
    if "--shard-index INTEGER" in text:
        assert "index % num-shards == shard-index" in " ".join(text.split())


def check_device(value: str) -> str:
    return DEVICE.convert(value, None, None)  # the --device type of every command, pseudo-label's included


def test_pseudo_label_device_accepts_cuda_n() -> None:
    assert [check_device(d) for d in ("auto", "cpu", "cuda", "cuda:1", "cuda:12")] == [
        "auto", "cpu", "cuda", "cuda:1", "cuda:12"]  # fmt: skip
    for bad in ("gpu", "cuda:", "cuda:x", "cpu:0"):
        with pytest.raises(click.BadParameter):
            check_device(bad)
    code, text = invoke(["pseudo-label", "--data", ".", "--checkpoint", __file__, "--device", "tpu"])
    assert code == 2 and "auto|cpu|cuda|cuda:N" in text


def test_plurals() -> None:
    assert [plural(1, "epoch"), plural(2, "epoch"), plural(0, "epoch")] == ["1 epoch", "2 epochs", "0 epochs"]


def test_top_level_logging_options_are_documented() -> None:
    code, text = invoke(["--help"])
    assert code == 0 and "--quiet" in text and "--verbose" in text and "--progress-interval" in text


def test_stage_errors_reports_an_input_error_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    from dtnt_pipeline.cli.common import stage_errors
    from dtnt_pipeline.errors import InputError

    with pytest.raises(SystemExit) as info, stage_errors():
        raise InputError("undecodable", "map file /m.xml is not valid XML: unclosed token")
    assert info.value.code == 1
    assert capsys.readouterr().err == "error: map file /m.xml is not valid XML: unclosed token\n"
