"""The speed process, vectorised over rows (agents x future draws), stepped over time.

Each row drives along its route path (station s, m; speed v, m/s). Per step of DT_S:

- a driving mode (cruise / accelerate / brake) follows a Markov chain (MODE_TRANSITION per step); the mode
  scales the row's desired speed (MODE_FACTOR);
- the target speed is min(desired, path speed cap at s, stop-line cap when the row will stop there);
- acceleration = K_V * (target - v), clipped to [-A_BRAKE, A_ACCEL], plus an IDM interaction term towards
  the row's leader while the leader is on the shared part of the route, or while the point where their
  routes part is still beyond the row's commitment distance (it cannot know yet that the leader will not
  stay ahead: its reaction must not reveal a decision it has not taken), plus Ornstein-Uhlenbeck noise;
- a row that stops at a stop line waits `dwell_s` there, then is released.

The time loop runs in a numba kernel over all rows at once (the random innovations are drawn beforehand with
numpy, as (steps, R) arrays, so results depend only on the numpy generator).

Every array below has one entry per row (R,) unless said otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from dtnt_pipeline.synth.routes import D_COMMIT_M, DS_M

DT_S = 0.1
MODE_FACTOR = np.array([1.0, 1.15, 0.55])  # cruise, accelerate, brake
MODE_TRANSITION = np.array([[0.988, 0.006, 0.006], [0.02, 0.98, 0.0], [0.02, 0.0, 0.98]])
MODE_STATIONARY = np.array([0.625, 0.1875, 0.1875])
K_V = 0.6  # 1/s, speed tracking gain
A_ACCEL, A_BRAKE, A_EMERGENCY = 2.0, 3.5, 7.0  # m/s^2
B_STOP_MPS2 = 2.5
STOP_MARGIN_M = 1.0
NOISE_SIGMA_MPS2, NOISE_RHO = 0.25, 0.9
IDM_GAP_M, IDM_HEADWAY_S, IDM_A, IDM_B = 2.5, 1.3, 1.5, 2.0


@dataclass(frozen=True)
class Paths:
    """All route paths of a scenario on one grid: path p is rows offsets[p]:offsets[p+1] of xy_m / cap_mps.

    xy_m: (G, 2); heading_rad, cap_mps: (G,); offsets: (P + 1,) int64."""

    xy_m: np.ndarray
    heading_rad: np.ndarray
    cap_mps: np.ndarray
    offsets: np.ndarray

    def index(self, path: np.ndarray, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid rows (i0, frac) of stations `s_m` (any shape) on paths `path` (same shape), i0 + 1 in range."""
        start = self.offsets[path]
        span = self.offsets[path + 1] - start - 2
        x = np.clip(s_m / DS_M, 0.0, span)
        i = np.floor(x).astype(np.int64)
        return start + i, x - i


@dataclass(frozen=True)
class State:
    """Dynamic state of R rows: s_m, v_mps, accel noise noise_mps2, mode (int), stopped_s (time waited at the
    stop line), released (bool: done with its stop)."""

    s_m: np.ndarray
    v_mps: np.ndarray
    noise_mps2: np.ndarray
    mode: np.ndarray
    stopped_s: np.ndarray
    released: np.ndarray

    def take(self, rows: np.ndarray) -> State:
        """The state of `rows` (R',) int (repeats allowed)."""
        return State(*(getattr(self, f)[rows] for f in self.__dataclass_fields__))


@dataclass(frozen=True)
class Plan:
    """Fixed per-row inputs: path (int index into Paths), v_des_mps, will_stop (bool), dwell_s, stop_m,
    stop_active_m, leader (int row, -1 none), leader_offset_m (leader station -> own station), shared_until_m
    (own station where the leader's route leaves this row's route), leader_length_m."""

    path: np.ndarray
    v_des_mps: np.ndarray
    will_stop: np.ndarray
    dwell_s: np.ndarray
    stop_m: np.ndarray
    stop_active_m: np.ndarray
    leader: np.ndarray
    leader_offset_m: np.ndarray
    shared_until_m: np.ndarray
    leader_length_m: np.ndarray


