"""Weighted maximum coverage on the heatmap points (the miss-rate objective), numba kernels.

C candidate goal positions, M weighted points. `cp` = (ptr (C + 1,), idx) lists the points within the
miss threshold of each candidate, `pc` = the candidates within the threshold of each point (its
transpose; both the same arrays when the candidates are the points). State of a selection `sel` (k,)
int64: `cnt` (M,) int64 = how many selected candidates cover each point, `gain` (C,) float64 = weight of
the uncovered points each candidate would cover. Weights are fixed-point integers (`quantise`), so every
incremental update is exact: no drift, and strict improvement guarantees termination.
"""

from __future__ import annotations

import numba
import numpy as np

from dtnt_pipeline.optimize import _rng
from dtnt_pipeline.optimize._arrays import copy_1d

QUANTUM = 2.0**-40
MAX_PASSES = 100_000


def quantise(weights: np.ndarray) -> np.ndarray:
    """(M,) int64 fixed-point weights: round(w / 2^-40) (weights sum to 1, so no overflow)."""
    return np.round(np.asarray(weights, dtype=np.float64) / QUANTUM).astype(np.int64)


@numba.njit(cache=True, nogil=True)
def initial_gain(ptr: np.ndarray, idx: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(C,) weight covered by each candidate alone (ptr, idx: candidate -> points)."""
    gain = np.zeros(ptr.shape[0] - 1, dtype=np.int64)
    for j in range(gain.shape[0]):
        for q in range(ptr[j], ptr[j + 1]):
            gain[j] += w[idx[q]]
    return gain


@numba.njit(cache=True, nogil=True)
def add(
    j: int,
    cp_ptr: np.ndarray,
    cp_idx: np.ndarray,
    pc_ptr: np.ndarray,
    pc_idx: np.ndarray,
    w: np.ndarray,
    cnt: np.ndarray,
    gain: np.ndarray,
) -> None:
    """Select candidate j: update cnt and gain."""
    for q in range(cp_ptr[j], cp_ptr[j + 1]):
        i = cp_idx[q]
        cnt[i] += 1
        if cnt[i] == 1:
            for q2 in range(pc_ptr[i], pc_ptr[i + 1]):
                gain[pc_idx[q2]] -= w[i]


@numba.njit(cache=True, nogil=True)
def remove(
    j: int,
    cp_ptr: np.ndarray,
    cp_idx: np.ndarray,
    pc_ptr: np.ndarray,
    pc_idx: np.ndarray,
    w: np.ndarray,
    cnt: np.ndarray,
    gain: np.ndarray,
) -> None:
    """Deselect candidate j: update cnt and gain."""
    for q in range(cp_ptr[j], cp_ptr[j + 1]):
        i = cp_idx[q]
        cnt[i] -= 1
        if cnt[i] == 0:
            for q2 in range(pc_ptr[i], pc_ptr[i + 1]):
                gain[pc_idx[q2]] += w[i]


@numba.njit(cache=True, nogil=True)
def _argmax_free(gain: np.ndarray, cnt: np.ndarray, sel: np.ndarray, nsel: int) -> int:
    """The candidate with the largest gain; when nothing is left to cover, the first unselected point."""
    j = int(np.argmax(gain))
    if gain[j] > 0:
        return j
    for c in range(gain.shape[0]):
        taken = False
        for s in range(nsel):
            taken = taken or sel[s] == c
        if not taken:
            return c
    return j


@numba.njit(cache=True, nogil=True)
def greedy_fill(
    sel: np.ndarray,
    nsel: int,
    cp_ptr: np.ndarray,
    cp_idx: np.ndarray,
    pc_ptr: np.ndarray,
    pc_idx: np.ndarray,
    w: np.ndarray,
    cnt: np.ndarray,
    gain: np.ndarray,
    max_evals: int,
) -> tuple[int, int]:
    """Fill slots nsel..k-1 of `sel` greedily (largest gain first), C evaluations per slot, while they stay
    within max_evals. Returns (evaluations, slots filled: the slots after them are left as they were)."""
    filled = nsel
    for s in range(nsel, sel.shape[0]):
        if (s - nsel + 1) * gain.shape[0] > max_evals:
            break
        j = _argmax_free(gain, cnt, sel, s)
        sel[s] = j
        add(j, cp_ptr, cp_idx, pc_ptr, pc_idx, w, cnt, gain)
        filled = s + 1
    return (filled - nsel) * gain.shape[0], filled


def fill_free(
    sel: np.ndarray,
    nsel: int,
    order: np.ndarray,
    cp_ptr: np.ndarray,
    cp_idx: np.ndarray,
    pc_ptr: np.ndarray,
    pc_idx: np.ndarray,
    w: np.ndarray,
    cnt: np.ndarray,
    gain: np.ndarray,
) -> None:
    """Fill slots nsel..k-1 without evaluating: the candidates of `order` (heaviest alone first) not taken."""
    taken = set(int(j) for j in sel[:nsel])
    rest = (int(j) for j in order if int(j) not in taken)
    for s in range(nsel, sel.shape[0]):
        sel[s] = next(rest)
        add(int(sel[s]), cp_ptr, cp_idx, pc_ptr, pc_idx, w, cnt, gain)


@numba.njit(cache=True, nogil=True)
def _slot_swap(
    js: int,
    cp_ptr: np.ndarray,
    cp_idx: np.ndarray,
    pc_ptr: np.ndarray,
    pc_idx: np.ndarray,
    w: np.ndarray,
    cnt: np.ndarray,
    gain: np.ndarray,
    extra: np.ndarray,
    touched: np.ndarray,
) -> tuple[int, int, int]:
    """Best replacement for selected candidate js: (value of the best touched candidate, it, loss)."""
    loss = 0
    nt = 0
    for q in range(cp_ptr[js], cp_ptr[js + 1]):
        i = cp_idx[q]
        if cnt[i] == 1:
            loss += w[i]
            for q2 in range(pc_ptr[i], pc_ptr[i + 1]):
                j = pc_idx[q2]
                if extra[j] == 0:
                    touched[nt] = j
                    nt += 1
                extra[j] += w[i]
    best_v = -1
    best_j = -1
    for t in range(nt):
        j = touched[t]
        v = gain[j] + extra[j]
        if v > best_v:
            best_v = v
            best_j = j
        extra[j] = 0
    return best_v, best_j, loss


@numba.njit(cache=True, nogil=True)
def best_swap(
    sel: np.ndarray,
    cp_ptr: np.ndarray,
    cp_idx: np.ndarray,
    pc_ptr: np.ndarray,
    pc_idx: np.ndarray,
    w: np.ndarray,
    cnt: np.ndarray,
    gain: np.ndarray,
    extra: np.ndarray,
    touched: np.ndarray,
) -> tuple[int, int, int]:
    """The best single swap (slot, new candidate, covered-weight gain); slot -1 when none improves."""
    g_j = int(np.argmax(gain))
    best = (0, -1, -1)
    for s in range(sel.shape[0]):
        v, j, loss = _slot_swap(sel[s], cp_ptr, cp_idx, pc_ptr, pc_idx, w, cnt, gain, extra, touched)
        if gain[g_j] > v:
            v, j = gain[g_j], g_j
        if v - loss > best[0]:
            best = (v - loss, s, j)
    return best[1], best[2], best[0]


@numba.njit(cache=True, nogil=True)
def local_search(
    sel: np.ndarray,
    cp_ptr: np.ndarray,
    cp_idx: np.ndarray,
    pc_ptr: np.ndarray,
    pc_idx: np.ndarray,
    w: np.ndarray,
    cnt: np.ndarray,
    gain: np.ndarray,
    extra: np.ndarray,
    touched: np.ndarray,
    max_evals: int,
) -> int:
    """Best-improvement swaps until none improves or the next pass would go past max_evals. Returns
    evaluations (k * C per pass)."""
    evals = 0
    for _ in range(MAX_PASSES):
        if evals + sel.shape[0] * gain.shape[0] > max_evals:
            return evals
        evals += sel.shape[0] * gain.shape[0]
        s, j, _ = best_swap(sel, cp_ptr, cp_idx, pc_ptr, pc_idx, w, cnt, gain, extra, touched)
        if s < 0:
            return evals
        remove(sel[s], cp_ptr, cp_idx, pc_ptr, pc_idx, w, cnt, gain)
        add(j, cp_ptr, cp_idx, pc_ptr, pc_idx, w, cnt, gain)
        sel[s] = j
    return evals


@numba.njit(cache=True, nogil=True)
def covered_weight(cnt: np.ndarray, w: np.ndarray) -> int:
    """Weight of the covered points (fixed point: the expected hit rate / QUANTUM)."""
    total = 0
    for i in range(cnt.shape[0]):
        if cnt[i] > 0:
            total += w[i]
    return total


@numba.njit(cache=True, nogil=True)
def _roulette(gain: np.ndarray, state: np.ndarray) -> int:
    """A candidate drawn with probability proportional to its (positive) gain; uniform when all are 0."""
    total = 0
    for j in range(gain.shape[0]):
        total += max(gain[j], 0)
    if total <= 0:
        return _rng.randint(state, gain.shape[0])
    u = _rng.uniform(state) * total
    for j in range(gain.shape[0]):
        u -= max(gain[j], 0)
        if u < 0.0:
            return j
    return gain.shape[0] - 1


@numba.njit(cache=True, nogil=True)
def _kick(
    sel: np.ndarray,
    cp_ptr: np.ndarray,
    cp_idx: np.ndarray,
    pc_ptr: np.ndarray,
    pc_idx: np.ndarray,
    w: np.ndarray,
    cnt: np.ndarray,
    gain: np.ndarray,
    state: np.ndarray,
) -> None:
    """Replace one or two random selected candidates by candidates drawn in proportion to their gain."""
    k = sel.shape[0]
    n_out = 1 if (k == 1 or _rng.uniform(state) < 0.5) else 2
    for _ in range(n_out):
        s = _rng.randint(state, k)
        remove(sel[s], cp_ptr, cp_idx, pc_ptr, pc_idx, w, cnt, gain)
        sel[s] = -1
    for s in range(k):
        if sel[s] < 0:
            j = _roulette(gain, state)
            sel[s] = j
            add(j, cp_ptr, cp_idx, pc_ptr, pc_idx, w, cnt, gain)


@numba.njit(cache=True, nogil=True)
def offer(elite_sel: np.ndarray, elite_val: np.ndarray, sel: np.ndarray, val: int) -> None:
    """Keep `sel` among the elites (E, k) / int64 values (E,) when it is new and beats the worst elite."""
    key = sel.copy()
    for a in range(1, key.shape[0]):  # insertion sort: k is small
        b = a
        while b > 0 and key[b - 1] > key[b]:
            key[b - 1], key[b] = key[b], key[b - 1]
            b -= 1
    worst = 0
    for e in range(elite_val.shape[0]):
        same = elite_val[e] >= 0
        for g in range(key.shape[0]):
            same = same and elite_sel[e, g] == key[g]
        if same:
            return
        if elite_val[e] < elite_val[worst]:
            worst = e
    if val > elite_val[worst]:
        for g in range(key.shape[0]):
            elite_sel[worst, g] = key[g]
        elite_val[worst] = val


@numba.njit(cache=True, nogil=True)
def iterated_local_search(
    sel: np.ndarray,
    elite_sel: np.ndarray,
    elite_val: np.ndarray,
    cp_ptr: np.ndarray,
    cp_idx: np.ndarray,
    pc_ptr: np.ndarray,
    pc_idx: np.ndarray,
    w: np.ndarray,
    cnt: np.ndarray,
    gain: np.ndarray,
    state: np.ndarray,
    n_iters: int,
    max_evals: int,
) -> int:
    """`n_iters` kicks + local searches from `sel` (a local optimum, state in cnt/gain), in place.

    A kicked solution is kept when it covers at least as much as the current one (plateaus are crossed);
    every local optimum reached is offered to the elites (see `offer`; empty slots have value -1).
    Never spends more than `max_evals` (a kick is one, its local search what is left; no kick without room for
    one pass after it). Returns the evaluations.
    """
    extra = np.zeros(gain.shape[0], dtype=np.int64)
    touched = np.empty(gain.shape[0], dtype=np.int64)
    cur_val = covered_weight(cnt, w)
    evals = 0
    for _ in range(n_iters):
        if evals + 1 + sel.shape[0] * gain.shape[0] > max_evals:
            break  # a kick is worth its evaluation only with a local-search pass after it
        old_sel, old_cnt, old_gain = sel.copy(), cnt.copy(), gain.copy()
        _kick(sel, cp_ptr, cp_idx, pc_ptr, pc_idx, w, cnt, gain, state)
        evals += 1
        evals += local_search(sel, cp_ptr, cp_idx, pc_ptr, pc_idx, w, cnt, gain, extra, touched, max_evals - evals)
        val = covered_weight(cnt, w)
        offer(elite_sel, elite_val, sel, val)
        if val >= cur_val:
            cur_val = val
        else:
            copy_1d(sel, old_sel)
            copy_1d(cnt, old_cnt)
            copy_1d(gain, old_gain)
    return evals
