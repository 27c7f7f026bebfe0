"""The project's own optimiser (method="default"), chosen with `bench/optimizer.py` (docs/bench/optimizer.md).

Miss rate (mr_weight = 1), in four phases sharing the budget:
1. Discrete search (MR_DISCRETE_SHARE of the budget): weighted maximum coverage with the kept cell
   centres as candidate goals and the sub-goal points as targets. Greedy start, best-improvement swap
   local search with exact incremental gains (fixed-point weights, k * C swaps per pass), then iterated
   local search (kick one or two goals to candidates drawn in proportion to their gain, search again,
   keep when not worse); every local optimum goes to a pool of N_ELITES distinct best selections.
2. Grid refinement of each elite (MR_REFINE_SHARE of what is left; the best elite always): each goal in
   turn moves to the best of its position + a grid of offsets (1/12 m within 0.5 m), exactly evaluated.
3. For the best N_ANNEAL refined elites while the budget lasts (the first always starts): annealed soft
   coverage (`_soft`, tau 1 -> 0.03 m), which moves all goals jointly (chains of goals along a lane), then
   the exact grid refinement again (1/12 m, then 1/48 m). The best exactly-evaluated set wins.
minFDE (mr_weight = 0): continuous k-median: k-median++ seeding, Lloyd iterations with Weiszfeld steps
to a local minimum, iterated relocation of one goal (to a point drawn in proportion to weight x
distance) + Lloyd, keeping improvements (90% of the budget); then a compass search (8 directions, 0.5 m
halving to 1/128 m) on the exact objective.
Mixed weights: the k-median search (60% of the budget; for mr_weight >= 0.75, 40% and then the
miss-rate search on 60% of the rest, keeping the better start under the mixed objective), compass
search, then soft annealing of the mixed objective + compass search while time is left.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from dtnt_pipeline.optimize import _coverage as cov
from dtnt_pipeline.optimize import _median as med
from dtnt_pipeline.optimize import _rng
from dtnt_pipeline.optimize._refine import refine_pass
from dtnt_pipeline.optimize._soft import anneal_stage
from dtnt_pipeline.optimize.budget import RunningBudget
from dtnt_pipeline.optimize.objective import cross_lists, set_cost, transpose_lists

MR_DISCRETE_SHARE = 0.3
N_ELITES = 8
MR_REFINE_SHARE = 0.3
N_ANNEAL = 6
MIXED_MISS_START = 0.75
SOFT_TAUS = (1.0, 0.3, 0.1, 0.03)
SOFT_ITERS = 25
SOFT_STEP_M = 0.2
_FDE_ILS_SHARE = 0.9
_LLOYD_ITERS = 200
_LLOYD_TOL = 1e-7
_NO_LIMIT = 1 << 62


def _grid(step_m: float, half_m: float) -> np.ndarray:
    """(O, 2) offsets on a square grid of spacing step_m within +-half_m, zero excluded."""
    a = np.arange(-half_m, half_m + 1e-9, step_m)
    x, y = np.meshgrid(a, a, indexing="ij")
    off = np.stack([x.ravel(), y.ravel()], axis=1)
    return off[(off**2).sum(axis=1) > 1e-18]


def _compass(step_m: float) -> np.ndarray:
    """(8, 2) offsets: the 8 compass directions at distance step_m."""
    ang = np.arange(8) * (np.pi / 4)
    return step_m * np.stack([np.cos(ang), np.sin(ang)], axis=1)


MR_GRIDS = (_grid(1 / 12, 0.5), _grid(1 / 48, 1 / 12))
COMPASS = tuple(_compass(0.5 / 2**i) for i in range(7))


def _left(budget: RunningBudget) -> int:
    """Evaluations left, or a huge number when unlimited (for the kernels' max_evals)."""
    left = budget.evals_left()
    return _NO_LIMIT if left is None else left


@dataclass(frozen=True)
class CoverageLists:
    """Candidate goals cands (C, 2) metres; CSR lists cand -> points (cp) and point -> cands (pc)."""

    cands: np.ndarray
    cp: tuple[np.ndarray, np.ndarray]
    pc: tuple[np.ndarray, np.ndarray]

    @staticmethod
    def build(cands: np.ndarray, points: np.ndarray, threshold_m: float) -> CoverageLists:
        """Lists of the (cand, point) pairs within threshold_m (inclusive)."""
        cands = np.ascontiguousarray(cands, dtype=np.float64)
        cp = cross_lists(cands, points, threshold_m)
        return CoverageLists(cands, cp, transpose_lists(cp[0], cp[1], points.shape[0]))

    def args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(cp_ptr, cp_idx, pc_ptr, pc_idx) for the kernels."""
        return (*self.cp, *self.pc)


def start_counts(lists: CoverageLists, wq: np.ndarray, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cnt (M,) and gain (C,) of the selection sel (entries -1 are empty), wq (M,) fixed-point weights."""
    cnt = np.zeros(wq.shape[0], dtype=np.int64)
    gain = cov.initial_gain(lists.cp[0], lists.cp[1], wq)
    for j in sel[sel >= 0]:
        cov.add(int(j), *lists.args(), wq, cnt, gain)
    return cnt, gain


def coverage_elites(
    lists: CoverageLists, weights: np.ndarray, *, k: int, budget: RunningBudget, rng: np.random.Generator,
    n_elites: int,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Distinct good selections of k candidates for the hit rate, best first: (E, k) int64, values (E,)
    (fixed-point hit rates, see `_coverage.quantise`).

    Greedy start (the slots the budget cannot pay for: the heaviest candidates left, unevaluated), swap local
    search, then iterated local search, all within the budget; every local optimum is offered to the elite
    pool. Needs k < C. Unused rows have value -1.
    """
    wq = cov.quantise(weights)
    sel = np.full(k, -1, dtype=np.int64)
    cnt, gain = start_counts(lists, wq, sel)
    c = lists.cands.shape[0]
    order = np.argsort(-gain, kind="stable")
    evals, filled = cov.greedy_fill(sel, 0, *lists.args(), wq, cnt, gain, _left(budget))
    budget.spend(evals)
    if filled < k:
        cov.fill_free(sel, filled, order, *lists.args(), wq, cnt, gain)
    extra, touched = np.zeros(c, dtype=np.int64), np.empty(c, dtype=np.int64)
    budget.spend(cov.local_search(sel, *lists.args(), wq, cnt, gain, extra, touched, _left(budget)))
    elite_sel, elite_val = np.zeros((n_elites, k), dtype=np.int64), np.full(n_elites, -1, dtype=np.int64)
    cov.offer(elite_sel, elite_val, sel, cov.covered_weight(cnt, wq))
    state = _rng.new_state(rng)
    per_iter = 1.0  # the first chunk is one iteration, timed
    while not budget.exhausted():
        n = budget.chunk(per_iter, cap=64)
        t0 = time.perf_counter()
        spent = cov.iterated_local_search(
            sel, elite_sel, elite_val, *lists.args(), wq, cnt, gain, state, n, _left(budget)
        )  # fmt: skip
        budget.spend(spent)
        if spent == 0:
            break  # what is left cannot pay for a kick and a local-search pass
        per_iter = max((time.perf_counter() - t0) / n, 1e-9)
    order = np.argsort(-elite_val, kind="stable")
    keep = order[elite_val[order] >= 0]
    return elite_sel[keep], elite_val[keep]


def refine_goals(
    pos: np.ndarray, points: np.ndarray, weights: np.ndarray, offsets: tuple[np.ndarray, ...], *,
    t2: float, mr: float, budget: RunningBudget, reserve: int = 0,
) -> None:  # fmt: skip
    """Exact one-goal-at-a-time pattern search over each offset set (O, 2) in turn, pos (k, 2) in place,
    leaving `reserve` evaluations of the budget unspent."""
    for off in offsets:
        moved = True
        while moved and not budget.exhausted():
            evals, moved = refine_pass(pos, points, weights, t2, mr, off, max(0, _left(budget) - reserve))
            budget.spend(evals)


def median_search(
    points: np.ndarray, weights: np.ndarray, *, k: int, budget: RunningBudget, rng: np.random.Generator
) -> np.ndarray:
    """minFDE optimum: k-median++ seeding (k evaluations; the k heaviest points when the budget has fewer),
    Lloyd-Weiszfeld, iterated relocation, within the budget. Returns (k, 2) metres."""
    state = _rng.new_state(rng)
    pos = np.empty((k, 2))
    if budget.take(k):
        med.seed_plus_plus(pos, points, weights, state)
    else:
        pos[:] = points[np.argsort(-weights, kind="stable")[:k]]
    _, evals = med.median_ils(pos, points, weights, state, 0, _LLOYD_ITERS, _LLOYD_TOL, _left(budget))
    budget.spend(evals)
    per_iter = 1.0  # the first chunk is one iteration, timed
    while not budget.exhausted():
        n = budget.chunk(per_iter, cap=32)
        t0 = time.perf_counter()
        _, evals = med.median_ils(pos, points, weights, state, n, _LLOYD_ITERS, _LLOYD_TOL, _left(budget))
        per_iter = max((time.perf_counter() - t0) / n, 1e-9)
        budget.spend(evals)
    return pos


def _refined_elites(
    lists: CoverageLists, points: np.ndarray, weights: np.ndarray, elites: np.ndarray, *, t2: float,
    budget: RunningBudget,
) -> list[tuple[float, np.ndarray]]:  # fmt: skip
    """Each elite (best first, while the budget lasts, the first always, refined or not) refined on the first
    grid: a list of (exact cost, inf where the budget left none to evaluate it, goals (k, 2)) sorted by cost."""
    out = []
    for e in range(elites.shape[0]):
        if e > 0 and budget.exhausted():
            break
        pos = lists.cands[elites[e]].copy()
        refine_goals(pos, points, weights, MR_GRIDS[:1], t2=t2, mr=1.0, budget=budget, reserve=1)
        out.append((_exact_cost(pos, points, weights, t2, 1.0, budget), pos))
    out.sort(key=lambda item: item[0])
    return out


def _exact_cost(pos: np.ndarray, points: np.ndarray, weights: np.ndarray, t2: float, mr: float,
                budget: RunningBudget) -> float:  # fmt: skip
    """The exact cost of pos (k, 2), one evaluation; inf (not evaluated) when the budget has none left."""
    return set_cost(pos, points, weights, t2, mr) if budget.take(1) else math.inf


def _anneal_refine(
    pos: np.ndarray, points: np.ndarray, weights: np.ndarray, *, t2: float, mr: float, budget: RunningBudget,
    offsets: tuple[np.ndarray, ...],
) -> tuple[float, np.ndarray]:  # fmt: skip
    """Soft-coverage annealing of a copy of pos (k, 2), then exact pattern search: (cost, goals)."""
    trial = pos.copy()
    r = float(np.sqrt(t2))
    for tau in SOFT_TAUS:
        if budget.exhausted():
            break
        budget.spend(anneal_stage(
            trial, points, weights, r=r, tau=tau, mr=mr, max_iters=SOFT_ITERS, step_m=SOFT_STEP_M,
            max_evals=max(0, _left(budget) - 1),
        ))  # fmt: skip
    refine_goals(trial, points, weights, offsets, t2=t2, mr=mr, budget=budget, reserve=1)
    return _exact_cost(trial, points, weights, t2, mr, budget), trial


def _miss_goals(
    points: np.ndarray, weights: np.ndarray, *, k: int, t2: float, budget: RunningBudget, rng: np.random.Generator,
    cells: np.ndarray | None = None, n_anneal: int = N_ANNEAL,
) -> np.ndarray:  # fmt: skip
    """Miss-rate goals (k, 2) metres: coverage elites, grid refinement, soft annealing of the best."""
    cands = points if cells is None or cells.shape[0] <= k else cells
    lists = CoverageLists.build(cands, points, float(np.sqrt(t2)))
    # at least a greedy start and one swap pass when the budget has them (small evaluation budgets)
    discrete = budget.share(MR_DISCRETE_SHARE, at_least=2 * k * lists.cands.shape[0])
    elites, _ = coverage_elites(lists, weights, k=k, budget=discrete, rng=rng, n_elites=N_ELITES)
    budget.spend(discrete.used)
    polish = budget.share(MR_REFINE_SHARE)
    refined = _refined_elites(lists, points, weights, elites, t2=t2, budget=polish)
    budget.spend(polish.used)
    best_cost, best = refined[0]
    for n, (_, pos) in enumerate(refined[:n_anneal]):
        if n > 0 and budget.exhausted():
            break
        cost, goals = _anneal_refine(pos, points, weights, t2=t2, mr=1.0, budget=budget, offsets=MR_GRIDS)
        if cost < best_cost:
            best_cost, best = cost, goals
    return best


def _fde_goals(
    points: np.ndarray, weights: np.ndarray, *, k: int, t2: float, mr: float, budget: RunningBudget,
    rng: np.random.Generator,
) -> np.ndarray:  # fmt: skip
    """minFDE goals (k, 2) metres: k-median search, then compass polish."""
    ils = budget.share(_FDE_ILS_SHARE)
    pos = median_search(points, weights, k=k, budget=ils, rng=rng)
    budget.spend(ils.used)
    refine_goals(pos, points, weights, COMPASS, t2=t2, mr=mr, budget=budget)
    return pos


def _mixed_goals(
    points: np.ndarray, weights: np.ndarray, *, k: int, t2: float, mr: float, budget: RunningBudget,
    rng: np.random.Generator, cells: np.ndarray | None,
) -> np.ndarray:  # fmt: skip
    """Mixed-objective goals (k, 2) metres: k-median search (and, for mr >= MIXED_MISS_START, the
    miss-rate search too, keeping the better start), compass search, then annealing + compass search."""
    with_miss = mr >= MIXED_MISS_START
    fde_part = budget.share(0.4 if with_miss else 0.6)
    pos = median_search(points, weights, k=k, budget=fde_part, rng=rng)
    budget.spend(fde_part.used)
    if with_miss:
        miss_part = budget.share(0.6)
        a = _miss_goals(points, weights, k=k, t2=t2, budget=miss_part, rng=rng, cells=cells)
        budget.spend(miss_part.used)
        if budget.take(2) and set_cost(a, points, weights, t2, mr) < set_cost(pos, points, weights, t2, mr):
            pos = a
    refine_goals(pos, points, weights, COMPASS, t2=t2, mr=mr, budget=budget, reserve=1)
    best_cost, best = _exact_cost(pos, points, weights, t2, mr, budget), pos
    if not budget.exhausted():
        cost, goals = _anneal_refine(pos, points, weights, t2=t2, mr=mr, budget=budget, offsets=COMPASS)
        if cost < best_cost:
            best_cost, best = cost, goals
    return best


def default_goals(
    points: np.ndarray, weights: np.ndarray, *, k: int, t2: float, mr: float, budget: RunningBudget,
    rng: np.random.Generator, cells: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """The default method: goals (k, 2) metres for points (M, 2) metres, weights (M,), k < M.

    t2: the miss threshold squared (m^2); mr: mr_weight in [0, 1]; cells: (C, 2) metres, the kept cell
    centres (candidate goals of the discrete miss-rate search; the points themselves when None).
    """
    if mr >= 1.0:
        return _miss_goals(points, weights, k=k, t2=t2, budget=budget, rng=rng, cells=cells)
    if mr <= 0.0:
        return _fde_goals(points, weights, k=k, t2=t2, mr=mr, budget=budget, rng=rng)
    return _mixed_goals(points, weights, k=k, t2=t2, mr=mr, budget=budget, rng=rng, cells=cells)
