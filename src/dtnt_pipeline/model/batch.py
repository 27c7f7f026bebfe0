"""A batch of stage-1 samples as flat tensors, built with numpy from Arrow columns (no per-vector loops).

Layout for B samples with P polylines, V vectors and G goals in all:

- vectors, flat and sorted by polyline: ``vector_features`` (V, F) float32 (see model.features),
  ``vector_polyline`` (V,) int64 index in [0, P); ``polyline_lengths`` (P,) vectors per polyline.
- polylines, flat and sample-major: sample b owns polylines ``polyline_offsets[b] : polyline_offsets[b + 1]``,
  its agent polylines first (slot 0 is the target), then its map polylines in the vectors row's order.
  ``polyline_sample`` (P,) and ``polyline_slot`` (P,) locate each one in a padded (B, max_polylines) grid;
  ``polyline_is_lane`` (P,) marks lane centerlines (kind 0), the lane-scoring candidates.
- goals, flat and sample-major: ``goals`` (G, 2) float32 metres, ``goal_sample`` (G,),
  ``goal_offsets`` (B + 1,), ``goal_lane_slot`` (G,) padded-grid slot of each goal's nearest centerline
  (-1 none); ``goal_cover_goal`` (C,) flat goal index and ``goal_cover_slot`` (C,) padded-grid lane slot of
  every (goal, lane whose sampling region holds the goal) pair, for lane filtering.
- labels: ``goal_label`` (B,) index within the sample's goals, ``lane_label_slot`` (B,) slot, -1 unknown;
  ``future`` (B, T, 2) float32 metres, ``future_valid`` (B, T) bool, ``endpoint`` (B, 2) (the last valid
  future point), ``has_future`` (B,) bool.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import torch

from dtnt_pipeline.io.arrow import ragged
from dtnt_pipeline.model.features import (
    FeatureLayout,
    agent_polyline_features,
    map_polyline_features,
    write_agent_geometry,
    write_map_geometry,
)
from dtnt_pipeline.model.goal_layout import GoalLayout, goal_layout
from dtnt_pipeline.schemas import goals as gs
from dtnt_pipeline.schemas import vectors as vs

VECTOR_COLUMNS = [
    vs.SAMPLE_ID,
    vs.TARGET_FUTURE,
    vs.TARGET_FUTURE_VALID,
    vs.AGENT_VECTORS,
    vs.AGENT_VECTOR_POLYLINE,
    vs.AGENT_TYPE,
    vs.AGENT_IS_TARGET,
    vs.MAP_VECTORS,
    vs.MAP_VECTOR_POLYLINE,
    vs.MAP_POLYLINE_KIND,
    vs.MAP_TURN_DIRECTION,
    vs.MAP_IS_INTERSECTION,
    vs.MAP_HAS_TRAFFIC_CONTROL,
    vs.MAP_LANE_TYPE,
]
GOAL_COLUMNS = [gs.SAMPLE_ID, gs.GOALS, gs.GOAL_LANE, gs.GOAL_COVER_COUNT, gs.GOAL_COVER_LANES, gs.GOAL_LABEL,
                gs.LANE_LABEL]  # fmt: skip


@dataclass
class Stage1Batch:
    """Tensors of B samples (see the module docstring for the layout)."""

    sample_ids: list[str]
    vector_features: torch.Tensor
    vector_polyline: torch.Tensor
    polyline_lengths: torch.Tensor
    polyline_sample: torch.Tensor
    polyline_slot: torch.Tensor
    polyline_offsets: torch.Tensor
    polyline_is_lane: torch.Tensor
    max_polylines: int
    goals: torch.Tensor
    goal_sample: torch.Tensor
    goal_offsets: torch.Tensor
    goal_lane_slot: torch.Tensor
    goal_cover_goal: torch.Tensor
    goal_cover_slot: torch.Tensor
    goal_label: torch.Tensor
    lane_label_slot: torch.Tensor
    future: torch.Tensor
    future_valid: torch.Tensor
    endpoint: torch.Tensor
    has_future: torch.Tensor
    goal_layout: GoalLayout | None = None  # host-made chunk layout of the goals (model.goal_layout), if any

    @property
    def num_samples(self) -> int:
        """B."""
        return len(self.sample_ids)

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Stage1Batch:
        """A copy with every tensor (and the goal layout) on `device`; non_blocking: asynchronous copies (from
        pinned memory, see `pin_memory`)."""
        moved = {
            f.name: (
                getattr(self, f.name).to(device, non_blocking=non_blocking)
                if isinstance(getattr(self, f.name), torch.Tensor | GoalLayout)
                else getattr(self, f.name)
            )
            for f in dataclasses.fields(self)
        }
        return Stage1Batch(**moved)

    def pin_memory(self) -> Stage1Batch:
        """A copy in page-locked host memory (DataLoader(pin_memory=True) calls this in its pinning thread)."""
        pinned = {
            f.name: (
                getattr(self, f.name).pin_memory()
                if isinstance(getattr(self, f.name), torch.Tensor | GoalLayout)
                else getattr(self, f.name)
            )
            for f in dataclasses.fields(self)
        }
        return Stage1Batch(**pinned)


def _column(table: pa.Table, name: str) -> tuple[np.ndarray, np.ndarray]:
    return ragged(table.column(name))


def _values(table: pa.Table, name: str) -> np.ndarray:
    return _column(table, name)[1]


def _owner(offsets: np.ndarray) -> np.ndarray:
    """(n,) row of each element of a ragged column with `offsets` (R + 1,)."""
    return np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))


def _vectors(
    vectors: pa.Table,
    layout: FeatureLayout,
    poly_off: np.ndarray,
    num_agents: np.ndarray,
    agent_off: np.ndarray,
    map_off: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(V, F) features and (V,) flat polyline index, sorted by polyline.

    The blocks constant along a polyline are built once per polyline and gathered to its vectors (a row-wise
    take), the per-vector blocks (geometry) written over the agents' rows and the map's, then the rows are taken
    once into polyline order: the values of features.agent_features / map_features, vector by vector, without
    per-vector one-hots or fancy-indexed writes.
    """
    av_off, av = _column(vectors, vs.AGENT_VECTORS)
    mv_off, mv = _column(vectors, vs.MAP_VECTORS)
    a_count, m_count = np.diff(av_off), np.diff(mv_off)
    a_local = _values(vectors, vs.AGENT_VECTOR_POLYLINE)
    m_local = _values(vectors, vs.MAP_VECTOR_POLYLINE)
    split = len(a_local)
    # each vector's flat polyline (its sample's first + local index) and its row in the per-polyline attributes
    poly = np.concatenate([np.repeat(poly_off[:-1], a_count), np.repeat(poly_off[:-1] + num_agents, m_count)])
    attr = np.concatenate([np.repeat(agent_off[:-1], a_count), np.repeat(map_off[:-1] + agent_off[-1], m_count)])
    for index in (poly, attr):
        index[:split] += a_local
        index[split:] += m_local
    unsorted = np.take(_polyline_attributes(vectors, layout), attr, axis=0)
    write_agent_geometry(layout, unsorted[:split], av)
    write_map_geometry(layout, unsorted[split:], mv)
    order = np.argsort(poly, kind="stable")
    return np.take(unsorted, order, axis=0), poly[order]


