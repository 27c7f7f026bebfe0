"""Schema of `WORK_DIR/goals/`: one row per sample, dense goal candidates in the normalised frame.

For a sample with N candidates and M map polylines (the same polylines, in the same order, as its vectors row):
``goals``: (N, 2) float32 metres; ``goal_lane``: (N,) int32 index of the nearest lane-centerline polyline
(used for lane filtering at inference); ``goal_label``: index of the candidate nearest the ground-truth endpoint
(-1 when the future is unknown); ``goal_label_dist_m``: its distance (NaN when unknown); ``lane_label``: index of
the map polyline (a lane centerline) minimising min_i ||l_i - y||^2 (-1 when unknown); ``endpoint_in_region``:
whether the endpoint lies inside the candidate region (within radius of a centerline / inside a lane polygon).
"""

from __future__ import annotations

import pyarrow as pa

SCHEMA_VERSION = 1
STAGE = "goals"

SAMPLE_ID = "sample_id"
GOALS = "goals"
GOAL_LANE = "goal_lane"
GOAL_LABEL = "goal_label"
GOAL_LABEL_DIST_M = "goal_label_dist_m"
LANE_LABEL = "lane_label"
LANE_LABEL_DIST_M = "lane_label_dist_m"  # sqrt of the paper's d(l, y)
ENDPOINT_IN_REGION = "endpoint_in_region"
NUM_GOALS = "num_goals"

ARROW_SCHEMA = pa.schema(
    [
        (SAMPLE_ID, pa.string()),
        (NUM_GOALS, pa.int32()),
        (GOALS, pa.list_(pa.list_(pa.float32(), 2))),
        (GOAL_LANE, pa.list_(pa.int32())),
        (GOAL_LABEL, pa.int32()),
        (GOAL_LABEL_DIST_M, pa.float64()),
        (LANE_LABEL, pa.int32()),
        (LANE_LABEL_DIST_M, pa.float64()),
        (ENDPOINT_IN_REGION, pa.bool_()),
    ]
)
