"""Reading the rows a figure needs: one sample's vectors, goal candidates, heatmap and predictions.

Everything returned is in the sample's normalised frame (target at the origin, heading along +y); world-frame
predictions are rotated with the sample's origin / theta on the way in. Rows are found by streaming the
stage shards with a filter on ``sample_id``; no stage is read whole.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from dtnt_pipeline.dataset.heatmap_stage import HEATMAP_COLUMNS, heatmap_batch, open_heatmap_stage
from dtnt_pipeline.errors import StageError
from dtnt_pipeline.goals.heatmap import Heatmap
from dtnt_pipeline.io.arrow import row_array
from dtnt_pipeline.predict.check_predictions import check_values, read_predictions_table
from dtnt_pipeline.runner.fingerprint import check_fingerprint
from dtnt_pipeline.runner.manifest import MANIFEST_FILE, read_manifest
from dtnt_pipeline.runner.stage_reader import StageView, check_made_from
from dtnt_pipeline.schemas import goals as G
from dtnt_pipeline.schemas import predictions as P
from dtnt_pipeline.schemas import vectors as S
from dtnt_pipeline.vectors.frame import to_normalised
from dtnt_pipeline.vectors.window import WINDOW_MARGIN_M, WINDOW_MIN_M, half_width_m
from dtnt_pipeline.workdir import GOALS, VECTORS, WorkDir

DEFAULT_WINDOW_HALF_WIDTH_M = 50.0
EXAMPLE_IDS = 3

SCENE_COLUMNS = [
    S.SAMPLE_ID, S.ORIGIN_X_M, S.ORIGIN_Y_M, S.THETA_RAD, S.TARGET_HISTORY, S.TARGET_FUTURE, S.TARGET_FUTURE_VALID,
    S.AGENT_VECTORS, S.AGENT_VECTOR_POLYLINE, S.AGENT_IS_TARGET, S.MAP_VECTORS, S.MAP_VECTOR_POLYLINE,
    S.MAP_POLYLINE_KIND, S.TARGET_SPEED_MPS,
]  # fmt: skip


@dataclass(frozen=True)
class Selection:
    """One goal selector's output for one sample, normalised frame.

    goals: (K, 2) float64 metres; trajectories: (K, T, 2) float64 metres or None (goals only);
    probabilities: (K,) float64 (need not sum to 1).
    """

    goals: np.ndarray
    probabilities: np.ndarray
    trajectories: np.ndarray | None = None


@dataclass(frozen=True)
class Scene:
    """Everything `viz.scene` draws for one sample, normalised frame, metres.

    history_m (T_obs, 2) and future_m (T, 2) NaN where invalid, future_valid (T,); agent_vectors (V_a, 6) with
    agent_vector_polyline (V_a,) and agent_is_target (A,); map_vectors (V_m, 5) with map_vector_polyline
    (V_m,) and map_polyline_kind (M,); candidates (N, 2) goal candidates or None; heatmap or None;
    window_half_width_m the world-axis-aligned map window around the origin used by preprocessing.
    """

    sample_id: str
    origin_m: np.ndarray
    theta_rad: float
    history_m: np.ndarray
    future_m: np.ndarray
    future_valid: np.ndarray
    agent_vectors: np.ndarray
    agent_vector_polyline: np.ndarray
    agent_is_target: np.ndarray
    map_vectors: np.ndarray
    map_vector_polyline: np.ndarray
    map_polyline_kind: np.ndarray
    window_half_width_m: float = DEFAULT_WINDOW_HALF_WIDTH_M
    candidates: np.ndarray | None = None
    heatmap: Heatmap | None = None

    def to_scene_frame(self, world_points: np.ndarray) -> np.ndarray:
        """World (..., 2) points -> this sample's normalised frame (float64)."""
        return to_normalised(world_points, float(self.origin_m[0]), float(self.origin_m[1]), self.theta_rad)


