"""The running count of one search's budget, shared by the optimisers (`optimize.settings.Budget.start()`).

max_evals is a true cap: every search step asks how many evaluations are left (`evals_left`, `take`) before
it evaluates, so `used` never exceeds it (sub-budgets from `share` never exceed what is left either).
"""

from __future__ import annotations

import math
import time

_MAX_CHUNK_S = 5e-4


class RunningBudget:
    """A search's count of goal-set evaluations and/or wall-clock milliseconds, whichever runs out first.

    With `max_evals` only, every decision depends on counts, never on the clock (reproducible anywhere).
    `spend` refuses (ValueError) to go past max_evals: a search that would is a bug, not a rounding.
    """

    def __init__(self, time_ms: float | None, max_evals: int | None, start: float | None = None) -> None:
        if time_ms is None and max_evals is None:
            raise ValueError("give time_ms or max_evals (or both)")
        if time_ms is not None and not (math.isfinite(time_ms) and time_ms > 0):
            raise ValueError(f"time_ms must be a positive number, got {time_ms!r}")
        if max_evals is not None and (int(max_evals) != max_evals or max_evals < 1):
            raise ValueError(f"max_evals must be a positive integer, got {max_evals!r}")
        self._set(time_ms, max_evals, start)

    def _set(self, time_ms: float | None, max_evals: int | None, start: float | None) -> None:
        self.start = time.perf_counter() if start is None else start
        self.deadline = None if time_ms is None else self.start + time_ms / 1000.0
        self.max_evals = None if max_evals is None else int(max_evals)
        self.used = 0

    def spend(self, evals: int) -> None:
        """Count `evals` goal-set evaluations (ValueError past max_evals)."""
        self.used += int(evals)
        if self.max_evals is not None and self.used > self.max_evals:
            raise ValueError(f"{self.used} evaluations spent on a budget of {self.max_evals}")

    def take(self, evals: int = 1) -> bool:
        """Spend `evals` evaluations if they are left (True), else spend nothing (False)."""
        left = self.evals_left()
        if left is not None and left < evals:
            return False
        self.spend(evals)
        return True

    def evals_left(self) -> int | None:
        """Evaluations left (None when unlimited)."""
        return None if self.max_evals is None else max(0, self.max_evals - self.used)

    def seconds_left(self) -> float | None:
        """Seconds left (None when there is no clock budget)."""
        return None if self.deadline is None else self.deadline - time.perf_counter()

    def exhausted(self) -> bool:
        """True once either budget is spent."""
        left = self.evals_left()
        if left is not None and left <= 0:
            return True
        secs = self.seconds_left()
        return secs is not None and secs <= 0

    def chunk(self, seconds_per_eval: float, cap: int = 1 << 20) -> int:
        """How many evaluations to run before looking at the clock again (>= 1, <= evals left)."""
        n = cap
        secs = self.seconds_left()
        if secs is not None:
            n = int(min(secs, _MAX_CHUNK_S) / max(seconds_per_eval, 1e-9)) + 1
        left = self.evals_left()
        if left is not None:
            n = min(n, left)
        return max(1, min(n, cap))

    def share(self, fraction: float, at_least: int = 0) -> RunningBudget:
        """A sub-budget with `fraction` of what is left (evaluations: at least `at_least`, at most what is left,
        possibly 0; and seconds); spend its `used` back after."""
        evals = self.evals_left()
        secs = self.seconds_left()
        sub_evals = None if evals is None else min(evals, max(int(evals * fraction), int(at_least)))
        sub_ms = None if secs is None else max(1e-6, secs * fraction * 1000.0)
        sub = RunningBudget.__new__(RunningBudget)
        sub._set(sub_ms, sub_evals, None)
        return sub

    def elapsed_ms(self) -> float:
        """Milliseconds since the start."""
        return (time.perf_counter() - self.start) * 1000.0
