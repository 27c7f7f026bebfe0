"""Schema of `WORK_DIR/pseudo_labels/`: the offline optimiser's goal set per sample.

``goals``: (K, 2) float32 metres, normalised frame; expected errors are over the sample's heatmap.
"""

from __future__ import annotations

import pyarrow as pa

SCHEMA_VERSION = 1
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

ARROW_SCHEMA = pa.schema(
    [
        (SAMPLE_ID, pa.string()),
        (GOALS, pa.list_(pa.list_(pa.float32(), 2))),
        (EXPECTED_MISS_RATE, pa.float64()),
        (EXPECTED_FDE_M, pa.float64()),
        (EXPECTED_COST, pa.float64()),
        (EVALUATIONS, pa.int64()),
        (TIME_MS, pa.float64()),
        (SEED, pa.int64()),
        (MR_WEIGHT, pa.float64()),
    ]
)
