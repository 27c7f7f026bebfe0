"""Schema of `WORK_DIR/heatmaps/`: per sample the candidates with probability >= min_prob (default 1e-5 for a
1 m cell, scaled by the cell area), and always the most probable ones until they hold 99.9% of the mass.

``goals``: (N, 2) float32 metres, normalised frame; ``probs``: (N,) float32, the stage-1 probabilities of those
candidates (they sum to at most 1: the mass below the threshold is dropped, not renormalised, so the sum is
the stored share of the mass);
``num_candidates``: the sample's candidate count before thresholding; ``lanes_kept``: lanes surviving lane
filtering.
"""

from __future__ import annotations

import pyarrow as pa

SCHEMA_VERSION = 1
STAGE = "heatmaps"

SAMPLE_ID = "sample_id"
GOALS = "goals"
PROBS = "probs"
NUM_CANDIDATES = "num_candidates"
LANES_KEPT = "lanes_kept"

ARROW_SCHEMA = pa.schema(
    [
        (SAMPLE_ID, pa.string()),
        (GOALS, pa.list_(pa.list_(pa.float32(), 2))),
        (PROBS, pa.list_(pa.float32())),
        (NUM_CANDIDATES, pa.int32()),
        (LANES_KEPT, pa.int32()),
    ]
)
