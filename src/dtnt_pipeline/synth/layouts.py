"""Road-network generators: each returns a LaneGraph in a local frame (junction or road middle at the origin).

Stated branch probabilities (the weights drivers use at each decision; lane changes come on top, at the end of
any single-successor lane whose successor has a neighbour, LANE_CHANGE_PROB per side, at most one per route):

=====================  ===============================================  =========================
branch                 options                                          layouts
=====================  ===============================================  =========================
four_way_pocket        through 0.7, pocket (then left turn) 0.3         four_way
four_way_stop_line     straight 0.6, right 0.4 (rightmost lane)         four_way
t_main                 straight 0.7, turn into the side road 0.3        t_junction
t_side                 left 0.5, right 0.5                              t_junction
diverge                stay 0.7, exit 0.3                               merge
roundabout_exit        exit 0.35, circulate 0.65                        roundabout
=====================  ===============================================  =========================
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dtnt_pipeline.raw.scenario import TurnDirection
from dtnt_pipeline.synth import geometry
from dtnt_pipeline.synth.lanegraph import LANE_WIDTH_M, GraphBuilder, LaneGraph
from dtnt_pipeline.synth.roads import Road, connector, crosswalk, even_cuts, radial, two_way

W = LANE_WIDTH_M
LANE_CHANGE_PROB = {"straight": 0.2, "curve": 0.15, "merge": 0.12, "t_junction": 0.1, "four_way": 0.1}
BRANCH_PROBS: dict[str, dict[str, float]] = {
    "four_way_pocket": {"through": 0.7, "pocket": 0.3},
    "four_way_stop_line": {"straight": 0.6, "right": 0.4},
    "t_main": {"straight": 0.7, "turn": 0.3},
    "t_side": {"left": 0.5, "right": 0.5},
    "diverge": {"stay": 0.7, "exit": 0.3},
    "roundabout_exit": {"exit": 0.35, "circulate": 0.65},
}
# Probability that a driver stops at the stop / yield line at the end of a lane flagged stop_at_end.
STOP_PROB = {"four_way": 0.35, "t_junction": 0.5, "roundabout": 0.3, "real_av1": 0.35, "real_av2": 0.35}
ARM_M = 170.0  # approach / exit road length of junction layouts


def _turn_kind(angle_in: float, angle_out: float) -> str:
    """'straight', 'left' or 'right': entering along arm `angle_in` (heading angle_in + pi), leaving on `angle_out`."""
    d = (angle_out - angle_in - np.pi + np.pi) % (2 * np.pi) - np.pi
    if abs(d) < np.pi / 4:
        return "straight"
    return "left" if d > 0 else "right"


_TURN = {"straight": TurnDirection.NONE, "left": TurnDirection.LEFT, "right": TurnDirection.RIGHT}


def _connect_turn(b: GraphBuilder, a: int, c: int, kind: str, speed: float, prob: float, label: str) -> None:
    lane = connector(b, a, c, speed if kind == "straight" else min(speed, 8.0), turn=_TURN[kind])
    b.connect(a, lane, prob, label)


def _arms(
    b: GraphBuilder, angles: list[float], lanes: int, speed: float, junction_m: float, median_m: float, cut0: float
) -> list[Road]:
    cuts = [cut0, *(cut0 + c for c in even_cuts(ARM_M - cut0))]
    return [two_way(b, radial(a, junction_m, ARM_M), lanes, lanes, speed, cuts, median_m) for a in angles]


def _pocket(b: GraphBuilder, road: Road, speed: float) -> int:
    """Add a left-turn pocket branching off incoming lane 0 before its last piece; returns the pocket lane."""
    before, last = road.bwd[0][-2], road.bwd[0][-1]
    start = b.lanes[before].points[-1]
    end_line = b.lanes[last].points
    h = geometry.heading(end_line)
    shift = 0.5 * W * np.array([-np.sin(h), np.cos(h)])  # to the left of the incoming lane, into the median
    target = end_line[len(end_line) // 2] + 2 * shift
    taper = geometry.hermite(start, h, target, h)
    tail = geometry.straight(target, h, float(np.hypot(*(end_line[-1] + 2 * shift - target))))
    pocket = b.add(geometry.resample(np.concatenate([taper, tail[1:]]), 1.0), speed, stop=True)
    b.lanes[before].succ.clear()
    b.connect(before, last, BRANCH_PROBS["four_way_pocket"]["through"], "through")
    b.connect(before, pocket, BRANCH_PROBS["four_way_pocket"]["pocket"], "pocket")
    b.name_branch(before, "four_way_pocket")
    return pocket


def four_way(rng: np.random.Generator) -> LaneGraph:
    """4-way signalised intersection: 1-2 through lanes per direction, left-turn pockets, stop lines."""
    b = GraphBuilder("four_way", LANE_CHANGE_PROB["four_way"])
    n = int(rng.integers(1, 3))
    speed = float(rng.uniform(11.0, 15.0))
    angles = [k * np.pi / 2 + float(rng.uniform(-0.12, 0.12)) for k in range(4)]
    junction = 0.5 * W + n * W + 4.0
    roads = _arms(b, angles, n, speed, junction, W, 35.0)
    pockets = [_pocket(b, road, speed) for road in roads]
    for i, road in enumerate(roads):
        for lane in road.bwd:
            b.lanes[lane[-1]].stop = True
        right_lane = road.bwd[n - 1][-1]
        for k, out in enumerate(roads):
            kind = _turn_kind(angles[i], angles[k]) if k != i else "u"
            if kind == "straight":
                for j in range(n):
                    p = BRANCH_PROBS["four_way_stop_line"]["straight"] if j == n - 1 else 1.0
                    _connect_turn(b, road.bwd[j][-1], out.fwd[j][0], kind, speed, p, "straight")
            elif kind == "right":
                p = BRANCH_PROBS["four_way_stop_line"]["right"]
                _connect_turn(b, right_lane, out.fwd[n - 1][0], kind, speed, p, "right")
                b.name_branch(right_lane, "four_way_stop_line")
            elif kind == "left":
                _connect_turn(b, pockets[i], out.fwd[0][0], kind, speed, 1.0, "left")
        mid = radial(angles[i], junction - 2.0, 0.0)[0]
        b.crosswalks.append(crosswalk(mid, angles[i], 2 * junction))
        b.entries.extend(lane for j in range(n) for lane in road.bwd[j][-4:-1])
        b.entries.extend([pockets[i], *(road.bwd[j][-1] for j in range(n))])
    return b.build()


def _t_connect(b: GraphBuilder, roads: list[Road], angles: list[float], n: int, speed: float) -> None:
    """Junction lanes of a T: roads 0 and 1 are the main road's arms (n lanes), road 2 the side road (1 lane)."""
    for i in (0, 1):
        road = roads[i]
        kind = _turn_kind(angles[i], angles[2])  # into the side road
        turn_lane = n - 1 if kind == "right" else 0
        for j in range(n):
            p = BRANCH_PROBS["t_main"]["straight"] if j == turn_lane else 1.0
            _connect_turn(b, road.bwd[j][-1], roads[1 - i].fwd[j][0], "straight", speed, p, "straight")
        lane_in = road.bwd[turn_lane][-1]
        _connect_turn(b, lane_in, roads[2].fwd[0][0], kind, speed, BRANCH_PROBS["t_main"]["turn"], "turn")
        b.name_branch(lane_in, "t_main")
    side_in = roads[2].bwd[0][-1]
    for k in (0, 1):
        kind = _turn_kind(angles[2], angles[k])
        lane_out = roads[k].fwd[n - 1 if kind == "right" else 0][0]
        _connect_turn(b, side_in, lane_out, kind, speed, BRANCH_PROBS["t_side"][kind], kind)
    b.name_branch(side_in, "t_side")


