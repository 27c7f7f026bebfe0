"""The map window's half-width: fixed (`--window-m`), or following the dataset's prediction horizon.

Goal candidates only come from lanes that cross the window, so the window must reach as far as the target can
go. By default (`--window-m` not given) each sample's half-width is

    max(window_min_m, target_speed_mps * horizon_s + window_margin_m)

with the format's horizon (FORMAT_HORIZON_S: Argoverse 1 3 s, Argoverse 2 6 s, Waymo 8 s), the target's
observed speed at the last observed step (the vectors row's `target_speed_mps`) and a margin for
acceleration. The vectors manifest records the rule (window_min_m, window_margin_m, window_horizon_s), so
each sample's value is `half_width_m(row speed, ...)` again; with `--window-m W` the half-width is W for
every sample and window_horizon_s is null.
"""

from __future__ import annotations

import math

from dtnt_pipeline.bounds import BOUNDS

FORMAT_HORIZON_S = {"argoverse1": 3.0, "argoverse2": 6.0, "waymo": 8.0}
WINDOW_MIN_M = 50.0
WINDOW_MARGIN_M = 20.0
# The largest fixed --window-m is the table's (dtnt_pipeline.bounds, docs/bounds.md), checked by PreprocessConfig
# and the option's type: every sample holds every map vector of its window, so the window sizes each row; 2 km
# is above what the speed rule can reach (raw.validate's 200 m/s x 8 s + 20 m).
MAX_WINDOW_M = float(BOUNDS["window_half_width_m"].high or 0.0)


def half_width_m(speed_mps: float, min_m: float, horizon_s: float | None, margin_m: float) -> float:
    """The window half-width (metres) of one sample; `min_m` alone when horizon_s is None (a fixed window).

    A non-finite or negative speed counts as 0.
    """
    if horizon_s is None:
        return float(min_m)
    speed = speed_mps if math.isfinite(speed_mps) and speed_mps > 0 else 0.0
    return max(float(min_m), speed * horizon_s + margin_m)


def format_horizon_s(fmt: str) -> float:
    """The prediction horizon (seconds) of a raw format; ValueError for an unknown format."""
    if fmt not in FORMAT_HORIZON_S:
        raise ValueError(f"no prediction horizon known for format {fmt!r}")
    return FORMAT_HORIZON_S[fmt]
