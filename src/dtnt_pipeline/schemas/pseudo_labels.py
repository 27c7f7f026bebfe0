"""Schema of `WORK_DIR/pseudo_labels/`: the offline optimiser's goal set per sample.

``goals``: (K, 2) float32 metres, normalised frame; expected errors are over the sample's stage-1 heatmap:
``expected_miss_rate`` counts every probability the optimiser did not search over as missed (the cells its
cut-off dropped and those the heatmaps stage did not store), ``expected_fde_m`` is over the stored heatmap
(renormalised; the dropped cells' distances computed exactly), ``expected_cost`` = mr_weight *
expected_miss_rate + (1 - mr_weight) * expected_fde_m.
``kept_mass``: float64, unitless share in (0, 1] of the sample's stage-1 probability in the cells the optimiser
searched over (the cut-off of `optimize.objective.kept_cells`: min_prob per 1 m^2 cell scaled by the cell
area, and always the most probable cells until 99% of the stored mass); 1 - kept_mass is counted as missed.
Schema version 2 added ``kept_mass`` (and the counting above).
"""

from __future__ import annotations

import pyarrow as pa

from dtnt_pipeline.schemas.columns import column, described_schema

SCHEMA_VERSION = 2
STAGE = "pseudo_labels"

SAMPLE_ID = "sample_id"
GOALS = "goals"
EXPECTED_MISS_RATE = "expected_miss_rate"
EXPECTED_FDE_M = "expected_fde_m"
EXPECTED_COST = "expected_cost"
EVALUATIONS = "evaluations"
TIME_MS = "time_ms"
SEED = "seed"
MR_WEIGHT = "mr_weight"
KEPT_MASS = "kept_mass"

ARROW_SCHEMA = described_schema(
    [
        column(SAMPLE_ID, pa.string(), unit="none", frame="none", description="the vectors row's sample id"),
        column(GOALS, pa.list_(pa.list_(pa.float32(), 2)), unit="m", frame="normalised", components=("x", "y"),
               description="(K, 2) the optimiser's goal set"),
        column(EXPECTED_MISS_RATE, pa.float64(), unit="1", frame="none",
               description="expected miss rate of the set over the sample's heatmap"),
        column(EXPECTED_FDE_M, pa.float64(), unit="m", frame="none",
               description="expected minFDE of the set over the sample's heatmap"),
        column(EXPECTED_COST, pa.float64(), unit="1", frame="none",
               description="the objective: mr_weight * E[miss] + (1 - mr_weight) * E[minFDE] (FDE in metres)"),
        column(EVALUATIONS, pa.int64(), unit="1", frame="none", description="objective evaluations spent"),
        column(TIME_MS, pa.float64(), unit="ms", frame="none", description="wall time of the optimisation"),
        column(SEED, pa.int64(), unit="none", frame="none", description="the sample's optimiser seed"),
        column(MR_WEIGHT, pa.float64(), unit="1", frame="none", description="the objective's miss-rate weight"),
        column(KEPT_MASS, pa.float64(), unit="1", frame="none",
               description="share of the sample's heatmap mass in the cells the optimiser searched (the rest "
               "counted as missed)"),
    ]
)  # fmt: skip
