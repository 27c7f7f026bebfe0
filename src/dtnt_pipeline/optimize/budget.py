"""Evaluation and wall-clock budgets shared by the optimisers."""

from __future__ import annotations

import math
import time

_MAX_CHUNK_S = 5e-4


class Budget:
    """A budget of goal-set evaluations and/or wall-clock milliseconds, whichever runs out first.

    With `max_evals` only, every decision depends on counts, never on the clock (reproducible anywhere).
    """

    def __init__(self, time_ms: float | None, max_evals: int | None, start: float | None = None) -> None:
        if time_ms is None and max_evals is None:
            raise ValueError("give time_ms or max_evals (or both)")
        if time_ms is not None and not (math.isfinite(time_ms) and time_ms > 0):
            raise ValueError(f"time_ms must be a positive number, got {time_ms!r}")
        if max_evals is not None and (int(max_evals) != max_evals or max_evals < 1):
            raise ValueError(f"max_evals must be a positive integer, got {max_evals!r}")
        self.start = time.perf_counter() if start is None else start
        self.deadline = None if time_ms is None else self.start + time_ms / 1000.0
        self.max_evals = None if max_evals is None else int(max_evals)
        self.used = 0

    def spend(self, evals: int) -> None:
        """Count `evals` goal-set evaluations."""
        self.used += int(evals)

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

    def share(self, fraction: float) -> Budget:
        """A sub-budget with `fraction` of what is left (evaluations and seconds); spend it back after."""
        evals = self.evals_left()
        secs = self.seconds_left()
        sub_evals = None if evals is None else max(1, int(evals * fraction))
        sub_ms = None if secs is None else max(1e-6, secs * fraction * 1000.0)
        return Budget(sub_ms, sub_evals)

    def elapsed_ms(self) -> float:
        """Milliseconds since the start."""
        return (time.perf_counter() - self.start) * 1000.0
