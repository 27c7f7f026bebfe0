"""The CLI surface: --version, --help on every command, every command documented in the README."""

from __future__ import annotations

import re
import subprocess
import sys

from dtnt_pipeline import __version__
from dtnt_pipeline.cli import main
from tests.conftest import REPO
from tests.support import invoke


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


def test_the_command_line_starts_without_torch_or_numba() -> None:
    """`dtnt preprocess` and the other data commands (and their worker processes) need neither: the heavy
    imports happen inside the commands that use them (about 300 MiB of resident memory and seconds of start-up)."""
    code = "import sys, dtnt_pipeline.cli; print(sorted(m for m in ('torch', 'numba') if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_label_source_choices_are_the_librarys() -> None:
    from dtnt_pipeline.cli.train_setpred import train_setpred_command
    from dtnt_pipeline.train.setpred_labels import LABEL_SOURCES

    option = next(p for p in train_setpred_command.params if p.name == "label_source")
    assert tuple(option.type.choices) == LABEL_SOURCES  # type: ignore[attr-defined]
