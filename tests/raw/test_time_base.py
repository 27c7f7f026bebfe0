"""The per-scenario time-base check every reader makes (`raw.time_base`), on hand-built timestamps."""

from __future__ import annotations

import numpy as np
import pytest

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.raw.time_base import FORMAT_TIME_BASES, check_time_base, dt_compatible
from dtnt_pipeline.synth.naming import TIME_BASES

# (format, steps, observed) as the formats define them (Argoverse 1 / 2 papers, Waymo Open Motion docs)
FORMATS = [("argoverse1", 50, 20), ("argoverse2", 110, 50), ("waymo", 91, 11)]


def _grid(steps: int, dt_s: float = 0.1, start_s: float = 0.0) -> np.ndarray:
    return start_s + dt_s * np.arange(steps)


def _refused(fmt: str, times: np.ndarray, observed: int, *words: str) -> str:
    with pytest.raises(InputError) as caught:
        check_time_base(fmt, times, observed, "f.x", "sid")
    error = caught.value
    assert error.kind == "bad_time_base" and error.scenario_id == "sid" and error.message.startswith("f.x: ")
    for word in words:
        assert word in error.message, (word, error.message)
    return error.message


@pytest.mark.parametrize(("fmt", "steps", "observed"), FORMATS)
def test_each_format_accepts_its_own_time_base_and_its_test_split(fmt: str, steps: int, observed: int) -> None:
    spec = FORMAT_TIME_BASES[fmt]
    assert (spec.dt_s, spec.num_steps, spec.num_observed) == (0.1, steps, observed)
    check_time_base(fmt, _grid(steps, start_s=315968203.7), observed, "f", "s")  # any origin
    check_time_base(fmt, _grid(observed), observed, "f", "s")  # the test split: observed steps only


@pytest.mark.parametrize(("fmt", "steps", "observed"), FORMATS)
def test_other_time_bases_are_refused_with_the_reason(fmt: str, steps: int, observed: int) -> None:
    _refused(fmt, _grid(steps, 1.0), observed, "median step", "1 s", "(1 Hz)")  # a 1 Hz file
    _refused(fmt, _grid(steps, 1e8), observed, "another unit")  # nanosecond timestamps read as seconds
    _refused(fmt, _grid(steps, 0.01), observed, "median step")  # 100 Hz
    _refused(fmt, _grid(steps), 1, "1 observed steps")  # Waymo current_time_index 0
    _refused(fmt, _grid(steps), observed + 10, f"{observed + 10} observed steps")  # e.g. AV2 with 60
    _refused(fmt, _grid(steps + 1), observed, f"{steps + 1} time steps")
    _refused(fmt, _grid(observed + 1), observed, f"{observed + 1} time steps")
    gap = _grid(steps)
    gap[observed + 3 :] += 5.0  # a 5 s gap in the future
    message = _refused(fmt, gap, observed, f"step {observed + 2} to {observed + 3}", "5.1 s", "gap")
    assert FORMAT_TIME_BASES[fmt].describe() in message
    back = _grid(steps)
    back[7] = back[6]
    _refused(fmt, back, observed, "strictly increasing")


def test_argoverse1_accepts_the_real_jitter_and_the_others_a_clock() -> None:
    """Argoverse 1's sweep times jitter (real steps 0.024-0.51 s, a median up to 0.28 s); AV2 / Waymo do not."""
    rng = np.random.default_rng(0)
    jitter = np.cumsum(np.concatenate([[0.0], rng.uniform(0.024, 0.51, 49)]))
    check_time_base("argoverse1", jitter, 20, "f", "s")
    _refused("waymo", jitter[:11], 11, "step")
    wide = _grid(50)
    wide[10:] += 0.7  # one step of 0.8 s: the most Argoverse 1 allows
    check_time_base("argoverse1", wide, 20, "f", "s")
    wide[10:] += 0.01
    _refused("argoverse1", wide, 20, "outside 0..0.8 s")


def test_dt_compatible_uses_the_format_bounds() -> None:
    assert dt_compatible("argoverse1", 0.0991, 0.2807)  # two real Argoverse 1 medians
    assert not dt_compatible("argoverse1", 0.1, 1.0)
    assert dt_compatible("waymo", 0.1, 0.1001) and not dt_compatible("waymo", 0.1, 0.2)
    assert dt_compatible("other", 0.5, 0.51) and not dt_compatible("other", 0.5, 0.6)


def test_synthetic_data_uses_the_formats_time_bases() -> None:
    for fmt, base in TIME_BASES.items():
        spec = FORMAT_TIME_BASES[fmt]
        assert (base.dt_s, base.num_steps, base.num_observed) == (spec.dt_s, spec.num_steps, spec.num_observed)