def _polyline_attributes(vectors: pa.Table, layout: FeatureLayout) -> np.ndarray:
    """(agent polylines + map polylines, F) float32: the blocks constant along each polyline, every agent
    polyline of the batch first (in the agent columns' order), then every map polyline; per-vector blocks zero."""
    agents = agent_polyline_features(layout, _values(vectors, vs.AGENT_TYPE), _values(vectors, vs.AGENT_IS_TARGET))
    lanes = map_polyline_features(
        layout,
        _values(vectors, vs.MAP_POLYLINE_KIND),
        _values(vectors, vs.MAP_TURN_DIRECTION),
        _values(vectors, vs.MAP_IS_INTERSECTION),
        _values(vectors, vs.MAP_HAS_TRAFFIC_CONTROL),
        _values(vectors, vs.MAP_LANE_TYPE),
    )
    return np.concatenate([agents, lanes])


def _future(vectors: pa.Table, future_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(B, T, 2) future and (B, T) validity, padded with invalid steps up to T."""
    off, points = _column(vectors, vs.TARGET_FUTURE)
    _, valid = _column(vectors, vs.TARGET_FUTURE_VALID)
    lengths = np.diff(off)
    if len(lengths) and lengths.max() > future_steps:
        raise ValueError(
            f"a sample has {lengths.max()} future steps, the model predicts {future_steps}: "
            "the data does not match the model's future length"
        )
    row = _owner(off)
    step = np.arange(len(row)) - off[row]
    future = np.zeros((len(lengths), future_steps, 2), dtype=np.float32)
    mask = np.zeros((len(lengths), future_steps), dtype=bool)
    good = valid.astype(bool) & np.isfinite(points).all(axis=1)
    future[row[good], step[good]] = points[good]
    mask[row[good], step[good]] = True
    return future, mask


def _endpoint(future: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(B, 2) last valid future point (zeros where there is none)."""
    steps = mask.shape[1]
    last = steps - 1 - np.argmax(mask[:, ::-1], axis=1)
    has_any = np.any(mask, axis=1)
    return future[np.arange(len(future)), last] * has_any[:, None]


def _tensor(x: np.ndarray) -> torch.Tensor:
    """A tensor owning writable memory: arrays still viewing Arrow's read-only buffers are copied."""
    x = np.ascontiguousarray(x)
    return torch.from_numpy(x if x.flags.writeable else x.copy())


def _polylines(vectors: pa.Table, layout: FeatureLayout) -> dict[str, np.ndarray]:
    """Vector and polyline arrays of a batch (see the module docstring), plus num_agents (B,)."""
    agent_off, _ = _column(vectors, vs.AGENT_TYPE)
    map_off, kind = _column(vectors, vs.MAP_POLYLINE_KIND)
    num_agents = np.diff(agent_off)
    num_poly = num_agents + np.diff(map_off)
    poly_off = np.concatenate([[0], np.cumsum(num_poly)]).astype(np.int64)
    features, vector_poly = _vectors(vectors, layout, poly_off, num_agents, agent_off, map_off)
    poly_sample = _owner(poly_off)
    is_lane = np.zeros(poly_off[-1], dtype=bool)
    map_row = _owner(map_off)
    is_lane[poly_off[map_row] + num_agents[map_row] + np.arange(len(kind)) - map_off[map_row]] = kind == 0
    return {
        "vector_features": features,
        "vector_polyline": vector_poly,
        "polyline_lengths": np.bincount(vector_poly, minlength=poly_off[-1]).astype(np.int64),
        "polyline_sample": poly_sample.astype(np.int64),
        "polyline_slot": (np.arange(poly_off[-1]) - poly_off[poly_sample]).astype(np.int64),
        "polyline_offsets": poly_off,
        "polyline_is_lane": is_lane,
        "num_agents": num_agents,
    }


def _cover_pairs(goals: pa.Table, goal_off: np.ndarray, num_agents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(C,) flat goal index and (C,) padded-grid lane slot of every (goal, covering lane) pair.

    The slots' agent offsets are repeated per sample from goal_cover_lanes' list offsets (B values), not gathered
    per pair, so each sample's counts must add up to its lanes: ValueError otherwise (and when a sample has not
    one count per goal).
    """
    count_off, counts = _column(goals, gs.GOAL_COVER_COUNT)
    lane_off, lanes = _column(goals, gs.GOAL_COVER_LANES)
    ends = np.zeros(len(counts) + 1, dtype=np.int64)  # ends[g + 1]: pairs up to and including goal g
    np.cumsum(counts, out=ends[1:])
    if not np.array_equal(count_off, goal_off) or not np.array_equal(ends[goal_off], lane_off):
        raise ValueError(
            "goal_cover_count / goal_cover_lanes do not match the goals of some sample: regenerate the goals stage"
        )
    # goal index of each pair = how many goals end at or before it (np.repeat(arange(G), counts), 2x faster);
    # the last goal's end (C) is no pair's, and the cumulative sum is taken in place
    cover_goal = np.bincount(ends[1:-1], minlength=len(lanes))
    np.cumsum(cover_goal, out=cover_goal)
    cover_slot = np.repeat(num_agents, np.diff(lane_off))
    cover_slot += lanes
    return cover_goal[: len(lanes)], cover_slot


def _lane_slots(first: np.ndarray, lane: np.ndarray) -> np.ndarray:
    """Padded-grid slots first + lane (in place in `first`, int64), -1 where lane is -1 (no lane)."""
    first += lane
    first[lane < 0] = -1
    return first


def _goals(goals: pa.Table, num_agents: np.ndarray) -> dict[str, np.ndarray]:
    """Goal arrays and labels of a batch, lanes as padded-grid slots (agents come first in a sample).

    Per-goal agent offsets are repeated per sample (np.repeat of B values), not gathered per goal.
    """
    goal_off, goal_xy = _column(goals, gs.GOALS)
    goal_counts = np.diff(goal_off)
    goal_sample = np.repeat(np.arange(len(goal_counts), dtype=np.int64), goal_counts)
    goal_lane = _values(goals, gs.GOAL_LANE)
    lane_label = goals.column(gs.LANE_LABEL).to_numpy().astype(np.int64)
    cover_goal, cover_slot = _cover_pairs(goals, goal_off, num_agents)
    return {
        "goals": goal_xy.astype(np.float32, copy=False).reshape(-1, 2),
        "goal_sample": goal_sample,
        "goal_offsets": goal_off,
        "goal_lane_slot": _lane_slots(np.repeat(num_agents, goal_counts), goal_lane),
        "goal_cover_goal": cover_goal,
        "goal_cover_slot": cover_slot,
        "goal_label": goals.column(gs.GOAL_LABEL).to_numpy().astype(np.int64),
        "lane_label_slot": np.where(lane_label >= 0, num_agents + lane_label, -1).astype(np.int64),
    }


def collate(
    vectors: pa.Table,
    goals: pa.Table,
    future_steps: int,
    layout: FeatureLayout,
    goal_chunks: tuple[int, int] | None = None,
) -> Stage1Batch:
    """A Stage1Batch from a vectors table and the goals table of the same samples in the same row order.

    vectors needs VECTOR_COLUMNS, goals GOAL_COLUMNS. goal_chunks: (goal_chunk, goal_key_buckets) of the model,
    to compute the goal layout here with numpy (model/goal_layout.py; no host syncs in the model then). Raises
    ValueError when the rows do not line up or a future is longer than `future_steps`.
    """
    sample_ids = vectors.column(vs.SAMPLE_ID).to_pylist()
    if sample_ids != goals.column(gs.SAMPLE_ID).to_pylist():
        raise ValueError("vectors and goals rows are not the same samples in the same order")
    arrays = _polylines(vectors, layout)
    num_agents = arrays.pop("num_agents")
    arrays.update(_goals(goals, num_agents))
    future, valid = _future(vectors, future_steps)
    arrays.update(
        future=future,
        future_valid=valid,
        endpoint=_endpoint(future, valid).astype(np.float32),
        has_future=np.asarray(np.any(valid, axis=1)),
    )
    num_poly = np.diff(arrays["polyline_offsets"])
    chunks = None
    if goal_chunks is not None:
        chunks = goal_layout(np.diff(arrays["goal_offsets"]), num_poly, goal_chunks[0], goal_chunks[1])
    return Stage1Batch(
        sample_ids=sample_ids,
        max_polylines=int(num_poly.max()) if len(num_poly) else 0,
        **{name: _tensor(value) for name, value in arrays.items()},
        goal_layout=chunks,
    )
