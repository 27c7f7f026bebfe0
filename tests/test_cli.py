"""The CLI surface: --version, --help on every command, every command documented in the README."""

from __future__ import annotations

import re

from dtnt_pipeline import __version__
from dtnt_pipeline.cli import main
from tests.conftest import REPO
from tests.helpers import invoke


def test_version() -> None:
    code, out = invoke(["--version"])
    assert code == 0 and __version__ in out


def test_every_command_has_help_and_is_in_the_readme() -> None:
    readme = (REPO / "README.md").read_text()
    assert main.commands, "no commands registered"
    for name in main.commands:
        code, out = invoke([name, "--help"])
        assert code == 0 and "Usage:" in out and len(out) > 200, name
        assert re.search(rf"dtnt {re.escape(name)}\b", readme), f"README does not document `dtnt {name}`"
