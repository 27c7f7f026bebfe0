"""The spelling of --device (`auto`, `cpu`, `cuda`, `cuda:N`) and of --precision, without torch.

`parse_device` checks the spelling only (no torch call), so the command line can refuse a bad value before any
work and name DEVICE / PRECISIONS without importing torch; `runtime.device.resolve_device` turns a spelling
into the torch.device of this process.
"""

from __future__ import annotations

import re
from typing import Any

import click

from dtnt_pipeline.errors import StageError

DEVICE_CHOICES = "auto|cpu|cuda|cuda:N"
PRECISIONS = ("fp32", "bf16", "fp16")  # --precision (model/precision.py), here so the CLI needs no torch
_SPELLING = re.compile(r"^(auto|cpu|cuda)(?::(\d+))?$")
DEVICE_HELP = "auto (cuda when available), cpu, cuda or cuda:N (under torchrun: cuda, each rank on cuda:LOCAL_RANK)."


def parse_device(name: str) -> str:
    """The canonical spelling of a --device value (lower case, no spaces); StageError when it is none of
    auto, cpu, cuda, cuda:N."""
    text = str(name).strip().lower()
    match = _SPELLING.match(text)
    if match is None or (match.group(2) is not None and match.group(1) != "cuda"):
        raise StageError(f"--device must be one of {DEVICE_CHOICES}, got {name!r}")
    return text


class DeviceType(click.ParamType):
    """click type of --device: the canonical spelling of `parse_device` (a usage error otherwise)."""

    name = "device"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> str:
        """`parse_device(value)`, or a click usage error naming the accepted values."""
        try:
            return parse_device(value)
        except StageError as exc:
            self.fail(str(exc), param, ctx)


DEVICE = DeviceType()
