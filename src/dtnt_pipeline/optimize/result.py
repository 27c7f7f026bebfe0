"""The result of one goal-set optimisation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class GoalSetResult:
    """An optimised goal set and its expected errors under the whole heatmap (the mass the cut-off dropped
    counted as missed; `objective.PreparedHeatmap.report`).

    goals: (k, 2) float64 metres, in the frame of the input heatmap.
    expected_miss_rate: E[min distance > miss_threshold_m], in [0, 1].
    expected_fde_m: E[min distance] in metres.
    expected_cost: mr_weight * expected_miss_rate + (1 - mr_weight) * expected_fde_m.
    evaluations: goal sets whose expected cost the search computed (fully or by an exact incremental update;
        a soft-coverage step counts one), never more than the budget's max_evals.
    elapsed_ms: wall-clock time of the optimisation, heatmap preparation included.
    method: the method that produced the set ("default", "hill-climb", "neighbourhood", "perturbation",
    "seeded").
    kept_mass: the share of the heatmap's probability in the cells the optimiser searched over, in (0, 1].
    """

    goals: np.ndarray
    expected_miss_rate: float
    expected_fde_m: float
    expected_cost: float
    evaluations: int
    elapsed_ms: float
    method: str
    kept_mass: float = 1.0

    @property
    def expected_hit_rate(self) -> float:
        """1 - expected_miss_rate."""
        return 1.0 - self.expected_miss_rate