# ----------------------------------------------------------------------------------------------------------
# Streaming rows by sample id


def filter_rows(
    view: StageView, sample_ids: Sequence[str], columns: list[str], id_column: str = S.SAMPLE_ID
) -> pa.Table:
    """The rows of a verified stage's shards whose `id_column` is in `sample_ids` (streamed with a filter)."""
    try:
        dataset = ds.dataset([str(p) for p in view.paths], format="parquet")
        return dataset.to_table(columns=columns, filter=ds.field(id_column).isin(list(sample_ids)))
    except (pa.ArrowException, OSError) as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise StageError(f"{view.stage_dir} cannot be read ({reason}): re-run the stage with --overwrite") from exc


def open_vectors(vectors_dir: Path, columns: Sequence[str] = (S.SAMPLE_ID,)) -> StageView:
    """The verified vectors stage (sizes, schemas, columns; a figure reads a few rows, so no content hash)."""
    return VECTORS.open(vectors_dir, columns, verify_hash=False)


def first_sample_ids(vectors_dir: Path, n: int = EXAMPLE_IDS) -> list[str]:
    """The first `n` sample ids of a vectors directory (for error messages)."""
    for batch in open_vectors(vectors_dir).iter_batches([S.SAMPLE_ID], batch_size=max(n, 1)):
        return [str(s) for s in batch.column(0).to_pylist()[:n]]
    return []


def all_sample_ids(vectors_dir: Path) -> list[str]:
    """Every sample id of a vectors directory, in shard order (reads only the id column)."""
    batches = open_vectors(vectors_dir).iter_batches([S.SAMPLE_ID])
    return [str(s) for b in batches for s in b.column(0).to_pylist()]


def random_sample_ids(vectors_dir: Path, n: int, seed: int) -> list[str]:
    """`n` distinct sample ids drawn with `numpy.random.default_rng(seed)` (all of them when fewer)."""
    ids = all_sample_ids(vectors_dir)
    rng = np.random.default_rng(seed)
    picked = rng.choice(len(ids), size=min(n, len(ids)), replace=False)
    return [ids[i] for i in picked]


def _index(table: pa.Table, id_column: str) -> dict[str, int]:
    return {str(s): i for i, s in enumerate(table.column(id_column).to_pylist())}


def _missing_error(vectors_dir: Path, missing: list[str]) -> StageError:
    examples = ", ".join(first_sample_ids(vectors_dir))
    shown = ", ".join(missing[:EXAMPLE_IDS])
    return StageError(f"sample ID {shown} not found in {vectors_dir}; e.g. {examples}")


# ----------------------------------------------------------------------------------------------------------
# Scenes


def _window_half_width_m(vectors_dir: Path, speed_mps: float) -> float:
    """The map window of a sample as the vectors manifest records it (fixed, or the horizon rule)."""
    config = (read_manifest(vectors_dir) or {}).get("config", {})
    fixed = config.get("window_half_width_m", DEFAULT_WINDOW_HALF_WIDTH_M)
    if fixed is not None:
        return float(fixed)
    return half_width_m(speed_mps, config.get("window_min_m", WINDOW_MIN_M), config.get("window_horizon_s"),
                        config.get("window_margin_m", WINDOW_MARGIN_M))  # fmt: skip