@numba.njit(cache=True)
def _integrate(
    cap,
    start,
    span,
    mode_speed,
    will_stop,
    dwell,
    stop_m,
    stop_active,
    leader,
    lead_off,
    until,
    lead_len,
    s,
    v,
    noise,
    mode,
    stopped,
    released,
    eps,
    u,
    cdf,
):  # pragma: no cover - compiled
    """Numba kernel of `simulate`: updates the state arrays in place, returns stations (R, steps).
    All rows advance simultaneously (the leader terms use the previous step's states)."""
    rows, steps = s.shape[0], eps.shape[0]
    out = np.empty((rows, steps))
    s_new, v_new = np.empty(rows), np.empty(rows)
    noise_gain = NOISE_SIGMA_MPS2 * np.sqrt(1.0 - NOISE_RHO**2)
    idm_root = 2.0 * np.sqrt(IDM_A * IDM_B)
    for t in range(steps):
        for r in range(rows):
            i = start[r] + min(int(s[r] / DS_M), span[r])
            target = min(mode_speed[r, mode[r]], cap[i])
            stopping = will_stop[r] and not released[r] and s[r] >= stop_active[r]
            stop_cap = np.sqrt(2.0 * B_STOP_MPS2 * max(stop_m[r] - STOP_MARGIN_M - s[r], 0.0))
            if stopping:
                target = min(target, stop_cap)
            a = min(max(K_V * (target - v[r]), -A_BRAKE), A_ACCEL) + noise[r]
            if stopping and stop_cap < 0.5:
                a = -A_BRAKE
            j = leader[r]
            if j >= 0:
                lead_s = s[j] + lead_off[r]
                if lead_s < until[r] or until[r] > s[r] + D_COMMIT_M:
                    gap = max(lead_s - s[r] - lead_len[r], 0.1)
                    desired = max(IDM_GAP_M + v[r] * IDM_HEADWAY_S + v[r] * (v[r] - v[j]) / idm_root, 0.0)
                    a -= IDM_A * (desired / gap) ** 2
            v_new[r] = max(v[r] + max(a, -A_EMERGENCY) * DT_S, 0.0)
            s_new[r] = s[r] + 0.5 * (v[r] + v_new[r]) * DT_S
            if stopping and stop_m[r] - s_new[r] < STOP_MARGIN_M + 3.0 and v_new[r] < 0.3:
                stopped[r] += DT_S
            released[r] = released[r] or stopped[r] >= dwell[r]
            noise[r] = NOISE_RHO * noise[r] + noise_gain * eps[t, r]
            m = 0
            while m < 2 and u[t, r] > cdf[mode[r], m]:
                m += 1
            mode[r] = m
        s[:] = s_new
        v[:] = v_new
        out[:, t] = s
    return out


def simulate(paths: Paths, plan: Plan, st: State, eps: np.ndarray, u: np.ndarray) -> tuple[State, np.ndarray]:
    """Run one step of DT_S per row of the innovations eps (steps, R) standard normal and u (steps, R)
    uniform; returns the final state and the stations (R, steps) after each step."""
    start = paths.offsets[plan.path]
    span = paths.offsets[plan.path + 1] - start - 2
    mode_speed = plan.v_des_mps[:, None] * MODE_FACTOR[None, :]
    new = State(*(np.array(getattr(st, f), copy=True) for f in st.__dataclass_fields__))
    out = _integrate(
        paths.cap_mps, start, span, mode_speed, plan.will_stop, plan.dwell_s, plan.stop_m, plan.stop_active_m,
        plan.leader, plan.leader_offset_m, plan.shared_until_m, plan.leader_length_m,
        new.s_m, new.v_mps, new.noise_mps2, new.mode, new.stopped_s, new.released,
        np.ascontiguousarray(eps), np.ascontiguousarray(u), np.cumsum(MODE_TRANSITION, axis=1),
    )  # fmt: skip
    return new, out


def lateral_offsets(
    d0_m: np.ndarray, steps: int, rng: np.random.Generator, sigma_m: float = 0.15, tau_s: float = 4.0
) -> np.ndarray:
    """(R, steps) Ornstein-Uhlenbeck lateral offsets (m, left positive) continuing from `d0_m` (R,)."""
    rho = np.exp(-DT_S / tau_s)
    eps = rng.standard_normal((len(d0_m), steps)) * sigma_m * np.sqrt(1 - rho**2)
    powers = rho ** np.arange(1, steps + 1)
    # d_t = rho^t d0 + sum_k rho^(t-k) eps_k, computed with a cumulative sum of scaled innovations
    scaled = eps / powers
    return powers * (d0_m[:, None] + np.cumsum(scaled, axis=1))


def lateral_endpoint(
    d0_m: np.ndarray, steps: int, rng: np.random.Generator, sigma_m: float = 0.15, tau_s: float = 4.0
) -> np.ndarray:
    """(R,) the value after `steps` steps of the process of `lateral_offsets`, drawn from its exact marginal."""
    rho_t = np.exp(-DT_S * steps / tau_s)
    return rho_t * d0_m + sigma_m * np.sqrt(1.0 - rho_t**2) * rng.standard_normal(len(d0_m))


def place(paths: Paths, path: np.ndarray, s_m: np.ndarray, d_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions (..., 2) and path headings (...,) of stations `s_m` with lateral offsets `d_m`
    on paths `path` (all the same shape)."""
    i, f = paths.index(path, s_m)
    xy = paths.xy_m[i] * (1 - f)[..., None] + paths.xy_m[i + 1] * f[..., None]
    h = paths.heading_rad[i]
    normal = np.stack([-np.sin(h), np.cos(h)], axis=-1)
    return xy + d_m[..., None] * normal, h
