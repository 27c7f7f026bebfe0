"""The one table of bounds of every numeric setting: the command line's option types and the configs share it.

`BOUNDS` maps a setting's name (the config field, which is also the option's name with `_` for `-`, except
where `cli/params.py` says otherwise) to its `Bound`: integer or real, the lowest and highest value, whether
each end is open. Every real bound also requires a finite value, so NaN and infinities are refused wherever
the bound is checked:

- the command line: `cli/params.py` builds click parameter types from this table (a bad value is click's
  usage error, exit 2, naming the option and the range, before the command runs);
- the Python API: the config dataclasses call `check_fields(self)` in `__post_init__` (RunOptions,
  PreprocessConfig, GoalConfig, TrainConfig, Objective, Budget, ...), which raises
  `BoundError` (a StageError and a ValueError) naming the field and the range.

The upper ends are generous (they refuse what could only be a typo or would run without end, not what is
merely unusual); the lower ends are where the computation stops meaning anything (a miss threshold of 0 m,
a learning rate of 0, a lattice spacing of 0). The ends that size a run's memory or time (the optimiser's
per-sample budget, synth's scenarios, the map window, plot's grid) are the caps docs/bounds.md gives with
their reasons. This module also holds the constants of the derived caps that are not one option's range
(checked in their modules, before any work): MAX_CANDIDATES (goals/bounds.py: candidates from --spacing-m,
--radius-m and the map window), MAX_TRUTH_DRAWS (synth/run.py: --scenarios x --futures) and
MAX_NMS_THRESHOLDS (evaluation/ablation.py: the length of --nms-thresholds-m).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields, is_dataclass
from typing import Any

from dtnt_pipeline.errors import StageError


class BoundError(StageError, ValueError):
    """A setting outside its bounds (NaN and infinities included); the message names it and the range."""


@dataclass(frozen=True)
class Bound:
    """The allowed values of one setting: `integer` or real, `low` .. `high` (None: unbounded), ends open or
    closed; a real value must also be finite."""

    integer: bool
    low: float | None
    high: float | None
    low_open: bool = False
    high_open: bool = False

    def describe(self) -> str:
        """'an integer with 1 <= x <= 1024', 'a finite number with 0 < x <= 100'."""
        what = "an integer" if self.integer else "a finite number"
        parts = []
        if self.low is not None:
            parts.append(f"{_fmt(self.low)} {'<' if self.low_open else '<='} ")
        parts.append("x")
        if self.high is not None:
            parts.append(f" {'<' if self.high_open else '<='} {_fmt(self.high)}")
        return f"{what} with {''.join(parts)}"

    def problem(self, value: Any) -> str | None:
        """None when `value` is allowed, else why not (for a message)."""
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return f"{value!r} is not a number"
        if self.integer and not isinstance(value, numbers.Integral):
            return f"{value!r} is not an integer"
        if not self.integer and not math.isfinite(float(value)):
            return f"{value!r} is not finite"
        x = int(value) if self.integer else float(value)  # type: ignore[call-overload]  # exact for any int
        low_bad = self.low is not None and (x <= self.low if self.low_open else x < self.low)
        high_bad = self.high is not None and (x >= self.high if self.high_open else x > self.high)
        return f"{value!r} is out of range" if low_bad or high_bad else None


def _fmt(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e16 else f"{x:g}"


def _int(low: int, high: int) -> Bound:
    return Bound(True, low, high)


def _real(low: float, high: float, *, low_open: bool = False, high_open: bool = False) -> Bound:
    return Bound(False, low, high, low_open, high_open)


MAX_SEED = 2**63 - 1

# The derived caps (module doc; docs/bounds.md gives each one's reason).
MAX_CANDIDATES = 2_000_000  # goal candidates per sample: the default of --max-candidates
MAX_TRUTH_DRAWS = 200_000_000  # dtnt synth: --scenarios x --futures truth draws held in memory
MAX_NMS_THRESHOLDS = 32  # dtnt ablation: thresholds in --nms-thresholds-m

BOUNDS: dict[str, Bound] = {
    # how a stage runs (RunOptions, the top-level options)
    "workers": _int(1, 1024),
    "max_error_rate": _real(0.0, 1.0),
    "shard_index": _int(0, 1_000_000),
    "num_shards": _int(1, 1_000_000),
    "progress_interval": _real(0.0, 86_400.0),
    "loader_workers": _int(0, 1024),
    "threads_per_worker": _int(0, 1024),
    # dtnt synth
    "num_scenarios": _int(1, 2_000_000),  # each scenario's truth is held in memory until truth.parquet
    "seed": _int(0, MAX_SEED),
    "num_futures": _int(1, 100_000),
    "chunk_size": _int(1, 1_000_000),
    "max_targets": _int(1, 8),
    # dtnt preprocess
    "window_half_width_m": _real(1.0, 2_000.0),  # above the speed rule's largest: 200 m/s x 8 s + 20 m
    "shard_rows": _int(1, 10_000_000),
    "shard_size": _int(1, 10_000_000),
    # dtnt sample-goals (and the heatmap cell of the optimiser)
    "spacing_m": _real(0.0, 100.0, low_open=True),
    "radius_m": _real(0.0, 1_000.0),
    "max_candidates": _int(1, 100_000_000),  # the cap itself: ~800 MB of float32 points per sample at most
    "cell_size_m": _real(0.0, 100.0, low_open=True),
    # training
    "epochs": _int(1, 100_000),
    "batch_size": _int(1, 65_536),
    "lr": _real(0.0, 10.0, low_open=True),
    "lr_decay": _real(0.0, 1.0, low_open=True),
    "lr_step": _int(1, 100_000),
    "hidden": _int(2, 8192),
    "heads": _int(1, 1024),
    "num_perturbations": _int(0, 100_000),
    "max_goals": _int(1, 1_000_000),
    "coord_scale_m": _real(0.0, 1_000.0, low_open=True),  # the set predictor's input / output scales
    "log_prob_scale": _real(0.0, 1_000.0, low_open=True),
    "set_loss_weight": _real(0.0, 1_000.0, low_open=True),
    "label_step_m": _real(0.0, 100.0, low_open=True),
    "label_step_decay": _real(0.0, 1.0, low_open=True),
    "head_temperature": _real(0.0, 100.0),  # 0: the paper's one-hot head target
    "shuffle_buffer": _int(1, 100_000_000),
    # the optimiser, the selectors, the metrics
    "k": _int(1, 64),  # each evaluation costs k x sub-goals
    "mr_weight": _real(0.0, 1.0),
    "miss_threshold_m": _real(0.0, 1_000.0, low_open=True),
    "time_ms": _real(0.0, 60_000.0, low_open=True),  # per sample: 600 x the paper's 100 ms
    "max_evals": _int(1, 10_000_000),  # per sample
    "min_prob": _real(0.0, 1.0, high_open=True),
    "subdivide": _int(1, 10),  # subdivide^2 sub-goals per kept cell
    "nms_threshold_m": _real(0.0, 1_000.0),
    "nms_thresholds_m": _real(0.0, 1_000.0),  # each of the ablation's sweep
    # dtnt export, dtnt plot
    "scenarios_per_shard": _int(1, 10_000_000),
    "random": _int(1, 100),  # panels of one figure
}


def check_value(name: str, value: Any, label: str | None = None) -> None:
    """BoundError when `value` is outside `BOUNDS[name]`; `label` names it in the message (default `name`)."""
    bound = BOUNDS[name]
    why = bound.problem(value)
    if why is not None:
        raise BoundError(f"{label or name} must be {bound.describe()}: {why}")


def check_fields(config: Any, **aliases: str) -> None:
    """Check every field of the dataclass `config` named in BOUNDS (None means "not set" and passes; a tuple
    field is checked element by element); `aliases` maps a field to the BOUNDS name it shares."""
    assert is_dataclass(config)
    for f in fields(config):
        name = aliases.get(f.name, f.name)
        if name not in BOUNDS:
            continue
        value = getattr(config, f.name)
        for item in value if isinstance(value, tuple) else (value,):
            if item is not None:
                check_value(name, item, f"{type(config).__name__}.{f.name}")
