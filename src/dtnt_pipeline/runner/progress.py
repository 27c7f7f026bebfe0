"""The progress of every command: a tqdm bar on a terminal, log lines (runner/progress_log.py) otherwise."""

from __future__ import annotations

import logging
import sys
from typing import Any

from dtnt_pipeline.runner.progress_log import PROGRESS_LOGGER, ProgressLog


def progress_bar(total: int, desc: str, unit: str, enabled: bool | None, *, initial: int = 0,
                 leave: bool = True) -> Any:  # fmt: skip
    """A tqdm bar over `total` units, or a ProgressLog when stderr is not a terminal.

    enabled None: a bar on a terminal, progress log lines (the `dtnt.progress` logger, INFO) elsewhere; both are
    off when the `dtnt` logger was set above INFO (`dtnt -q`). True: a bar; False: nothing.
    """
    from tqdm.auto import tqdm

    if enabled is None:
        if logging.getLogger(PROGRESS_LOGGER).getEffectiveLevel() > logging.INFO and _configured():
            enabled = False
        elif not sys.stderr.isatty():
            return ProgressLog(total, desc, unit, initial=initial)
    disable = (not sys.stderr.isatty()) if enabled is None else not enabled
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=disable, leave=leave)


def _configured() -> bool:
    """Whether a level was set on the `dtnt` loggers (by the CLI's -q/-v, or by the caller)."""
    return logging.getLogger("dtnt").level != logging.NOTSET or logging.getLogger(PROGRESS_LOGGER).level != 0
