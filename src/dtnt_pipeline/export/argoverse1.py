"""Argoverse 1 motion-forecasting leaderboard submission: the h5 file of argoverse-api's
``generate_forecasting_h5`` (needs the optional ``h5py``: ``pip install 'dtnt-pipeline[argoverse1]'``).

Followed: argoverse/argoverse-api @ f886ac54, ``argoverse/evaluation/competition_util.py``
``generate_forecasting_h5``: one dataset ``argoverse_forecasting``, gzip level 9, float64 rows
``[sequence id, x, y, probability]``, 30 rows (the 30 future steps, 10 Hz, world frame, x and y rounded to
float32) per predicted trajectory, trajectories of a sequence one after another; the sequence id is the
integer name of the sequence's CSV file. The server takes the top-K by probability for top-K metrics.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.export.checks import FormatSpec, Submission
from dtnt_pipeline.io.atomic import write_bytes_atomic

SPEC = FormatSpec(dataset="argoverse1", num_future_steps=30, max_candidates=None)
DATASET_NAME = "argoverse_forecasting"


def forecasting_rows(submission: Submission) -> np.ndarray:
    """(candidates * 30, 4) float64 rows [sequence id, x, y, probability], as generate_forecasting_h5 writes."""
    try:
        keys = np.array([int(s) for s in submission.scenario_ids], dtype=np.float64)
    except ValueError as exc:
        raise StageError(f"an Argoverse 1 sequence id is not an integer ({exc})") from exc
    t = submission.trajectories_m.shape[2]
    present = submission.present
    xy = submission.trajectories_m[present].astype(np.float32).astype(np.float64).reshape(-1, 2)
    per_row = present.sum(axis=1) * t
    return np.column_stack([np.repeat(keys, per_row), xy, np.repeat(submission.probabilities[present], t)])


def write_argoverse1(submission: Submission, out: Path) -> Path:
    """Write the h5 file to ``out``; StageError when h5py is not installed."""
    try:
        import h5py  # noqa: F401  (h5_image needs it: refuse early with the install line)
    except ImportError as exc:
        raise StageError(
            "the Argoverse 1 export needs h5py: pip install 'dtnt-pipeline[argoverse1]' (or pip install h5py)"
        ) from exc
    rows = forecasting_rows(submission)
    out = Path(out)
    write_bytes_atomic(out, h5_image(rows))
    return out


def h5_image(rows: np.ndarray) -> bytes:
    """The bytes of the h5 file holding `rows`, built in memory (h5py on a BytesIO): HDF5
    never writes to disk itself, so a failed write (a full disk, a file size limit) is one OSError of the
    atomic writer naming the file, not HDF5's own errors on a half-written file."""
    import h5py

    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as handle:
        handle.create_dataset(DATASET_NAME, data=rows, compression="gzip", compression_opts=9)
    return buffer.getvalue()
