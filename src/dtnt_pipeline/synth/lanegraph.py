"""The lane graph every layout generator returns, and a small builder for it.

A lane is a directed centerline (driving direction = point order). Its *moves* are what a driver can do at
its end, each with a stated probability: follow one of its successors, or (on multi-lane roads) follow the
successor while changing into that successor's left/right neighbour (a lane change spread over the
successor's length). Probabilities of a lane's moves sum to 1.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import NamedTuple

import numpy as np

from dtnt_pipeline.raw.scenario import TurnDirection
from dtnt_pipeline.synth import geometry

LANE_WIDTH_M = 3.6


class Move(NamedTuple):
    """One option at the end of a lane: enter `to_lane`; `via_lane` != `to_lane` for a lane change
    (the path blends from `via_lane`, the successor, into `to_lane`, its neighbour); `label` names the choice."""

    to_lane: int
    via_lane: int
    prob: float
    label: str


@dataclass(frozen=True, eq=False)
class LaneGraph:
    """A road network: L lanes, centerlines in CSR layout.

    offsets: (L + 1,) int64; points_m: (offsets[-1], 2) float64 centerline points about 1 m apart;
    width_m, speed_limit_mps: (L,) float64; turn_direction: (L,) int8 TurnDirection; is_intersection,
    stop_at_end: (L,) bool (stop_at_end: a stop line / yield line at the lane's end, written as
    has_traffic_control); left_neighbor, right_neighbor: (L,) int32 (-1 none, same direction only);
    successors: per lane the successor lanes; moves: per lane its options; branch: per lane the name of the
    decision at its end ("" where there is one option); entry_lanes: lanes a target may start on;
    crosswalks: (C, 4, 2) float64 quadrilaterals; kind: the layout name. Compared and hashed by identity.
    """

    kind: str
    offsets: np.ndarray
    points_m: np.ndarray
    width_m: np.ndarray
    speed_limit_mps: np.ndarray
    turn_direction: np.ndarray
    is_intersection: np.ndarray
    stop_at_end: np.ndarray
    left_neighbor: np.ndarray
    right_neighbor: np.ndarray
    successors: tuple[tuple[int, ...], ...]
    moves: tuple[tuple[Move, ...], ...]
    branch: tuple[str, ...]
    entry_lanes: tuple[int, ...]
    crosswalks: np.ndarray

    @property
    def num_lanes(self) -> int:
        """Number of lanes L."""
        return int(self.width_m.shape[0])

    def centerline(self, lane: int) -> np.ndarray:
        """(n, 2) centerline of `lane`."""
        return self.points_m[self.offsets[lane] : self.offsets[lane + 1]]

    @cached_property
    def lengths_m(self) -> np.ndarray:
        """(L,) arc length of every lane (m)."""
        seg = np.hypot(*np.diff(self.points_m, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        return cum[self.offsets[1:] - 1] - cum[self.offsets[:-1]]

    def lane_length_m(self, lane: int) -> float:
        """Arc length of `lane` (m)."""
        return float(self.lengths_m[lane])

    def predecessors(self) -> tuple[tuple[int, ...], ...]:
        """Per lane the lanes whose successor it is."""
        preds: list[list[int]] = [[] for _ in range(self.num_lanes)]
        for lane, succ in enumerate(self.successors):
            for s in succ:
                preds[s].append(lane)
        return tuple(tuple(p) for p in preds)

    def boundaries(self, lane: int) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) boundary polylines of `lane`, each (n, 2), half a lane width off the centerline."""
        c = self.centerline(lane)
        half = 0.5 * float(self.width_m[lane])
        return geometry.offset(c, half), geometry.offset(c, -half)

    def transformed(self, angle_rad: float, shift_m: np.ndarray) -> LaneGraph:
        """The same graph rotated by `angle_rad` about the origin, then shifted by `shift_m` (2,)."""
        pts = geometry.rotate(self.points_m, angle_rad) + np.asarray(shift_m, float)
        cw = geometry.rotate(self.crosswalks, angle_rad) + np.asarray(shift_m, float)
        return replace(self, points_m=pts, crosswalks=cw.reshape(self.crosswalks.shape))


