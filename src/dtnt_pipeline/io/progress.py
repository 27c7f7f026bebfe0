"""The progress bars of every command: shown on a terminal (stderr is a tty) unless told otherwise."""

from __future__ import annotations

import sys
from typing import Any


def progress_bar(total: int, desc: str, unit: str, enabled: bool | None, *, initial: int = 0,
                 leave: bool = True) -> Any:  # fmt: skip
    """A tqdm bar over `total` units; `enabled` None shows it only when stderr is a terminal."""
    from tqdm.auto import tqdm

    disable = (not sys.stderr.isatty()) if enabled is None else not enabled
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=disable, leave=leave)
