"""The CLI surface: --version, --help on every command, every command documented in docs/cli.md (the command
reference the README links)."""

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


def test_every_command_has_help_and_is_in_the_command_reference() -> None:
    reference = (REPO / "docs" / "cli.md").read_text()
    assert main.commands, "no commands registered"
    for name in main.commands:
        code, out = invoke([name, "--help"])
        assert code == 0 and "Usage:" in out and len(out) > 200, name
        heading = f"### `dtnt {name}`"
        assert re.search(rf"^{re.escape(heading)}$", reference, flags=re.M), f"docs/cli.md has no section {heading}"
        section = reference.split(heading, 1)[1].split("\n### ", 1)[0]
        example = re.search(rf"^dtnt {re.escape(name)}\b", section, flags=re.M)
        assert example, f"docs/cli.md has no example of `dtnt {name}`"


def test_the_readme_links_the_command_reference() -> None:
    assert "docs/cli.md" in (REPO / "README.md").read_text()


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


def _example_lines(text: str) -> list[str]:
    """The `dtnt COMMAND ...` examples of a document's code blocks, each with its indented continuation lines
    joined to it (loops unwrapped)."""
    examples: list[str] = []
    for block in re.findall(r"```\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            if examples and line.startswith(" ") and line.strip().startswith(("[", "--")):
                examples[-1] += " " + line.strip()
                continue
            command = line.split("; do ", 1)[-1].split("; done", 1)[0].strip()
            if command.startswith("dtnt "):
                examples.append(command)
    return examples


def test_documented_examples_use_only_real_options() -> None:
    """Every option of an example line in the README and docs/cli.md is one its command's --help lists."""
    helps: dict[str, str] = {}
    for doc in ("README.md", "docs/cli.md"):
        examples = _example_lines((REPO / doc).read_text())
        assert examples, doc
        for line in examples:
            name = line.split()[1]
            assert name in main.commands, f"{doc}: {line}"
            if name not in helps:
                helps[name] = invoke([name, "--help"])[1]
            for option in re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", line):
                assert re.search(rf"{option}\b", helps[name]), f"{doc}: `dtnt {name}` has no {option}: {line}"


def test_the_readme_stays_short() -> None:
    assert len((REPO / "README.md").read_text().splitlines()) < 200