def t_junction(rng: np.random.Generator) -> LaneGraph:
    """T-junction: a main road (1-2 lanes per direction) and a one-lane side road with a stop sign."""
    b = GraphBuilder("t_junction", LANE_CHANGE_PROB["t_junction"])
    n = int(rng.integers(1, 3))
    speed = float(rng.uniform(11.0, 15.0))
    side_angle = np.pi / 2 + float(rng.uniform(-0.25, 0.25))
    angles = [0.0, np.pi, side_angle]
    junction = n * W + 3.0
    main = _arms(b, angles[:2], n, speed, junction, 0.0, 30.0)
    side = two_way(b, radial(side_angle, junction, ARM_M), 1, 1, speed * 0.8)
    roads = [*main, side]
    b.lanes[side.bwd[0][-1]].stop = True
    _t_connect(b, roads, angles, n, speed)
    b.entries.extend(lane for road in roads for lanes in road.bwd for lane in lanes[-3:])
    mid = radial(side_angle, junction - 1.5, 0.0)[0]
    b.crosswalks.append(crosswalk(mid, side_angle, 2 * W + 1.0))
    return b.build()


def straight_road(rng: np.random.Generator) -> LaneGraph:
    """A straight multi-lane two-way road (2-3 lanes one way, 1-3 the other)."""
    b = GraphBuilder("straight", LANE_CHANGE_PROB["straight"])
    ref = geometry.straight(np.array([-240.0, 0.0]), 0.0, 480.0)
    road = two_way(b, ref, int(rng.integers(2, 4)), int(rng.integers(1, 4)), float(rng.uniform(12.0, 17.0)))
    b.entries.extend(lane for lanes in (*road.fwd, *road.bwd) for lane in lanes[4:9])
    return b.build()


