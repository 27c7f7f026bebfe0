"""Argoverse 2 motion-forecasting challenge submission: the av2-api ``ChallengeSubmission`` parquet.

Followed: argoverse/av2-api @ b7321d1f, ``src/av2/datasets/motion_forecasting/eval/submission.py``
(``SUBMISSION_COL_NAMES``, ``ChallengeSubmission.to_parquet`` / ``from_parquet``): one row per scenario,
track and predicted world; columns ``scenario_id`` (string), ``track_id`` (string), ``probability`` (double,
the scenario-level probability of that world, summing to 1 per scenario), ``predicted_trajectory_x`` and
``predicted_trajectory_y`` (list<double> of the 60 future steps, 10 Hz, world frame). ``from_parquet``
groups by scenario and track and stacks the rows; the single-agent challenge scores the focal track.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.export.checks import FormatSpec, Submission
from dtnt_pipeline.io.atomic import write_parquet_atomic

SPEC = FormatSpec(dataset="argoverse2", num_future_steps=60, max_candidates=6)
COLUMNS = ("scenario_id", "track_id", "probability", "predicted_trajectory_x", "predicted_trajectory_y")
ARROW_SCHEMA = pa.schema(
    [
        ("scenario_id", pa.string()),
        ("track_id", pa.string()),
        ("probability", pa.float64()),
        ("predicted_trajectory_x", pa.list_(pa.float64())),
        ("predicted_trajectory_y", pa.list_(pa.float64())),
    ]
)


def submission_table(submission: Submission) -> pa.Table:
    """The ChallengeSubmission table: a row per present candidate, scenario by scenario, in the stored order."""
    scenarios = submission.scenario_ids
    if len(set(scenarios)) != len(scenarios):
        raise StageError("some scenarios have more than one target; the Argoverse 2 export takes the focal track only")
    present = submission.present
    t = submission.trajectories_m.shape[2]
    flat = submission.trajectories_m[present]  # (rows, T, 2), row-major: scenario by scenario
    counts = present.sum(axis=1)
    offsets = pa.array(np.arange(len(flat) + 1, dtype=np.int32) * t)
    columns = [
        pa.array(np.repeat(scenarios, counts).tolist(), pa.string()),
        pa.array(np.repeat(submission.track_ids, counts).tolist(), pa.string()),
        pa.array(submission.probabilities[present], pa.float64()),
        pa.ListArray.from_arrays(offsets, pa.array(flat[..., 0].reshape(-1), pa.float64())),
        pa.ListArray.from_arrays(offsets, pa.array(flat[..., 1].reshape(-1), pa.float64())),
    ]
    return pa.Table.from_arrays(columns, schema=ARROW_SCHEMA)


def write_argoverse2(submission: Submission, out: Path) -> Path:
    """Write the submission parquet to ``out`` (atomically); returns ``out``."""
    write_parquet_atomic(Path(out), submission_table(submission), compression="snappy")
    return Path(out)
