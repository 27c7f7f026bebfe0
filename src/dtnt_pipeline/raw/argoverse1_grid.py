"""The time base of an Argoverse 1 sequence and the bounds on the work one file may ask for.

The grid is the sequence's: its distinct timestamps (one per sweep: 50, 20 observed + 30 future, or the 20
observed of the test split), checked against the format's time base (`raw.time_base`: the median step and each
step), never the AGENT's own rows, so a missing AGENT row cannot move "now" or the split: it skips the file
("too_few_observed" in the history, "incomplete_future" after it). Should a stray row of another track add a
timestamp, the grid is the AGENT's and AV's timestamps and the stray row is dropped with an "off_grid" warning.
A file larger than MAX_FILE_BYTES, with more than MAX_TIMESTAMPS distinct timestamps or a grid of more than
MAX_GRID_CELLS track-steps is skipped ("too_large") before any (tracks x steps) array is allocated.
"""

from __future__ import annotations

import os
import stat

import numpy as np

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.raw.time_base import FORMAT_TIME_BASES, check_time_base

DATASET = "argoverse1"
NUM_OBSERVED_STEPS = FORMAT_TIME_BASES[DATASET].num_observed
_GRID_LENGTHS = (FORMAT_TIME_BASES[DATASET].num_steps, NUM_OBSERVED_STEPS)

MAX_FILE_BYTES = 64 * 2**20  # a real sequence is well under 2 MB
MAX_TIMESTAMPS = 1000  # distinct timestamps per file; a real sequence has 50 (20 in the test split)
MAX_GRID_CELLS = 2_000_000  # tracks x steps (a real one: a few thousand)


def check_file_size(path: str, sid: str) -> None:
    """InputError("too_large") for a file past MAX_FILE_BYTES (nothing is read)."""
    status = os.stat(path)
    size = status.st_size
    if stat.S_ISDIR(status.st_mode):
        raise InputError("not_a_file", f"{path} is a directory, not a CSV file", scenario_id=sid)
    if size > MAX_FILE_BYTES:
        raise InputError(
            "too_large",
            f"{path} is {size} bytes, more than the {MAX_FILE_BYTES} bytes an Argoverse 1 "
            "sequence may have; skipped (split it into sequences)",
            scenario_id=sid,
        )


def _grid_times(cols: dict[str, np.ndarray], is_anchor: np.ndarray, times: np.ndarray) -> np.ndarray:
    """The sequence's distinct timestamps (`times`); when their number is not a format's (50, or 20 in the test
    split), those of the AGENT and AV rows (every step of a sequence is one sweep, which both are seen in)."""
    if len(times) in _GRID_LENGTHS:
        return times
    anchored = np.unique(cols["TIMESTAMP"][is_anchor])
    return anchored if len(anchored) in _GRID_LENGTHS else times


def sequence_time_base(
    cols: dict[str, np.ndarray],
    is_target: np.ndarray,
    path: str,
    sid: str,
    warnings: list[tuple[str, str]],
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """(rows on the sequence's grid, (T,) its sorted timestamps), the grid checked against the format's (its
    size against MAX_GRID_CELLS is `check_grid_size`'s, once the reader has counted the tracks).

    Rows of other tracks off the grid are dropped with an "off_grid" warning; a grid that is not Argoverse 1's
    (see `raw.time_base`) raises InputError("bad_time_base").
    """
    distinct = np.unique(cols["TIMESTAMP"])
    if len(distinct) > MAX_TIMESTAMPS:
        raise InputError(
            "too_large",
            f"{path}: the sequence has {len(distinct)} distinct timestamps, more than {MAX_TIMESTAMPS}; skipped",
            scenario_id=sid,
        )
    times = _grid_times(cols, is_target | (cols["OBJECT_TYPE"] == "AV"), distinct)
    where = np.clip(np.searchsorted(times, cols["TIMESTAMP"]), 0, len(times) - 1)
    on_grid = times[where] == cols["TIMESTAMP"]
    if len(times) < NUM_OBSERVED_STEPS:
        raise InputError(
            "too_few_observed",
            f"{path} has {len(times)} distinct timestamps, fewer than the {NUM_OBSERVED_STEPS} observed steps of "
            "Argoverse 1",
            scenario_id=sid,
        )
    check_time_base(DATASET, times, NUM_OBSERVED_STEPS, path, sid)
    if not on_grid.all():
        warnings.append(
            (
                "off_grid",
                f"{path}: {int((~on_grid).sum())} row(s) of other tracks at a timestamp off the sequence's "
                f"{len(times)}-step grid were dropped",
            )
        )
        cols = {k: v[on_grid] for k, v in cols.items()}
    return cols, times


def check_grid_size(num_tracks: int, num_steps: int, path: str, sid: str) -> None:
    """InputError("too_large") for more than MAX_GRID_CELLS track-steps: call it before any (tracks x steps)
    array is allocated (the reader counts the tracks of the rows `sequence_time_base` kept)."""
    if num_tracks * num_steps > MAX_GRID_CELLS:
        raise InputError(
            "too_large",
            f"{path}: {num_tracks} tracks x {num_steps} timestamps is more than {MAX_GRID_CELLS} track-steps; skipped",
            scenario_id=sid,
        )


def check_agent_steps(valid: np.ndarray, times: np.ndarray, path: str, sid: str) -> None:
    """InputError unless the AGENT (valid: (T,) bool on the grid) has a row at every step of the sequence.

    The Argoverse 1 AGENT is seen at all 50 steps; a missing observed step is "too_few_observed", a missing
    future step "incomplete_future", each naming the steps and keeping the grid's "now" (step 20).
    """
    missing = np.flatnonzero(~valid)
    if len(missing) == 0:
        return
    observed = missing[missing < NUM_OBSERVED_STEPS]
    kind = "too_few_observed" if len(observed) else "incomplete_future"
    steps = observed if len(observed) else missing
    when = times[steps] - times[0]
    now = times[NUM_OBSERVED_STEPS - 1] - times[0]
    listed = ", ".join(f"{int(k)} (t = {t:.3f} s)" for k, t in zip(steps[:5].tolist(), when[:5].tolist(), strict=True))
    part = "observed" if len(observed) else "future"
    raise InputError(
        kind,
        f"{path}: the AGENT has no row at {len(steps)} {part} step(s) of the sequence's {len(times)}-step grid: "
        f"{listed}{', ...' if len(steps) > 5 else ''} (now = step {NUM_OBSERVED_STEPS - 1}, t = {now:.3f} s); "
        "an Argoverse 1 AGENT is seen at every step: skipped",
        scenario_id=sid,
    )


_UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")


def check_encoding(path: str, sid: str) -> None:
    """InputError("bad_encoding") for a UTF-16 file (the CSVs are UTF-8 / ASCII)."""
    with open(path, "rb") as handle:
        head = handle.read(2)
    if head in _UTF16_BOMS:
        raise InputError(
            "bad_encoding",
            f"{path} is UTF-16 text; Argoverse 1 CSVs are UTF-8: convert it "
            f"(iconv -f utf-16 -t utf-8 {path} > NAME.csv)",
            scenario_id=sid,
        )