@dataclass
class _Lane:
    points: np.ndarray
    speed: float
    turn: int = TurnDirection.NONE
    intersection: bool = False
    stop: bool = False
    width: float = LANE_WIDTH_M
    succ: list[tuple[int, float, str]] = field(default_factory=list)
    left: int = -1
    right: int = -1
    branch: str = ""


class GraphBuilder:
    """Accumulates lanes and edges, then freezes them into a LaneGraph."""

    def __init__(self, kind: str, lane_change_prob: float = 0.0) -> None:
        self.kind = kind
        self.lane_change_prob = lane_change_prob
        self.lanes: list[_Lane] = []
        self.entries: list[int] = []
        self.crosswalks: list[np.ndarray] = []

    def add(self, points: np.ndarray, speed_mps: float, **attrs: object) -> int:
        """Add a lane with (n, 2) centerline `points`; attrs: turn, intersection, stop, width. Returns its index."""
        self.lanes.append(_Lane(np.asarray(points, float), speed_mps, **attrs))  # type: ignore[arg-type]
        return len(self.lanes) - 1

    def chain(self, pieces: list[np.ndarray], speed_mps: float, **attrs: object) -> list[int]:
        """Add consecutive lanes (one per piece) connected end to start; returns their indices."""
        ids = [self.add(p, speed_mps, **attrs) for p in pieces]
        for a, b in itertools.pairwise(ids):
            self.connect(a, b)
        return ids

    def connect(self, a: int, b: int, prob: float = 1.0, label: str = "follow") -> None:
        """Make `b` a successor of `a` with stated weight `prob` (normalised over a's successors)."""
        self.lanes[a].succ.append((b, prob, label))

    def neighbours(self, left: int, right: int) -> None:
        """Declare `left` the left neighbour of `right` (same direction, side by side)."""
        self.lanes[left].right = right
        self.lanes[right].left = left

    def name_branch(self, lane: int, name: str) -> None:
        """Name the decision at the end of `lane` (used for branch statistics)."""
        self.lanes[lane].branch = name

    def _moves(self, lane: _Lane) -> tuple[tuple[Move, ...], str]:
        total = sum(p for _, p, _ in lane.succ)
        moves = [Move(b, b, p / total, label) for b, p, label in lane.succ]
        branch = lane.branch
        if len(moves) == 1 and not lane.intersection and self.lane_change_prob > 0:
            succ = self.lanes[moves[0].to_lane]
            if not succ.intersection:
                via = moves[0].to_lane
                changes = [(n, lbl) for n, lbl in ((succ.left, "change_left"), (succ.right, "change_right")) if n >= 0]
                if changes:
                    p = self.lane_change_prob
                    moves = [Move(via, via, 1.0 - p * len(changes), "keep")]
                    moves += [Move(n, via, p, lbl) for n, lbl in changes]
                    side = "both" if len(changes) == 2 else changes[0][1].removeprefix("change_")
                    branch = branch or f"lane_change_{side}"
        if len(moves) > 1 and not branch:
            branch = "split"
        return tuple(moves), branch if len(moves) > 1 else ""

    def build(self) -> LaneGraph:
        """Freeze into a LaneGraph."""
        lengths = [len(lane.points) for lane in self.lanes]
        offsets = np.zeros(len(lengths) + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        moves_branch = [self._moves(lane) for lane in self.lanes]
        cw = np.asarray(self.crosswalks, float).reshape(-1, 4, 2)
        return LaneGraph(
            kind=self.kind,
            offsets=offsets,
            points_m=np.concatenate([lane.points for lane in self.lanes]),
            width_m=np.array([lane.width for lane in self.lanes]),
            speed_limit_mps=np.array([lane.speed for lane in self.lanes]),
            turn_direction=np.array([lane.turn for lane in self.lanes], dtype=np.int8),
            is_intersection=np.array([lane.intersection for lane in self.lanes]),
            stop_at_end=np.array([lane.stop for lane in self.lanes]),
            left_neighbor=np.array([lane.left for lane in self.lanes], dtype=np.int32),
            right_neighbor=np.array([lane.right for lane in self.lanes], dtype=np.int32),
            successors=tuple(tuple(b for b, _, _ in lane.succ) for lane in self.lanes),
            moves=tuple(m for m, _ in moves_branch),
            branch=tuple(b for _, b in moves_branch),
            entry_lanes=tuple(self.entries),
            crosswalks=cw,
        )
