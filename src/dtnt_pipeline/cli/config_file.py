"""`--config FILE` on every command, and the resolved options each stage and trainer writes (`_config.yaml`).

A config file is a mapping of option names to values, in YAML (``.yaml`` / ``.yml``), TOML (``.toml``) or JSON
(``.json``). Keys are the command's long option names without the dashes (``spacing-m``, ``input``) or their
Python names (``spacing_m``, ``inputs``); a repeated option takes a list. The file's values become the
command's defaults: options given on the command line override them. An unknown key is an error naming it.

After a successful run, each stage and trainer writes the options it ran with, resolved (paths absolute), to
``_config.yaml`` (`CONFIG_TARGETS`: ``WORK/<stage>/_config.yaml``, ``RUN/_config.yaml``, ablation's
``OUT/_config.yaml``, ``<predictions stem>_config.yaml`` beside predict's output; not synth, whose output is
byte-identical for a seed and records its settings in ``synth.json``), so that ``dtnt <cmd> --config FILE``
replays the run (same manifest config hash). Left out of the written file, because they say how one
invocation ran, not what it computed: `NOT_REPLAYED` (``overwrite``, ``resume``, ``shard-index``, ``num-shards``).

The written file is YAML in its JSON-compatible form (``key: <JSON value>`` per line), so reading it needs
no YAML library; any other YAML file is read with PyYAML when it is installed. Its header names the format
(`FORMAT_LINE`): a file without it is of an older format, read as it is unless its meaning changed since
(`LEGACY_CHECKS`: a `dtnt predict` file with both ``time-ms`` and ``max-evals``, which predict then read as
``max-evals`` alone, is refused with the fix).
"""

from __future__ import annotations

import functools
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from dtnt_pipeline.io.atomic import open_atomic
from dtnt_pipeline.io.naming import CONFIG_FILE
from dtnt_pipeline.workdir import WorkDir

NOT_REPLAYED = frozenset({"overwrite", "resume", "shard_index", "num_shards"})
_SUFFIXES = (".yaml", ".yml", ".toml", ".json")
FORMAT = 2  # 2: issue 26, one --time-ms / --max-evals rule in every command (docs/cli.md)
FORMAT_LINE = f"# dtnt config format {FORMAT}"


def _beside(path: Path) -> Path:
    return path.with_name(f"{path.stem}{CONFIG_FILE}")


# command -> where its resolved options go, from its parsed parameters
CONFIG_TARGETS: dict[str, Callable[[dict[str, Any]], Path]] = {
    "preprocess": lambda p: WorkDir(p["data_dir"]).vectors / CONFIG_FILE,
    "sample-goals": lambda p: WorkDir(p["data_dir"]).goals / CONFIG_FILE,
    "pseudo-label": lambda p: WorkDir(p["data_dir"]).pseudo_labels / CONFIG_FILE,
    "train-stage1": lambda p: Path(p["run_dir"]) / CONFIG_FILE,
    "train-setpred": lambda p: Path(p["run_dir"]) / CONFIG_FILE,
    "predict": lambda p: _beside(Path(p["out_path"])),
    "ablation": lambda p: Path(p["out_dir"]) / CONFIG_FILE,
}


def _simple_yaml(text: str, path: Path) -> dict[str, Any]:
    """The ``key: <JSON value>`` YAML this module writes, without a YAML library (comments and blank lines ok)."""
    values: dict[str, Any] = {}
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        key, sep, raw = line.partition(":")
        try:
            if not sep:
                raise ValueError("no 'key: value'")
            values[key.strip()] = json.loads(raw.strip())
        except ValueError as exc:
            raise click.BadParameter(
                f"{path} line {number}: {exc}; install PyYAML (pip install pyyaml) to read general YAML",
                param_hint="--config",
            ) from exc
    return values