def curve(rng: np.random.Generator) -> LaneGraph:
    """A two-way road with a circular bend (radius 40-120 m, 45-110 degrees, either way) between straights."""
    b = GraphBuilder("curve", LANE_CHANGE_PROB["curve"])
    radius = float(rng.uniform(40.0, 120.0))
    sweep = float(rng.uniform(np.pi / 4, 1.9)) * (1.0 if rng.random() < 0.5 else -1.0)
    lead = geometry.straight(np.array([-120.0, 0.0]), 0.0, 120.0)
    center = np.array([0.0, radius * np.sign(sweep)])
    bend = geometry.arc(center, radius, -np.sign(sweep) * np.pi / 2, sweep)
    tail = geometry.straight(bend[-1], geometry.heading(bend, at_end=True), 200.0)
    ref = geometry.resample(np.concatenate([lead, bend[1:], tail[1:]]), 1.0)
    road = two_way(b, ref, int(rng.integers(1, 3)), int(rng.integers(1, 3)), float(rng.uniform(11.0, 16.0)))
    half = len(road.fwd[0]) // 2
    b.entries.extend(lane for lanes in road.fwd for lane in lanes[1 : half + 1])
    b.entries.extend(lane for lanes in road.bwd for lane in lanes[half - 2 : -3])
    return b.build()


def merge(rng: np.random.Generator) -> LaneGraph:
    """A two-lane carriageway with an on-ramp merging into its right lane and, downstream, an off-ramp."""
    b = GraphBuilder("merge", LANE_CHANGE_PROB["merge"])
    speed = float(rng.uniform(17.0, 23.0))
    ref = geometry.straight(np.array([-250.0, 0.0]), 0.0, 500.0)
    merge_s, diverge_s = 250.0 - 40.0, 250.0 + float(rng.uniform(40.0, 90.0))
    cuts = sorted({*even_cuts(500.0), merge_s, diverge_s})
    cuts = [c for c in cuts if all(abs(c - k) > 8 or c == k for k in (merge_s, diverge_s))]
    road = two_way(b, ref, 2, 2, speed, cuts, median_m=4.0)
    right = road.fwd[1]
    starts = [b.lanes[lane].points[0][0] for lane in right]
    join = right[int(np.argmin(np.abs(np.array(starts) - (merge_s - 250.0))))]
    ramp_start = np.array([-200.0, -45.0])
    ramp = b.chain(geometry.split(geometry.hermite(ramp_start, 0.15, b.lanes[join].points[0], 0.0), 30.0), speed * 0.75)
    b.connect(ramp[-1], join)
    leave = right[int(np.argmin(np.abs(np.array(starts) - (diverge_s - 250.0))))]
    before = right[right.index(leave) - 1]
    exit_end = b.lanes[before].points[-1] + np.array([110.0, -40.0])
    off_line = np.concatenate(
        [
            geometry.hermite(b.lanes[before].points[-1], 0.0, exit_end, -0.2)[:-1],
            geometry.straight(exit_end, -0.2, 100.0),
        ]
    )
    off = b.chain(geometry.split(off_line, 30.0), speed * 0.7)[0]
    b.lanes[before].succ.clear()
    b.connect(before, leave, BRANCH_PROBS["diverge"]["stay"], "stay")
    b.connect(before, off, BRANCH_PROBS["diverge"]["exit"], "exit")
    b.name_branch(before, "diverge")
    b.entries.extend([*ramp, *(lane for lanes in road.fwd for lane in lanes if -160 < b.lanes[lane].points[0][0] < 60)])
    return b.build()