def _scene_from_row(table: pa.Table, row: int, vectors_dir: Path) -> Scene:
    def col(name: str) -> np.ndarray:
        return row_array(table.column(name), row)

    def scalar(name: str) -> float:
        return float(table.column(name)[row].as_py())

    window_half_width_m = _window_half_width_m(vectors_dir, scalar(S.TARGET_SPEED_MPS))

    return Scene(
        sample_id=str(table.column(S.SAMPLE_ID)[row].as_py()),
        origin_m=np.array([scalar(S.ORIGIN_X_M), scalar(S.ORIGIN_Y_M)]),
        theta_rad=scalar(S.THETA_RAD),
        history_m=col(S.TARGET_HISTORY).astype(np.float64).reshape(-1, 2),
        future_m=col(S.TARGET_FUTURE).astype(np.float64).reshape(-1, 2),
        future_valid=col(S.TARGET_FUTURE_VALID).astype(bool),
        agent_vectors=col(S.AGENT_VECTORS).reshape(-1, len(S.AGENT_VECTOR_FIELDS)),
        agent_vector_polyline=col(S.AGENT_VECTOR_POLYLINE),
        agent_is_target=col(S.AGENT_IS_TARGET).astype(bool),
        map_vectors=col(S.MAP_VECTORS).reshape(-1, len(S.MAP_VECTOR_FIELDS)),
        map_vector_polyline=col(S.MAP_VECTOR_POLYLINE),
        map_polyline_kind=col(S.MAP_POLYLINE_KIND),
        window_half_width_m=window_half_width_m,
    )


def _goal_candidates(data_dir: Path, sample_ids: Sequence[str]) -> dict[str, np.ndarray]:
    """Goal candidates per sample from WORK/goals when that stage has run (empty dict otherwise)."""
    goals_dir = WorkDir(data_dir).goals
    if not (goals_dir / MANIFEST_FILE).exists():
        return {}
    view = GOALS.open(goals_dir, [G.SAMPLE_ID, G.GOALS])
    check_made_from(view, WorkDir(data_dir).vectors)
    table = filter_rows(view, sample_ids, [G.SAMPLE_ID, G.GOALS])
    column = table.column(G.GOALS)
    return {sid: row_array(column, i).astype(np.float64) for sid, i in _index(table, G.SAMPLE_ID).items()}


def heatmaps_present(data_dir: Path) -> bool:
    """Whether WORK/heatmaps holds a stage (its manifest)."""
    return (WorkDir(data_dir).heatmaps / MANIFEST_FILE).exists()


def load_heatmaps(data_dir: Path, sample_ids: Sequence[str]) -> dict[str, Heatmap]:
    """Heatmaps of the given samples from WORK/heatmaps (StageError when there is none).

    Only the shards its manifest vouches for are read (runner/stage_reader.py), and only when the stage was made
    from this work directory's vectors.
    """
    heat_dir = WorkDir(data_dir).heatmaps
    if not heatmaps_present(data_dir):
        raise StageError(f"{heat_dir} has no heatmaps: run `dtnt pseudo-label` first")
    view = open_heatmap_stage(heat_dir, WorkDir(data_dir).vectors)
    batch = heatmap_batch(filter_rows(view, sample_ids, HEATMAP_COLUMNS), source=heat_dir)
    return {sid: batch.heatmap(i) for i, sid in enumerate(batch.sample_ids)}


def load_scenes(data_dir: Path, sample_ids: Sequence[str], heatmaps: bool | None = None) -> list[Scene]:
    """Scenes of `sample_ids` (in that order) from WORK_DIR/vectors, with goal candidates and heatmaps.

    heatmaps: True requires WORK/heatmaps to hold every sample, False skips them, None adds them when present.
    Raises StageError naming the first missing ids and a few ids that do exist.
    """
    data_dir = Path(data_dir)
    vectors_dir = WorkDir(data_dir).vectors
    table = filter_rows(open_vectors(vectors_dir, SCENE_COLUMNS), sample_ids, SCENE_COLUMNS)
    index = _index(table, S.SAMPLE_ID)
    missing = [s for s in sample_ids if s not in index]
    if missing:
        raise _missing_error(vectors_dir, missing)
    candidates = _goal_candidates(data_dir, sample_ids)
    heat = _scene_heatmaps(data_dir, sample_ids, heatmaps)
    return [_with_extras(_scene_from_row(table, index[s], vectors_dir), candidates.get(s), heat.get(s))
            for s in sample_ids]  # fmt: skip


