"""The time base of each format, and the one check every reader makes on every scenario it yields.

A scenario's time base is its (T,) timestamps and its number of observed steps. Each format has one
(`FORMAT_TIME_BASES`): Argoverse 1 0.1 s x 50 steps (20 observed), Argoverse 2 0.1 s x 110 (50 observed),
Waymo 0.1 s x 91 (11 observed: current_time_index 10); a test split holds the observed steps only. A scenario
whose time base is another (a 1 Hz file, timestamps in nanoseconds, 30 observed steps, current_time_index 0, a
5 s gap) is skipped with the reason ("bad_time_base"), whatever the other scenarios of the run hold: the check
runs per scenario, never on a file's first row or a run's first sample.

The steps between timestamps are compared with the format's step as ratios: their median must lie in
`median_ratio` and each one in `step_ratio`. Argoverse 1 timestamps are sensor sweep times with jitter (the real
samples' steps run from 0.024 s to 0.51 s, one sequence's median is 0.28 s), so its bounds are wide but still
refuse 1 Hz (median 1 s), 100 Hz, other units and gaps of more than STEP_RATIO_AV1 steps; Argoverse 2 and Waymo
are on a clock (the real steps are 0.1 s within 0.1 ms), so theirs are narrow.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtnt_pipeline.errors import InputError

BAD_TIME_BASE = "bad_time_base"
STEP_RATIO_AV1 = 8.0  # the largest Argoverse 1 step, in nominal steps (the real samples' largest: 5.1)


@dataclass(frozen=True)
class FormatTimeBase:
    """A format's time base: `num_steps` timestamps `dt_s` apart, the first `num_observed` of them observed.

    median_ratio / step_ratio: (low, high) bounds on the median step and on each step, in units of dt_s.
    """

    name: str
    dt_s: float
    num_steps: int
    num_observed: int
    median_ratio: tuple[float, float]
    step_ratio: tuple[float, float]

    @property
    def num_future(self) -> int:
        """Future steps of a split with a future."""
        return self.num_steps - self.num_observed

    def describe(self) -> str:
        """E.g. "Argoverse 1 has 50 steps of 0.1 s (20 observed + 30 future; 20 in the test split)"."""
        return (
            f"{self.name} has {self.num_steps} steps of {self.dt_s:g} s ({self.num_observed} observed + "
            f"{self.num_future} future; {self.num_observed} in the test split)"
        )


FORMAT_TIME_BASES = {
    "argoverse1": FormatTimeBase("Argoverse 1", 0.1, 50, 20, (0.4, 4.0), (0.0, STEP_RATIO_AV1)),
    "argoverse2": FormatTimeBase("Argoverse 2", 0.1, 110, 50, (0.9, 1.1), (0.5, 1.5)),
    "waymo": FormatTimeBase("Waymo", 0.1, 91, 11, (0.9, 1.1), (0.5, 1.5)),
}


def _bad(where: str, what: str, spec: FormatTimeBase, scenario_id: str) -> InputError:
    return InputError(BAD_TIME_BASE, f"{where}: {what}; {spec.describe()}: skipped", scenario_id=scenario_id)


def _check_counts(spec: FormatTimeBase, num_steps: int, num_observed: int, where: str, sid: str) -> None:
    if num_observed != spec.num_observed:
        raise _bad(where, f"{num_observed} observed steps", spec, sid)
    if num_steps not in (spec.num_steps, spec.num_observed):
        raise _bad(where, f"{num_steps} time steps ({num_observed} observed)", spec, sid)


def _check_steps(spec: FormatTimeBase, timestamps_s: np.ndarray, where: str, sid: str) -> None:
    steps = np.diff(timestamps_s)
    if not np.all(np.isfinite(steps)) or np.any(steps <= 0):
        raise _bad(where, "the timestamps are not finite and strictly increasing", spec, sid)
    median = float(np.median(steps))
    low, high = spec.median_ratio
    if not low * spec.dt_s <= median <= high * spec.dt_s:
        what = (
            f"the median step between timestamps is {median:.3g} s ({1 / median:.3g} Hz): another rate, or "
            "timestamps in another unit (ns, ms)"
        )
        raise _bad(where, what, spec, sid)
    low, high = spec.step_ratio
    outside = (steps < low * spec.dt_s) | (steps > high * spec.dt_s)
    if outside.any():
        k = int(np.flatnonzero(outside)[0])
        what = (
            f"the step from step {k} to {k + 1} (t = {timestamps_s[k] - timestamps_s[0]:.6g} s) is {steps[k]:.6g} s, "
            f"outside {low * spec.dt_s:g}..{high * spec.dt_s:g} s (a gap or a jump in the time base)"
        )
        raise _bad(where, what, spec, sid)


def check_time_base(dataset: str, timestamps_s: np.ndarray, num_observed: int, where: str, scenario_id: str) -> None:
    """InputError("bad_time_base") unless one scenario's timestamps and observed steps fit its format's.

    timestamps_s: (T,) float64 seconds (any origin); where: the file (and record) for the message.
    """
    spec = FORMAT_TIME_BASES[dataset]
    _check_counts(spec, len(timestamps_s), num_observed, where, scenario_id)
    _check_steps(spec, np.asarray(timestamps_s, dtype=np.float64), where, scenario_id)


def dt_compatible(dataset: str, dt_s: float, other_dt_s: float) -> bool:
    """Whether two samples' dt_s (each the median step of its scenario) can come from one time base: both
    within the format's median bounds (a known format), else within 5% of each other."""
    spec = FORMAT_TIME_BASES.get(dataset)
    if spec is None:
        return abs(dt_s - other_dt_s) <= 0.05 * max(abs(dt_s), abs(other_dt_s))
    low, high = spec.median_ratio[0] * spec.dt_s, spec.median_ratio[1] * spec.dt_s
    return low <= dt_s <= high and low <= other_dt_s <= high