def roundabout(rng: np.random.Generator) -> LaneGraph:
    """A one-lane counter-clockwise ring (radius 16-26 m) with 3-4 two-way arms and yield lines at the entries."""
    b = GraphBuilder("roundabout")
    radius = float(rng.uniform(16.0, 26.0))
    arms = int(rng.integers(3, 5))
    angles = [2 * np.pi * k / arms + float(rng.uniform(-0.2, 0.2)) for k in range(arms)]
    speed, ring_speed = float(rng.uniform(10.0, 14.0)), 7.0
    delta = 6.0 / radius
    roads = [two_way(b, radial(a, radius + 12.0, ARM_M - 30.0), 1, 1, speed) for a in angles]
    splits = sorted([(a - delta) % (2 * np.pi) for a in angles] + [(a + delta) % (2 * np.pi) for a in angles])
    ends = [*splits[1:], splits[0] + 2 * np.pi]
    ring = [b.add(geometry.arc(np.zeros(2), radius, s, e - s), ring_speed) for s, e in zip(splits, ends, strict=True)]
    for k, lane in enumerate(ring):
        b.connect(lane, ring[(k + 1) % len(ring)], BRANCH_PROBS["roundabout_exit"]["circulate"], "circulate")
    for road, a in zip(roads, angles, strict=True):
        k_in = int(np.argmin([abs((s - a - delta + np.pi) % (2 * np.pi) - np.pi) for s in splits]))
        k_out = int(np.argmin([abs((e - a + delta + np.pi) % (2 * np.pi) - np.pi) for e in ends]))
        incoming, outgoing = road.bwd[0][-1], road.fwd[0][0]
        b.lanes[incoming].stop = True
        entry = connector(b, incoming, ring[k_in], ring_speed, intersection=True)
        b.connect(incoming, entry)
        exit_lane = connector(b, ring[k_out], outgoing, ring_speed, turn=TurnDirection.RIGHT)
        b.connect(ring[k_out], exit_lane, BRANCH_PROBS["roundabout_exit"]["exit"], "exit")
        b.name_branch(ring[k_out], "roundabout_exit")
        b.entries.extend(road.bwd[0][-3:])
    for lane in ring:
        if len(b.lanes[lane].succ) == 1:
            b.lanes[lane].succ[0] = (b.lanes[lane].succ[0][0], 1.0, "follow")
    b.entries.extend(ring)
    return b.build()


LAYOUTS: dict[str, Callable[[np.random.Generator], LaneGraph]] = {
    "straight": straight_road,
    "curve": curve,
    "t_junction": t_junction,
    "four_way": four_way,
    "merge": merge,
    "roundabout": roundabout,
}
LAYOUT_WEIGHTS = {  # junction-heavy, as real data sets mined for interesting scenes (issue 16)
    "straight": 0.08,
    "curve": 0.08,
    "t_junction": 0.26,
    "four_way": 0.3,
    "merge": 0.08,
    "roundabout": 0.2,
}


def stated_options(layout: str, branch: str) -> dict[str, float]:
    """The stated probability of every option of decision `branch` in layout `layout` ({} when unknown)."""
    if branch in BRANCH_PROBS:
        return dict(BRANCH_PROBS[branch])
    p = LANE_CHANGE_PROB.get(layout, 0.0)
    sides = {"lane_change_left": ["left"], "lane_change_right": ["right"], "lane_change_both": ["left", "right"]}
    if branch not in sides:
        return {}
    return {"keep": 1.0 - p * len(sides[branch]), **{f"change_{side}": p for side in sides[branch]}}


def make_layout(kind: str, rng: np.random.Generator) -> LaneGraph:
    """The LaneGraph of layout `kind` (one of LAYOUTS), local frame."""
    return LAYOUTS[kind](rng)
