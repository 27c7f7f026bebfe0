"""Progress as log lines, for batch jobs (SLURM, nohup) where stderr is not a terminal.

`ProgressLog` has the part of tqdm's interface the commands use (`update`, `set_postfix`, `close`, a context
manager) and sends lines such as ``preprocess: 12/40 shards (30%), 0.85 shards/s, ETA 0:00:33, rows=3072`` to
the `dtnt.progress` logger through the standard `logging` module. `IntervalFilter`, which the CLI installs on
its handler (`configure_logging`, from `--progress-interval`), lets through at most one line per task every
`interval_s` seconds, plus the first and the last.
"""

from __future__ import annotations

import datetime
import logging
import sys
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

PROGRESS_LOGGER = "dtnt.progress"
DEFAULT_INTERVAL_S = 30.0
_HANDLER_NAME = "dtnt-cli"


def _eta(seconds: float) -> str:
    return str(datetime.timedelta(seconds=round(seconds))) if seconds == seconds and seconds < 1e9 else "?"


class ProgressLog:
    """Counts done units of `total` and logs a progress line on each update (rate-limited by the handler)."""

    def __init__(
        self,
        total: int,
        desc: str,
        unit: str,
        *,
        initial: int = 0,
        clock: Callable[[], float] = time.monotonic,
        logger: logging.Logger | None = None,
    ) -> None:
        self.total, self.desc, self.unit = total, desc, unit
        self.initial = self.done = initial
        self.postfix: dict[str, Any] = {}
        self._clock = clock
        self._start = clock()
        self._logger = logger or logging.getLogger(PROGRESS_LOGGER)
        self._final_logged = False

    def line(self) -> str:
        """The progress line: done/total, share, rate (this run's units per second), ETA, postfix."""
        elapsed = max(self._clock() - self._start, 1e-9)
        rate = (self.done - self.initial) / elapsed
        left = self.total - self.done
        eta = _eta(left / rate) if rate > 0 else ("0:00:00" if left <= 0 else "?")
        share = f" ({self.done / self.total:.0%})" if self.total else ""
        extra = "".join(f", {k}={v}" for k, v in self.postfix.items())
        return f"{self.desc}: {self.done}/{self.total} {self.unit}s{share}, {rate:.3g} {self.unit}s/s, ETA {eta}{extra}"

    def _log(self, final: bool) -> None:
        self._logger.info(self.line(), extra={"progress_key": self.desc, "progress_final": final})
        self._final_logged = self._final_logged or final

    def update(self, n: int = 1) -> None:
        """Count `n` more units done and log (the last unit's line always passes the interval filter)."""
        self.done += n
        self._log(final=self.done >= self.total)

    def set_postfix(self, refresh: bool = False, **values: Any) -> None:
        """Extra `key=value` fields for the next lines."""
        del refresh
        self.postfix = dict(values)

    def close(self) -> None:
        """Log the closing line when the last one was not already logged."""
        if not self._final_logged:
            self._log(final=True)

    def __enter__(self) -> ProgressLog:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


class IntervalFilter(logging.Filter):
    """Passes a progress record when its task logged nothing for `interval_s`, or when it is the task's first
    or final one; every other record passes untouched."""

    def __init__(self, interval_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        self.interval_s = interval_s
        self._clock = clock
        self._last: dict[str, float] = {}

    def filter(self, record: logging.LogRecord) -> bool:
        """Whether `record` is written."""
        key = getattr(record, "progress_key", None)
        if key is None:
            return True
        now = self._clock()
        last = self._last.get(key)
        if getattr(record, "progress_final", False) or last is None or now - last >= self.interval_s:
            self._last[key] = now
            return True
        return False


class StderrHandler(logging.StreamHandler):
    """A handler writing to whatever `sys.stderr` is at each record (so a swapped stream, as in click's test
    runner, is never written after it was closed)."""

    @property
    def stream(self) -> Any:
        """The current sys.stderr."""
        return sys.stderr

    @stream.setter
    def stream(self, value: Any) -> None:
        del value


def log_level(verbose: int, quiet: bool) -> int:
    """WARNING with -q (no progress lines), INFO by default, DEBUG with -v."""
    if quiet:
        return logging.WARNING
    return logging.DEBUG if verbose else logging.INFO


def configure_logging(verbose: int = 0, quiet: bool = False, interval_s: float = DEFAULT_INTERVAL_S) -> logging.Handler:
    """Send the `dtnt` loggers to stderr at the level `log_level` gives, progress lines at most every
    `interval_s` seconds per task; replaces the handler a previous call installed (returns the new one)."""
    logger = logging.getLogger("dtnt")
    for old in [h for h in logger.handlers if h.get_name() == _HANDLER_NAME]:
        logger.removeHandler(old)
    handler = StderrHandler()
    handler.set_name(_HANDLER_NAME)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%Y-%m-%d %H:%M:%S"))
    handler.addFilter(IntervalFilter(interval_s))
    logger.addHandler(handler)
    logger.setLevel(log_level(verbose, quiet))
    logger.propagate = False
    return handler