def _parse(path: Path, text: str) -> Any:
    """The file's content by its suffix (YAML, TOML or JSON); BadParameter naming the file when unreadable."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".json":
            return json.loads(text)
        if suffix == ".toml":
            if sys.version_info < (3, 11):
                raise click.BadParameter(f"{path}: TOML needs Python 3.11 (tomllib); use YAML", param_hint="--config")
            import tomllib

            return tomllib.loads(text)
        try:
            import yaml
        except ImportError:
            return _simple_yaml(text, path)
        return yaml.safe_load(text)
    except click.BadParameter:
        raise
    except Exception as exc:  # the parsers' own error types (json, tomllib, yaml) differ
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise click.BadParameter(f"{path}: not valid {suffix[1:].upper()} ({first})", param_hint="--config") from exc


def _key_index(command: click.Command) -> dict[str, click.Parameter]:
    """Every accepted spelling of a key (Python name, long option names, '-' or '_') -> its parameter."""
    index: dict[str, click.Parameter] = {}
    for param in command.params:
        if param.name is None or param.name == "config_file":
            continue
        names = [param.name] + [o.lstrip("-") for o in param.opts if o.startswith("--")]
        for name in names:
            index[name.replace("-", "_")] = param
    return index


def _predict_budget(path: Path, values: dict[str, Any]) -> None:
    """Format 1 `dtnt predict` ignored time-ms beside max-evals; now both cap the search: such a file is refused."""
    if values.get("time_ms") is not None and values.get("max_evals") is not None:
        raise click.BadParameter(
            f"{path}: sets both time-ms and max-evals, and before config format {FORMAT} `dtnt predict` read that as "
            "max-evals alone (no time limit); now both cap the search: delete the time-ms line to replay the run "
            f"as it ran, or add the line '{FORMAT_LINE}' to keep both limits",
            param_hint="--config",
        )


# command -> the check of a file of an older format (no FORMAT_LINE) whose meaning has changed since
LEGACY_CHECKS: dict[str, Callable[[Path, dict[str, Any]], None]] = {"predict": _predict_budget}


def read_config(path: Path, command: click.Command) -> dict[str, Any]:
    """Python parameter name -> value of a config file for `command`; BadParameter for an unknown key or for an
    older file whose meaning has changed (LEGACY_CHECKS)."""
    if path.suffix.lower() not in _SUFFIXES:
        raise click.BadParameter(f"{path}: expected a {', '.join(_SUFFIXES)} file", param_hint="--config")
    text = path.read_text(encoding="utf-8")
    content = _parse(path, text)
    if content is None:
        return {}
    if not isinstance(content, dict):
        raise click.BadParameter(f"{path}: expected a mapping of option names to values", param_hint="--config")
    index = _key_index(command)
    values: dict[str, Any] = {}
    for key, value in content.items():
        param = index.get(str(key).replace("-", "_"))
        if param is None:
            raise click.BadParameter(
                f"{path}: unknown key {key!r} for `dtnt {command.name}` (its options: "
                f"{', '.join(sorted({p.opts[0].lstrip('-') for p in index.values()}))})",
                param_hint="--config",
            )
        if value is not None:  # null: the option's own default
            values[str(param.name)] = value
    legacy = LEGACY_CHECKS.get(str(command.name))
    if legacy is not None and FORMAT_LINE not in text.splitlines():
        legacy(path, values)
    return values


def _load(ctx: click.Context, _param: click.Parameter, value: Path | None) -> None:
    """Eager callback: the file's values become the command's defaults (the command line still wins)."""
    if value is None:
        return
    assert ctx.command is not None
    ctx.default_map = {**(ctx.default_map or {}), **read_config(value, ctx.command)}


def _plain(value: Any) -> Any:
    """A parameter value as JSON: paths absolute strings with their symlinks kept as given (as the stages'
    configs record them, so that a replay has the same config hash), tuples lists."""
    if isinstance(value, Path):
        return os.path.abspath(value)
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def write_config(path: Path, command: click.Command, params: dict[str, Any]) -> Path:
    """Write the resolved options of one run to `path` (atomically), in the replayable form `read_config` reads."""
    spelled = {str(p.name): p.opts[0].lstrip("-") for p in command.params if p.name in params}
    lines = [
        f"# dtnt {command.name}: the options of this run; replay with `dtnt {command.name} --config {path.name}`",
        "# (options on the command line override these; overwrite / resume / shard options are not kept)",
        FORMAT_LINE,
    ]
    for name, value in params.items():
        if name not in NOT_REPLAYED and name in spelled:
            lines.append(f"{spelled[name]}: {json.dumps(_plain(value))}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open_atomic(path, "w") as handle:
        handle.write("\n".join(lines) + "\n")
    return path


def add_config_option(command: click.Command) -> None:
    """Give `command` the eager ``--config FILE`` option; a command of CONFIG_TARGETS also writes its resolved
    options after a successful run."""
    option = click.Option(
        ["--config", "config_file"],
        type=click.Path(exists=True, dir_okay=False, path_type=Path),
        is_eager=True,
        expose_value=False,
        callback=_load,
        help="YAML / TOML / JSON file of option values (e.g. the _config.yaml a previous run wrote); options on "
        "the command line override it.",
    )
    command.params.insert(0, option)
    target = CONFIG_TARGETS.get(str(command.name))
    if target is None or command.callback is None:
        return
    original = command.callback

    @functools.wraps(original)
    def run_and_record(*args: Any, **kwargs: Any) -> Any:
        result = original(*args, **kwargs)
        params = click.get_current_context().params
        write_config(target(params), command, params)
        return result

    command.callback = run_and_record
