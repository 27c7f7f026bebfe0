"""Bounds on the optimiser's per-sample work, checked before any work (docs/bounds.md).

The optimiser runs once per sample in `dtnt pseudo-label`, `dtnt predict --selector optimize` and `dtnt
ablation`, so a setting that sizes one sample's time or memory multiplies by the whole split:

- `time_ms` (wall-clock budget per sample): at most MAX_TIME_MS (the paper's budget is 100 ms);
- `max_evals` (objective evaluations per sample): at most MAX_EVALS;
- `k` (goals per set): at most MAX_K (each evaluation costs k x sub-goals);
- `subdivide` (sub-goals per kept cell side: subdivide^2 per cell): at most MAX_SUBDIVIDE.
"""

from __future__ import annotations

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.optimize.settings import OptimizerSettings

MAX_TIME_MS = 60_000.0  # one minute per sample: 600 x the paper's budget
MAX_EVALS = 10_000_000
MAX_K = 64
MAX_SUBDIVIDE = 10


def check_optimizer_bounds(settings: OptimizerSettings, what: str = "the optimiser") -> None:
    """StageError naming the option, its value and the limit when a setting exceeds its bound (module doc)."""
    limits = (
        ("--time-ms", settings.time_ms, MAX_TIME_MS, "milliseconds per sample"),
        ("--max-evals", settings.max_evals, MAX_EVALS, "evaluations per sample"),
        ("--k", settings.k, MAX_K, "goals per set"),
        ("subdivide", settings.subdivide, MAX_SUBDIVIDE, "sub-goals per cell side"),
    )
    for option, value, limit, unit in limits:
        if value is not None and value > limit:
            raise StageError(
                f"{option} {_number(value)} is above the limit of {_number(limit)} {unit} for {what} (it runs once "
                f"per sample, so the whole split pays it): use at most {_number(limit)}"
            )


def _number(value: float) -> str:
    """A number for a message: 10,000,001 or 60,000 or 1e+09 (never rounding an integer away)."""
    if float(value).is_integer() and abs(value) < 1e15:
        return f"{int(value):,}"
    return f"{value:g}"
