"""The optimiser's settings: what it optimises (`Objective`) and how much search it gets (`Budget`).

Both are frozen and checked against the bounds table (bounds.py) when built; every config that runs the
optimiser composes them (never inherits them): `pseudolabel.goal_sets.PseudoLabelConfig` (objective, budget,
method), the optimize selector (`predict.selectors.Selector`: objective, budget), `evaluation.ablation.
AblationConfig` (objective, budget) and `train.configs.SetpredTrainConfig` (the objective of the labels and the
best-head choice). The command-line defaults are read from DEFAULT_OBJECTIVE and DEFAULT_BUDGET, and
`Budget.from_options` is the one rule that turns --time-ms / --max-evals / --seed into a budget.
Imports no numba (the command line reads it).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

from dtnt_pipeline.bounds import check_fields
from dtnt_pipeline.goals.spacing import DEFAULT_SPACING_M
from dtnt_pipeline.optimize.budget import RunningBudget

DEFAULT_TIME_MS = 100.0  # the paper's per-sample budget (Algorithm 1 runs 100 ms)
REFERENCE_CELL_M2 = 1.0  # the cell area the paper's cut-off (1e-3) is for: 1 m x 1 m
METHODS = ("default", "hill-climb")  # the optimisers: this project's (optimize/default.py), the paper's Algorithm 1
DEFAULT_METHOD = "default"
DEFAULT_SEED = 0


def cell_cutoff(min_prob: float, cell_size_m: float) -> float:
    """The probability below which a cell of side `cell_size_m` metres is dropped: `min_prob` is per 1 m^2
    (here, without numba, so that `dtnt predict`'s heatmap filter can use it too)."""
    return float(min_prob) * float(cell_size_m) ** 2 / REFERENCE_CELL_M2


@dataclass(frozen=True)
class Objective:
    """What the optimiser minimises: k goals, mr_weight * E[miss] + (1 - mr_weight) * E[minFDE] (a miss: every
    goal farther than miss_threshold_m metres), over a heatmap whose cells below min_prob (per 1 m^2) are
    dropped and whose kept cells (side cell_size_m metres, the goals' lattice spacing) are split into
    subdivide x subdivide sub-goals.

    cell_size_m is a property of the heatmap: every stage sets it from the data (`goals.spacing.
    lattice_spacing_m`, `on_lattice`); its default is the lattice's (DEFAULT_SPACING_M) for heatmaps given as
    arrays.
    """

    k: int = 6
    miss_threshold_m: float = 2.0
    mr_weight: float = 1.0
    min_prob: float = 1e-3
    subdivide: int = 3
    cell_size_m: float = DEFAULT_SPACING_M

    def __post_init__(self) -> None:
        check_fields(self)

    def on_lattice(self, spacing_m: float) -> Objective:
        """This objective on heatmaps of lattice spacing `spacing_m` metres (the cell of the sub-goal split)."""
        return replace(self, cell_size_m=float(spacing_m))


@dataclass(frozen=True)
class Budget:
    """How much search one sample gets: time_ms wall-clock milliseconds and/or max_evals goal-set evaluations
    (a true cap), whichever runs out first, and the seed of its random choices (a stage mixes it with each
    sample's id). With max_evals and time_ms None the result depends only on the inputs and the seed.

    `from_options` is the command line's rule; built directly, at least one of the two limits is required.
    """

    time_ms: float | None = DEFAULT_TIME_MS
    max_evals: int | None = None
    seed: int = DEFAULT_SEED

    def __post_init__(self) -> None:
        check_fields(self)
        if self.time_ms is None and self.max_evals is None:
            raise ValueError("a Budget needs time_ms or max_evals (or both)")

    @classmethod
    def from_options(cls, time_ms: float | None, max_evals: int | None, seed: int = DEFAULT_SEED) -> Budget:
        """The one rule of --time-ms and --max-evals (pseudo-label, predict, ablation): each given limit
        applies and the search stops at the first one reached; neither given: DEFAULT_TIME_MS; --max-evals
        alone: no time limit (reproducible)."""
        if time_ms is None and max_evals is None:
            time_ms = DEFAULT_TIME_MS
        return cls(time_ms=time_ms, max_evals=max_evals, seed=seed)

    def start(self) -> RunningBudget:
        """The running count of one search under this budget (its clock starts now)."""
        return RunningBudget(self.time_ms, self.max_evals)

    def with_seed(self, seed: int) -> Budget:
        """The same limits with another seed (a sample's own)."""
        return replace(self, seed=int(seed))


DEFAULT_OBJECTIVE = Objective()
DEFAULT_BUDGET = Budget()
BUDGET_HELP = (
    "Each of --time-ms and --max-evals given caps the search (it stops at the first reached); neither: "
    f"{DEFAULT_TIME_MS:g} ms; --max-evals alone: no time limit, the result depends only on the data and --seed."
)


def split_settings(settings: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """Keyword settings by owner: (Objective fields, Budget fields, the rest), for the APIs that take them
    by name (`optimize_goal_set(..., k=3, max_evals=500, time_ms=None)`, `api.Model.selector`)."""
    own = {f.name for f in fields(Objective)}, {f.name for f in fields(Budget)}
    objective = {k: v for k, v in settings.items() if k in own[0]}
    budget = {k: v for k, v in settings.items() if k in own[1]}
    rest = {k: v for k, v in settings.items() if k not in own[0] | own[1]}
    return objective, budget, rest


def with_settings(objective: Objective, budget: Budget, settings: dict[str, Any]) -> tuple[Objective, Budget]:
    """`objective` and `budget` with the fields named in `settings` replaced (TypeError for another name)."""
    obj, bud, rest = split_settings(settings)
    if rest:
        raise TypeError(f"unknown optimiser setting(s): {', '.join(sorted(rest))}")
    return replace(objective, **obj), replace(budget, **bud)
