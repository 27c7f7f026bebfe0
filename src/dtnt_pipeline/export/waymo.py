"""Waymo Open Motion challenge submission: ``MotionChallengeSubmission`` shards in a ``.tar.gz``.

Followed: waymo-research/waymo-open-dataset @ 99a4cb3f, ``src/waymo_open_dataset/protos/motion_submission.proto``
and ``metrics/motion_metrics.cc``: one ``ChallengeScenarioPredictions`` per scenario holding a
``SingleObjectPrediction`` per ``tracks_to_predict`` object (``object_id`` = the track's id, not its index),
each with up to 6 ``ScoredTrajectory`` of exactly 16 points: 2 Hz, scenario steps 15, 20, ..., 90, i.e.
future indices 4, 9, ..., 79 of the 80-step 10 Hz future (`prediction_future_indices`). Confidences are
the predicted probabilities. The archive holds ``submission.binproto-<k>-of-<n>`` files, each a serialised
submission with the same header (account, method, ...) and a share of the scenarios.
"""

from __future__ import annotations

import io
import itertools
import tarfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.export import waymo_proto
from dtnt_pipeline.export.checks import FormatSpec, Submission
from dtnt_pipeline.io.atomic import open_atomic
from dtnt_pipeline.metrics.waymo_motion import prediction_future_indices

SPEC = FormatSpec(dataset="waymo", num_future_steps=80, max_candidates=6)
SHARD_NAME = "submission.binproto"


@dataclass(frozen=True)
class WaymoHeader:
    """The submission's account and method fields (MotionChallengeSubmission 3 to 13)."""

    account_name: str
    unique_method_name: str
    authors: tuple[str, ...] = ()
    affiliation: str = ""
    description: str = ""
    method_link: str = ""
    uses_lidar_data: bool = False
    uses_camera_data: bool = False
    uses_public_model_pretraining: bool = False
    public_model_names: tuple[str, ...] = ()
    num_model_parameters: str = ""


def _object_ids(track_ids: np.ndarray) -> np.ndarray:
    try:
        ids = np.array([int(t) for t in track_ids], dtype=np.int64)
    except ValueError as exc:
        raise StageError(f"a Waymo track id is not an integer ({exc})") from exc
    if ((ids < -(2**31)) | (ids >= 2**31)).any():
        raise StageError("a Waymo track id does not fit the int32 object_id")
    return ids


def _scenario_messages(submission: Submission) -> Iterator[Any]:
    """ChallengeScenarioPredictions per scenario (first-seen order), objects in the order of the data."""
    index = prediction_future_indices()
    points = submission.trajectories_m[:, :, index].astype(np.float32)  # (B, K, 16, 2)
    ids = _object_ids(submission.track_ids)
    order: dict[str, list[int]] = {}
    for row, scenario in enumerate(submission.scenario_ids):
        order.setdefault(str(scenario), []).append(row)
    for scenario, rows in order.items():
        message = waymo_proto.ChallengeScenarioPredictions(scenario_id=scenario)
        predictions = message.single_predictions.predictions
        for row in rows:
            obj = predictions.add(object_id=int(ids[row]))
            for k in np.flatnonzero(submission.present[row]):
                scored = obj.trajectories.add(confidence=float(submission.probabilities[row, k]))
                scored.trajectory.center_x.extend(points[row, k, :, 0].tolist())
                scored.trajectory.center_y.extend(points[row, k, :, 1].tolist())
        yield message


def header_message(header: WaymoHeader) -> Any:
    """The MotionChallengeSubmission header (no scenarios); StageError without account or method name."""
    if not header.account_name or not header.unique_method_name:
        raise StageError("the Waymo submission needs --account-name and --method-name")
    message = waymo_proto.MotionChallengeSubmission(
        submission_type=waymo_proto.MOTION_PREDICTION,
        account_name=header.account_name,
        unique_method_name=header.unique_method_name,
        affiliation=header.affiliation,
        description=header.description,
        method_link=header.method_link,
        uses_lidar_data=header.uses_lidar_data,
        uses_camera_data=header.uses_camera_data,
        uses_public_model_pretraining=header.uses_public_model_pretraining,
        num_model_parameters=header.num_model_parameters,
    )
    message.authors.extend(header.authors)
    message.public_model_names.extend(header.public_model_names)
    return message


def header_warnings(header: WaymoHeader) -> list[str]:
    """Warnings for the header fields the challenge's submission form asks for but the file leaves empty."""
    missing = [option for option, value in (("--author", header.authors), ("--affiliation", header.affiliation))
               if not value]  # fmt: skip
    if not missing:
        return []
    fields = " and ".join("authors" if o == "--author" else "affiliation" for o in missing)
    return [f"the Waymo submission's {fields} {'is' if len(missing) == 1 else 'are'} empty: the challenge's "
            f"submission form needs them; set {' and '.join(missing)}" + (" (repeat --author for each)"
            if "--author" in missing else "")]  # fmt: skip


def submission_shards(submission: Submission, header: WaymoHeader, scenarios_per_shard: int) -> Iterator[bytes]:
    """Serialised MotionChallengeSubmission shards of at most ``scenarios_per_shard`` scenarios each, made one
    at a time (a shard's messages are freed before the next is built)."""
    if scenarios_per_shard < 1:
        raise StageError("--scenarios-per-shard must be at least 1")
    scenarios = _scenario_messages(submission)
    while True:
        message = header_message(header)
        message.scenario_predictions.extend(itertools.islice(scenarios, scenarios_per_shard))
        if not len(message.scenario_predictions):
            return
        yield bytes(message.SerializeToString(deterministic=True))


def num_shards(submission: Submission, scenarios_per_shard: int) -> int:
    """How many shards `submission_shards` makes (at least one scenario each)."""
    return -(-len(set(submission.scenario_ids)) // scenarios_per_shard)


def write_waymo(submission: Submission, out: Path, header: WaymoHeader, scenarios_per_shard: int = 10_000) -> Path:
    """Write ``out`` (.tar.gz) holding ``submission.binproto-<k>-of-<n>``; returns ``out``."""
    if len(submission.scenario_ids) == 0:
        raise StageError("--data holds no samples: nothing to submit")
    count = num_shards(submission, scenarios_per_shard)
    with open_atomic(Path(out), "wb") as handle, tarfile.open(fileobj=handle, mode="w:gz") as archive:
        for k, data in enumerate(submission_shards(submission, header, scenarios_per_shard)):
            info = tarfile.TarInfo(f"{SHARD_NAME}-{k:05d}-of-{count:05d}")
            info.size = len(data)
            info.mode = 0o644
            archive.addfile(info, io.BytesIO(data))
    return Path(out)
