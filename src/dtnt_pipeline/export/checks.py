"""What every submission format needs from predictions.parquet + WORK_DIR/vectors/, and the refusals.

`load_submission` joins the predictions with the samples of the vectors stage (the ids the leaderboards
expect come from there: scenario id, target track id, dataset, whether the sample has a future) and refuses,
with a `StageError` naming the first offenders, an export the leaderboard would reject:

- a sample of ``--data`` without a prediction, or a prediction for a sample not in ``--data``;
- data of another dataset than the format's;
- more candidates than the format scores (K limit), none, or candidates with non-finite points (rows may
  have different numbers of candidates);
- trajectories with another number of steps than the format's future, or points beyond float32's range (the
  files hold float32: such a point would become an infinity);
- the wrong split: ``split="test"`` needs samples without a future (the leaderboards score the test split,
  whose raw files hold no future), ``split="validation"`` samples with one;
- probabilities that are negative, non-finite or all zero. Probabilities that do not sum to 1 (tolerance
  1e-6) are normalised, and a warning says how many rows were.

`Submission.checks` names every check passed, with its value (``dtnt export`` prints them in its summary line).
A warning (not a refusal) names the inputs `dtnt preprocess` skipped (``vectors/_errors.jsonl`` records with
``"skipped": true``; its warnings are not counted).
Predictions made from other data than the vectors stage are refused (`runner.fingerprint.check_fingerprint`; a
file without a fingerprint gets a warning on stderr, as in `dtnt evaluate`), and so is, in one line, a
predictions path that is missing, a directory or not Parquet.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dtnt_pipeline.errors import StageError
from dtnt_pipeline.runner.errors_log import ERRORS_FILE, skipped_targets
from dtnt_pipeline.runner.fingerprint import check_fingerprint, file_fingerprint
from dtnt_pipeline.schemas import predictions as P
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.workdir import VECTORS

SPLITS = ("test", "validation")
PROBABILITY_TOLERANCE = 1e-6
_SAMPLE_COLUMNS = [S.SAMPLE_ID, S.SCENARIO_ID, S.DATASET, S.TARGET_TRACK_ID, S.TARGET_TYPE, S.TARGET_FUTURE_VALID]


@dataclass(frozen=True)
class FormatSpec:
    """A leaderboard format: its dataset, future steps (10 Hz) and the most candidates it scores."""

    dataset: str
    num_future_steps: int
    max_candidates: int | None


@dataclass(frozen=True)
class Submission:
    """B samples in the order of the vectors stage, checked; up to K candidates each.

    scenario_ids, track_ids: (B,) str; object_types: (B,) int8 AgentType; trajectories_m: (B, K, T, 2)
    float64 WORLD frame; probabilities: (B, K) float64 summing to 1 per row over the present candidates;
    present: (B, K) bool, the row's own candidates (a row with fewer than K is padded with NaN); warnings: for
    a person.
    """

    scenario_ids: np.ndarray
    track_ids: np.ndarray
    object_types: np.ndarray
    trajectories_m: np.ndarray
    probabilities: np.ndarray
    present: np.ndarray
    warnings: list[str] = field(default_factory=list)
    checks: list[str] = field(default_factory=list)  # every check passed, in the order run (the summary line)


def _examples(values: Sequence[object] | np.ndarray, limit: int = 3) -> str:
    shown = ", ".join(str(v) for v in list(values)[:limit])
    return shown + (", ..." if len(values) > limit else "")


def _load_samples(vectors_dir: Path) -> dict[str, np.ndarray]:
    table = VECTORS.open(vectors_dir, _SAMPLE_COLUMNS).read_table(_SAMPLE_COLUMNS)
    valid = table.column(S.TARGET_FUTURE_VALID).combine_chunks()
    offsets = valid.offsets.to_numpy().astype(np.int64)
    flat = np.concatenate([[0], np.cumsum(valid.flatten().to_numpy(zero_copy_only=False).astype(np.int64))])
    has_future = flat[offsets[1:] - offsets[0]] > flat[offsets[:-1] - offsets[0]]
    return {
        "sample_id": np.asarray(table.column(S.SAMPLE_ID).to_pylist(), dtype=object),
        "scenario_id": np.asarray(table.column(S.SCENARIO_ID).to_pylist(), dtype=object),
        "dataset": np.asarray(table.column(S.DATASET).to_pylist(), dtype=object),
        "track_id": np.asarray(table.column(S.TARGET_TRACK_ID).to_pylist(), dtype=object),
        "object_type": table.column(S.TARGET_TYPE).to_numpy().astype(np.int8),
        "has_future": has_future,
    }


def _match_rows(samples: dict[str, np.ndarray], prediction_ids: list[str]) -> np.ndarray:
    """(B,) index into the predictions of each sample; refuses missing, unknown and duplicate predictions."""
    if len(set(prediction_ids)) != len(prediction_ids):
        raise StageError("the predictions hold more than one row for some samples")
    index = {sid: i for i, sid in enumerate(prediction_ids)}
    known = set(samples["sample_id"])
    unknown = [s for s in prediction_ids if s not in known]
    if unknown:
        raise StageError(f"{len(unknown)} prediction(s) are for samples not in --data, e.g. {_examples(unknown)}")
    missing = [i for i, s in enumerate(samples["sample_id"]) if s not in index]
    if missing:
        pairs = [f"scenario {samples['scenario_id'][i]} track {samples['track_id'][i]}" for i in missing]
        raise StageError(
            f"{len(missing)} sample(s) of --data have no prediction ({_examples(pairs)}): the leaderboard "
            "needs one for every target; predict them all"
        )
    return np.array([index[s] for s in samples["sample_id"]], dtype=np.int64)


def _check_split(samples: dict[str, np.ndarray], split: str) -> None:
    if split not in SPLITS:
        raise StageError(f"unknown split {split!r}, expected one of {SPLITS}")
    has = samples["has_future"]
    wrong = np.flatnonzero(has if split == "test" else ~has)
    if len(wrong) == 0:
        return
    ids = samples["scenario_id"][wrong]
    if split == "test":
        raise StageError(
            f"{len(wrong)} sample(s) of --data have a ground-truth future (e.g. scenario {_examples(ids)}): "
            "the leaderboard scores the test split, whose files have none; preprocess the test split, or "
            "pass --split validation to export a labelled split"
        )
    raise StageError(f"{len(wrong)} sample(s) of --data have no future (e.g. {_examples(ids)}), not a validation split")


def normalise_probabilities(probabilities: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, int]:
    """(B, K) probabilities scaled to sum to 1 over each row's present candidates ((B, K) bool; absent ones stay
    NaN) and the number of rows that needed it. Refuses (StageError) negative or non-finite values and rows
    that sum to 0."""
    p = np.asarray(probabilities, dtype=np.float64)
    bad = present & (~np.isfinite(p) | (p < 0))
    if bad.any():
        raise StageError(f"{int(bad.any(axis=1).sum())} prediction row(s) have negative or non-finite probabilities")
    total = np.where(present, p, 0.0).sum(axis=1)
    if (total <= 0).any():
        raise StageError(f"{int((total <= 0).sum())} prediction row(s) have probabilities summing to 0")
    off = np.abs(total - 1.0) > PROBABILITY_TOLERANCE
    return np.where(present, p / total[:, None], np.nan), int(off.sum())


def _check_trajectories(trajectories: np.ndarray, counts: np.ndarray, spec: FormatSpec) -> np.ndarray:
    """(B, K) bool present candidates; refuses rows without one, K over the limit, wrong steps, NaN points."""
    k, t = trajectories.shape[1:3]
    if len(counts) and counts.min() == 0:
        raise StageError(f"{int((counts == 0).sum())} prediction row(s) have no candidate")
    if spec.max_candidates is not None and k > spec.max_candidates:
        raise StageError(
            f"the predictions have up to K = {k} candidates per target, the {spec.dataset} leaderboard scores at "
            f"most {spec.max_candidates}: predict with --k {spec.max_candidates} (or fewer)"
        )
    if t != spec.num_future_steps:
        raise StageError(
            f"the predictions have {t} steps, the {spec.dataset} format needs {spec.num_future_steps} (10 Hz)"
        )
    present = np.arange(k)[None, :] < counts[:, None]
    finite = np.isfinite(trajectories).all(axis=(2, 3))
    if (present & ~finite).any():
        rows = np.flatnonzero((present & ~finite).any(axis=1))
        raise StageError(f"{len(rows)} prediction row(s) have non-finite trajectory points")
    return present


def _list_lengths(column: pa.ChunkedArray) -> np.ndarray:
    """(R,) int64 number of elements of each row of a list column."""
    offsets = column.combine_chunks().offsets.to_numpy().astype(np.int64)
    return np.diff(offsets)


def _skipped_inputs(vectors_dir: Path) -> list[str]:
    """A warning when `dtnt preprocess` skipped inputs (records with ``"skipped": true``; its warnings, such as
    a dropped lane, are not counted): their scenarios cannot be in the submission."""
    skipped = skipped_targets(vectors_dir)
    if not skipped.count:
        return []
    return [
        f"{skipped.count} input(s) were skipped by `dtnt preprocess` (see {vectors_dir / ERRORS_FILE}, e.g. "
        f"{_examples(skipped.examples)}); their scenarios are not in the submission and the leaderboard may reject it"
    ]


def _check_float32(trajectories: np.ndarray, present: np.ndarray, samples: dict[str, np.ndarray]) -> None:
    """Refuse points the submission files cannot hold: they are float32 (Argoverse 1 h5, Waymo protos) or read
    as such, and a value beyond float32's range would become an infinity."""
    limit = float(np.finfo(np.float32).max)
    too_big = present & (np.abs(np.nan_to_num(trajectories, nan=0.0)) > limit).any(axis=(2, 3))
    if not too_big.any():
        return
    rows = np.flatnonzero(too_big.any(axis=1))
    first = rows[0]
    value = float(np.abs(trajectories[first][too_big[first]]).max())
    raise StageError(
        f"{len(rows)} prediction row(s) have trajectory points beyond float32's range (|x| <= {limit:.4g} m), "
        f"e.g. sample {samples['sample_id'][first]} with {value:.4g} m: the submission would hold infinities; "
        "re-run dtnt predict"
    )


