"""The optimiser's settings: objective, budget, seed, method and heatmap preparation, with their one default.

Used by `optimize_goal_set` and by every caller that configures it: the pseudo-label stage
(`pseudolabel.goal_sets.PseudoLabelConfig`), the prediction selectors (`predict.selectors.Selector`) and the
ablation (`evaluation.ablation.AblationConfig`). Fields are keyword-only, so that a config adding its own
positional fields can extend it.
"""

from __future__ import annotations

from dataclasses import dataclass

from dtnt_pipeline.bounds import check_fields

DEFAULT_TIME_MS = 100.0  # the paper's per-sample budget (Algorithm 1 runs 100 ms)
REFERENCE_CELL_M2 = 1.0  # the cell area the paper's cut-off (1e-3) is for: 1 m x 1 m


def cell_cutoff(min_prob: float, cell_size_m: float) -> float:
    """The probability below which a cell of side `cell_size_m` metres is dropped: `min_prob` is per 1 m^2
    (here, without numba, so that `dtnt predict`'s heatmap filter can use it too)."""
    return float(min_prob) * float(cell_size_m) ** 2 / REFERENCE_CELL_M2


@dataclass(frozen=True, kw_only=True)
class OptimizerSettings:
    """k goals minimising mr_weight * E[miss] + (1 - mr_weight) * E[minFDE] (a miss: distance >
    miss_threshold_m metres); budget time_ms wall-clock milliseconds and/or max_evals evaluations (a true cap;
    time_ms=None with max_evals: reproducible); seed; method "default" or "hill-climb"; heatmap cells below
    min_prob dropped, each kept cell (side cell_size_m metres) split into subdivide x subdivide sub-goals."""

    k: int = 6
    miss_threshold_m: float = 2.0
    mr_weight: float = 1.0
    time_ms: float | None = DEFAULT_TIME_MS
    max_evals: int | None = None
    seed: int = 0
    method: str = "default"
    min_prob: float = 1e-3
    subdivide: int = 3
    cell_size_m: float = 1.0

    def __post_init__(self) -> None:
        check_fields(self)


DEFAULT_SETTINGS = OptimizerSettings()
