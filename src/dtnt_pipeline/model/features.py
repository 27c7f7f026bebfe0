"""Typed VectorNet input features: one named block per attribute, offsets derived from the blocks.

Agent and map vectors share one layout (VectorNet runs one subgraph over every polyline), each filling its
own blocks and leaving the other's at zero. The layout does not depend on the model's hidden width.

Blocks (width):
    start (2), end (2): vector start/end point, normalised frame, divided by ``coord_scale_m``
    delta (2): end - start in metres (unscaled: a step of an agent's track or a lane piece is metres long)
    time (2): agent t0, t1 in seconds relative to the last observed step (map: 0)
    agent_type (len(AgentType)): one-hot, map: 0
    is_target (1): agent vector of the prediction target
    index (1): map vector index in its polyline divided by ``index_scale`` (agents: 0)
    kind (len(PolylineKind)): one-hot, agents: 0
    turn (len(TurnDirection)): one-hot, agents: 0
    intersection (1), traffic_control (1): map flags
    lane_type (lane_type_classes): one-hot of the dataset code clipped to [0, lane_type_classes - 1]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtnt_pipeline.raw.scenario import AgentType, PolylineKind, TurnDirection


@dataclass(frozen=True)
class FeatureLayout:
    """Named feature blocks of a vector, their widths and the scales applied to continuous inputs."""

    coord_scale_m: float = 10.0
    index_scale: float = 10.0
    lane_type_classes: int = 8

    @property
    def blocks(self) -> tuple[tuple[str, int], ...]:
        """(name, width) of every block, in column order."""
        return (
            ("start", 2),
            ("end", 2),
            ("delta", 2),
            ("time", 2),
            ("agent_type", len(AgentType)),
            ("is_target", 1),
            ("index", 1),
            ("kind", len(PolylineKind)),
            ("turn", len(TurnDirection)),
            ("intersection", 1),
            ("traffic_control", 1),
            ("lane_type", self.lane_type_classes),
        )

    @property
    def width(self) -> int:
        """Total feature width F."""
        return sum(w for _, w in self.blocks)

    def columns(self, name: str) -> slice:
        """The column slice of block `name`."""
        start = 0
        for block, width in self.blocks:
            if block == name:
                return slice(start, start + width)
            start += width
        raise KeyError(f"no feature block {name!r}")


def _one_hot(out: np.ndarray, cols: slice, codes: np.ndarray) -> None:
    """Set out[i, cols.start + code_i] = 1 for (n, F) `out`, codes clipped to the block."""
    width = cols.stop - cols.start
    clipped = np.clip(codes.astype(np.int64), 0, width - 1)
    # flat (row-major) indices: faster than the 2-D fancy index out[arange(n), cols.start + clipped]
    np.put(out, np.arange(len(codes)) * out.shape[1] + (cols.start + clipped), 1.0)


def agent_features(
    layout: FeatureLayout, vectors: np.ndarray, agent_type: np.ndarray, is_target: np.ndarray
) -> np.ndarray:
    """Features of agent vectors.

    vectors: (V, 6) [x0, y0, x1, y1, t0, t1] metres / seconds; agent_type: (V,) AgentType code of each
    vector's polyline; is_target: (V,) bool. Returns (V, layout.width) float32.
    """
    out = np.zeros((len(vectors), layout.width), dtype=np.float32)
    out[:, layout.columns("start")] = vectors[:, 0:2] / layout.coord_scale_m
    out[:, layout.columns("end")] = vectors[:, 2:4] / layout.coord_scale_m
    out[:, layout.columns("delta")] = vectors[:, 2:4] - vectors[:, 0:2]
    out[:, layout.columns("time")] = vectors[:, 4:6]
    _one_hot(out, layout.columns("agent_type"), agent_type)
    out[:, layout.columns("is_target")] = is_target[:, None]
    return out


def map_features(
    layout: FeatureLayout,
    vectors: np.ndarray,
    kind: np.ndarray,
    turn: np.ndarray,
    intersection: np.ndarray,
    traffic_control: np.ndarray,
    lane_type: np.ndarray,
) -> np.ndarray:
    """Features of map vectors.

    vectors: (V, 5) [x0, y0, x1, y1, index_in_polyline] metres; kind, turn, lane_type: (V,) integer codes of
    each vector's polyline; intersection, traffic_control: (V,) bool. Returns (V, layout.width) float32.
    """
    out = np.zeros((len(vectors), layout.width), dtype=np.float32)
    out[:, layout.columns("start")] = vectors[:, 0:2] / layout.coord_scale_m
    out[:, layout.columns("end")] = vectors[:, 2:4] / layout.coord_scale_m
    out[:, layout.columns("delta")] = vectors[:, 2:4] - vectors[:, 0:2]
    out[:, layout.columns("index")] = vectors[:, 4:5] / layout.index_scale
    _one_hot(out, layout.columns("kind"), kind)
    _one_hot(out, layout.columns("turn"), turn)
    out[:, layout.columns("intersection")] = intersection[:, None]
    out[:, layout.columns("traffic_control")] = traffic_control[:, None]
    _one_hot(out, layout.columns("lane_type"), lane_type)
    return out


def agent_polyline_features(layout: FeatureLayout, agent_type: np.ndarray, is_target: np.ndarray) -> np.ndarray:
    """(P, layout.width) float32: the blocks of agent polylines that are constant along one (agent_type, is_target);
    the per-vector blocks are zero (`write_agent_geometry` fills them). Rows as in `agent_features`."""
    out = np.zeros((len(agent_type), layout.width), dtype=np.float32)
    _one_hot(out, layout.columns("agent_type"), agent_type)
    out[:, layout.columns("is_target")] = is_target[:, None]
    return out


def map_polyline_features(
    layout: FeatureLayout,
    kind: np.ndarray,
    turn: np.ndarray,
    intersection: np.ndarray,
    traffic_control: np.ndarray,
    lane_type: np.ndarray,
) -> np.ndarray:
    """(P, layout.width) float32: the blocks of map polylines that are constant along one (kind, turn, flags,
    lane type); the per-vector blocks are zero (`write_map_geometry` fills them). Rows as in `map_features`."""
    out = np.zeros((len(kind), layout.width), dtype=np.float32)
    _one_hot(out, layout.columns("kind"), kind)
    _one_hot(out, layout.columns("turn"), turn)
    out[:, layout.columns("intersection")] = intersection[:, None]
    out[:, layout.columns("traffic_control")] = traffic_control[:, None]
    _one_hot(out, layout.columns("lane_type"), lane_type)
    return out


def write_agent_geometry(layout: FeatureLayout, out: np.ndarray, vectors: np.ndarray) -> None:
    """The per-vector blocks (start, end, delta, time) of agent `vectors` (V, 6) into `out` (V, layout.width),
    the values of `agent_features`; one column at a time (a 2-wide block costs numpy a loop per row)."""
    start, end, delta, time = (layout.columns(name).start for name in ("start", "end", "delta", "time"))
    for j in range(2):
        np.divide(vectors[:, j], layout.coord_scale_m, out=out[:, start + j])
        np.divide(vectors[:, 2 + j], layout.coord_scale_m, out=out[:, end + j])
        np.subtract(vectors[:, 2 + j], vectors[:, j], out=out[:, delta + j])
        out[:, time + j] = vectors[:, 4 + j]


def write_map_geometry(layout: FeatureLayout, out: np.ndarray, vectors: np.ndarray) -> None:
    """The per-vector blocks (start, end, delta, index) of map `vectors` (V, 5) into `out` (V, layout.width),
    the values of `map_features`; one column at a time."""
    start, end, delta = (layout.columns(name).start for name in ("start", "end", "delta"))
    for j in range(2):
        np.divide(vectors[:, j], layout.coord_scale_m, out=out[:, start + j])
        np.divide(vectors[:, 2 + j], layout.coord_scale_m, out=out[:, end + j])
        np.subtract(vectors[:, 2 + j], vectors[:, j], out=out[:, delta + j])
    np.divide(vectors[:, 4], layout.index_scale, out=out[:, layout.columns("index").start])