def load_submission(vectors_dir: Path, predictions_path: Path, spec: FormatSpec, split: str = "test") -> Submission:
    """The checked submission of every sample of ``vectors_dir`` (see the module docstring for the refusals)."""
    samples = _load_samples(Path(vectors_dir))
    other = sorted(set(samples["dataset"]) - {spec.dataset})
    if other:
        raise StageError(f"--data holds {', '.join(other)} samples; this format takes {spec.dataset} data only")
    checks = [f"{spec.dataset} data"]
    # one line for a missing or non-Parquet file; refuses other data's predictions, warns (stderr) without a fingerprint
    check_fingerprint(Path(predictions_path), Path(vectors_dir))
    fingerprinted = file_fingerprint(Path(predictions_path)) is not None
    checks.append("predictions made from --data" if fingerprinted else "no data fingerprint (matched by sample id)")
    table = pq.read_table(predictions_path, columns=[P.SAMPLE_ID, P.TRAJECTORIES, P.PROBABILITIES])
    rows = _match_rows(samples, table.column(P.SAMPLE_ID).to_pylist())
    checks.append("one prediction per target, none for another sample")
    _check_split(samples, split)
    checks.append(f"{split} split (targets {'without' if split == 'test' else 'with'} a future)")
    try:
        trajectories = P.padded_trajectories(table.column(P.TRAJECTORIES))[rows]
    except ValueError as exc:
        raise StageError(f"{predictions_path}: {exc}") from exc
    probs = P.padded_vectors(table.column(P.PROBABILITIES))[rows]
    counts = _list_lengths(table.column(P.TRAJECTORIES))[rows]
    if not np.array_equal(counts, _list_lengths(table.column(P.PROBABILITIES))[rows]):
        raise StageError("some prediction rows have a different number of trajectories and probabilities")
    present = _check_trajectories(trajectories, counts, spec)
    limit = f"1 <= K <= {spec.max_candidates}" if spec.max_candidates is not None else "K >= 1"
    checks += ["as many probabilities as trajectories", limit, f"{spec.num_future_steps} steps", "finite points"]
    _check_float32(trajectories, present, samples)
    checks.append("points within float32")
    probs, renormalised = normalise_probabilities(probs, present)
    normalised = f" ({renormalised} rows normalised)" if renormalised else ""
    checks.append(f"probabilities finite, >= 0, not all 0{normalised}")
    warnings = _skipped_inputs(Path(vectors_dir))
    if renormalised:
        warnings.append(f"{renormalised} prediction row(s) had probabilities not summing to 1; normalised them")
    return Submission(
        scenario_ids=samples["scenario_id"],
        track_ids=samples["track_id"],
        object_types=samples["object_type"],
        trajectories_m=trajectories,
        probabilities=probs,
        present=present,
        warnings=warnings,
        checks=checks,
    )
