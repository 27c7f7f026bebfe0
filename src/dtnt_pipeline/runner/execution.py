"""Execution-only settings: fields of a stage config that decide where and how fast a stage runs, not what it
writes (device, threads per worker, worker counts).

They are left out of the stage's config hash (runner/stage.py), so a stage begun on the CPU can be resumed on a GPU
or with other --workers, and array jobs on nodes of different kinds agree on one configuration. Mark such a
field with `execution_field(default)`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from dtnt_pipeline.hashing import config_dict

EXECUTION_ONLY = "execution_only"


def execution_field(default: Any) -> Any:
    """A dataclass field with `default` that is not part of the config hash."""
    return dataclasses.field(default=default, metadata={EXECUTION_ONLY: True})


def execution_names(config: Any) -> set[str]:
    """The names of `config`'s execution-only fields (empty for anything that is not a dataclass)."""
    if not dataclasses.is_dataclass(config):
        return set()
    return {f.name for f in dataclasses.fields(config) if f.metadata.get(EXECUTION_ONLY)}


def hashed_config(config: Any) -> dict[str, Any]:
    """`config_dict(config)` without its execution-only fields, those of the dataclasses it holds included: what
    decides a stage's output."""
    return _without_execution(config, config_dict(config))


def _without_execution(config: Any, data: dict[str, Any]) -> dict[str, Any]:
    skip = execution_names(config)
    kept = {k: v for k, v in data.items() if k not in skip}
    for name, value in kept.items():
        inner = getattr(config, name, None)
        if isinstance(value, dict) and dataclasses.is_dataclass(inner):
            kept[name] = _without_execution(inner, value)
    return kept