def _scene_heatmaps(data_dir: Path, sample_ids: Sequence[str], heatmaps: bool | None) -> dict[str, Heatmap]:
    if heatmaps is False or (heatmaps is None and not heatmaps_present(data_dir)):
        return {}
    heat = load_heatmaps(data_dir, sample_ids)
    missing = [s for s in sample_ids if s not in heat]
    if heatmaps and missing:
        raise StageError(f"{WorkDir(data_dir).heatmaps} has no heatmap for {', '.join(missing[:EXAMPLE_IDS])}")
    return heat


def _with_extras(scene: Scene, candidates: np.ndarray | None, heatmap: Heatmap | None) -> Scene:
    return replace(scene, candidates=candidates, heatmap=heatmap)


def load_scene(data_dir: Path, sample_id: str, heatmaps: bool | None = None) -> Scene:
    """The scene of one sample (see `load_scenes`)."""
    return load_scenes(data_dir, [sample_id], heatmaps=heatmaps)[0]


# ----------------------------------------------------------------------------------------------------------
# Predictions


def _read_prediction_rows(path: Path, sample_ids: Sequence[str], vectors_dir: Path | None = None) -> pa.Table:
    columns = [P.SAMPLE_ID, P.TRAJECTORIES, P.PROBABILITIES, P.GOALS, P.SELECTOR]
    read_predictions_table(path, [P.SAMPLE_ID])  # one-line refusals for a missing / non-Parquet file
    if vectors_dir is not None:
        check_fingerprint(path, vectors_dir)
    table = pq.read_table(path, columns=columns, filters=[(P.SAMPLE_ID, "in", list(sample_ids))])
    check_values(table, path)
    return table


def _selection_from_row(table: pa.Table, row: int, scene: Scene) -> Selection:
    trajectories = P.padded_trajectories(table.column(P.TRAJECTORIES).slice(row, 1))[0]
    goals = row_array(table.column(P.GOALS), row).reshape(-1, 2)
    return Selection(
        goals=scene.to_scene_frame(goals),
        probabilities=row_array(table.column(P.PROBABILITIES), row).astype(np.float64),
        trajectories=scene.to_scene_frame(trajectories) if trajectories.size else None,
    )


def load_selections(
    prediction_paths: Sequence[Path], scenes: Sequence[Scene], vectors_dir: Path | None = None
) -> list[dict[str, Selection]]:
    """Per scene, {selector: Selection} from predictions files (world frame) rotated into the scene's frame.

    Each file's ``selector`` column names the panel; panels keep file order. Two files (or rows) giving the
    same selector for one sample raise StageError. A sample absent from every file gets an empty dict.
    With `vectors_dir`, a file made from other data is refused (runner.fingerprint.check_fingerprint).
    """
    ids = [s.sample_id for s in scenes]
    out: list[dict[str, Selection]] = [{} for _ in scenes]
    position = {sid: i for i, sid in enumerate(ids)}
    for path in prediction_paths:
        table = _read_prediction_rows(Path(path), ids, vectors_dir)
        selectors = table.column(P.SELECTOR).to_pylist()
        for row, sid in enumerate(table.column(P.SAMPLE_ID).to_pylist()):
            panels, name = out[position[sid]], str(selectors[row])
            if name in panels:
                raise StageError(f"selector {name!r} appears twice for {sid} (in {path} or an earlier file)")
            panels[name] = _selection_from_row(table, row, scenes[position[sid]])
    return out


def pick_selections(selections: dict[str, Selection], names: Sequence[str] | None) -> dict[str, Selection]:
    """The selections named in `names`, in that order (all of them when None); StageError for unknown names."""
    if names is None:
        return dict(selections)
    unknown = [n for n in names if n not in selections]
    if unknown:
        known = ", ".join(selections) or "none"
        raise StageError(f"selector {', '.join(unknown)} not in the predictions (they hold: {known})")
    return {n: selections[n] for n in names}
