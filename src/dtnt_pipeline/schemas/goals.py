"""Schema of `WORK_DIR/goals/`: one row per sample, dense goal candidates in the normalised frame.

Made by `dtnt sample-goals` (goals/run.py): ``goals/part-0000k.parquet`` comes from
``vectors/part-0000k.parquet`` and keeps its row order, but a sample with no lane or no candidate gets an
error record in ``_errors.jsonl`` (kind ``no_lanes`` / ``no_goals``) and no row, so a goals shard may hold
fewer rows than its vectors shard: loaders must join the two on ``sample_id``, never zip them by position.

For a sample with N >= 1 candidates, its M map polylines indexed as in its vectors row:

- ``num_goals``: N.
- ``goals``: (N, 2) float32 metres, lattice points ``(i, j) * spacing_m`` (the manifest's config), sorted by
  ``j`` then ``i``; within ``radius_m`` of a centerline (``--region centerline``) and/or inside lane polygons.
- ``goal_lane``: (N,) int32 map-polyline index of the nearest lane centerline (ties: the lowest index).
- ``goal_cover_count`` (N,) int32 and ``goal_cover_lanes`` (C,) int32, C = sum of the counts: a ragged list
  per candidate, flattened in candidate order: candidate n's lanes are the next ``goal_cover_count[n]``
  map-polyline indices (ascending) of ``goal_cover_lanes``: the lanes whose sampling region (``radius_m`` of
  the centerline, or the lane polygon per ``--region``; `goals.lane_cover`) holds the candidate; at least
  one. Lane filtering at inference keeps a candidate when ANY of its lanes is kept.
- ``goal_label``: index into ``goals`` of the candidate nearest the ground-truth endpoint (the last valid
  point of ``target_future``); ``goal_label_dist_m``: its distance in metres.
- ``lane_label``: map-polyline index of the centerline nearest the endpoint by point-to-segment distance, the
  definition of ``goal_lane`` (ties: the lowest index); ``lane_label_dist_m``: that distance, metres.
- ``endpoint_in_region``: whether the endpoint lies in the candidate region (within radius_m of a centerline /
  inside a lane polygon, per --region).

Without a known endpoint (no future, or no valid future point): labels -1, distances NaN, endpoint_in_region
False.
"""

from __future__ import annotations

import pyarrow as pa

from dtnt_pipeline.schemas.columns import column, described_schema

SCHEMA_VERSION = 2  # 2: goal_cover_count / goal_cover_lanes; lane_label by segment distance
STAGE = "goals"

SAMPLE_ID = "sample_id"
GOALS = "goals"
GOAL_LANE = "goal_lane"
GOAL_COVER_COUNT = "goal_cover_count"
GOAL_COVER_LANES = "goal_cover_lanes"
GOAL_LABEL = "goal_label"
GOAL_LABEL_DIST_M = "goal_label_dist_m"
LANE_LABEL = "lane_label"
LANE_LABEL_DIST_M = "lane_label_dist_m"  # segment distance to the lane_label centerline
ENDPOINT_IN_REGION = "endpoint_in_region"
NUM_GOALS = "num_goals"

_XY = ("x", "y")
ARROW_SCHEMA = described_schema(
    [
        column(SAMPLE_ID, pa.string(), unit="none", frame="none", description="the vectors row's sample id"),
        column(NUM_GOALS, pa.int32(), unit="1", frame="none", description="N, the number of goal candidates"),
        column(GOALS, pa.list_(pa.list_(pa.float32(), 2)), unit="m", frame="normalised", components=_XY,
               description="(N, 2) lattice points (i, j) * spacing_m near the lanes, sorted by j then i"),
        column(GOAL_LANE, pa.list_(pa.int32()), unit="1", frame="none",
               description="(N,) map-polyline index of each candidate's nearest lane centerline"),
        column(GOAL_COVER_COUNT, pa.list_(pa.int32()), unit="1", frame="none",
               description="(N,) how many lanes' sampling regions hold each candidate"),
        column(GOAL_COVER_LANES, pa.list_(pa.int32()), unit="1", frame="none",
               description="(sum of goal_cover_count,) those lanes' map-polyline indices, candidate after candidate"),
        column(GOAL_LABEL, pa.int32(), unit="1", frame="none",
               description="index into goals of the candidate nearest the true endpoint; -1 without a future"),
        column(GOAL_LABEL_DIST_M, pa.float64(), unit="m", frame="none",
               description="distance from that candidate to the true endpoint; NaN without a future"),
        column(LANE_LABEL, pa.int32(), unit="1", frame="none",
               description="map-polyline index of the centerline nearest the true endpoint; -1 without a future"),
        column(LANE_LABEL_DIST_M, pa.float64(), unit="m", frame="none",
               description="segment distance from the true endpoint to that centerline; NaN without a future"),
        column(ENDPOINT_IN_REGION, pa.bool_(), unit="none", frame="none",
               description="whether the true endpoint lies in the candidate region"),
    ]
)  # fmt: skip
