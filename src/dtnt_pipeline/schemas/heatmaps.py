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

from dtnt_pipeline.schemas.columns import column, described_schema

SCHEMA_VERSION = 1
STAGE = "heatmaps"

SAMPLE_ID = "sample_id"
GOALS = "goals"
PROBS = "probs"
NUM_CANDIDATES = "num_candidates"
LANES_KEPT = "lanes_kept"

ARROW_SCHEMA = described_schema(
    [
        column(SAMPLE_ID, pa.string(), unit="none", frame="none", description="the vectors row's sample id"),
        column(GOALS, pa.list_(pa.list_(pa.float32(), 2)), unit="m", frame="normalised", components=("x", "y"),
               description="(N, 2) the candidates kept (probability >= min_prob, after lane filtering)"),
        column(PROBS, pa.list_(pa.float32()), unit="1", frame="none",
               description="(N,) their stage-1 probabilities (sum <= 1: the mass below min_prob is dropped)"),
        column(NUM_CANDIDATES, pa.int32(), unit="1", frame="none",
               description="the sample's candidate count before thresholding"),
        column(LANES_KEPT, pa.int32(), unit="1", frame="none", description="lanes surviving lane filtering"),
    ]
)  # fmt: skip
