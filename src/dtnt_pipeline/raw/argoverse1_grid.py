"""The time base of an Argoverse 1 sequence and the bounds on the work one file may ask for.

The grid is the AGENT's own timestamps (the target is seen at every step of a sequence): a row of another
track at a timestamp the AGENT does not have is dropped with an "off_grid" warning, so that one stray row can
never move the observed / future split. A file larger than MAX_FILE_BYTES, an AGENT with more than
MAX_TIMESTAMPS timestamps or a grid of more than MAX_GRID_CELLS track-steps is skipped ("too_large") before
any (tracks x steps) array is allocated.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dtnt_pipeline.errors import InputError

MAX_FILE_BYTES = 64 * 2**20  # a real sequence is well under 2 MB
MAX_TIMESTAMPS = 1000  # a real sequence has 50 (20 in the test split)
MAX_GRID_CELLS = 2_000_000  # tracks x steps (a real one: a few thousand)


def check_file_size(path: str, sid: str) -> None:
    """InputError("too_large") for a file past MAX_FILE_BYTES (nothing is read)."""
    size = Path(path).stat().st_size
    if Path(path).is_dir():
        raise InputError("not_a_file", f"{path} is a directory, not a CSV file", scenario_id=sid)
    if size > MAX_FILE_BYTES:
        raise InputError(
            "too_large",
            f"{path} is {size} bytes, more than the {MAX_FILE_BYTES} bytes an Argoverse 1 "
            "sequence may have; skipped (split it into sequences)",
            scenario_id=sid,
        )


def agent_time_base(
    cols: dict[str, np.ndarray], is_target: np.ndarray, path: str, sid: str, warnings: list[tuple[str, str]]
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """(rows on the AGENT's grid, (T,) sorted distinct AGENT timestamps); off-grid rows dropped with a warning."""
    times = np.unique(cols["TIMESTAMP"][is_target])
    if len(times) > MAX_TIMESTAMPS:
        raise InputError(
            "too_large",
            f"{path}: the AGENT has {len(times)} distinct timestamps, more than {MAX_TIMESTAMPS}; skipped",
            scenario_id=sid,
        )
    where = np.clip(np.searchsorted(times, cols["TIMESTAMP"]), 0, len(times) - 1)
    on_grid = times[where] == cols["TIMESTAMP"]
    if not on_grid.all():
        warnings.append(
            (
                "off_grid",
                f"{path}: {int((~on_grid).sum())} row(s) of other tracks at a timestamp the "
                "AGENT does not have were dropped",
            )
        )
        cols = {k: v[on_grid] for k, v in cols.items()}
    num_tracks = len(np.unique(cols["TRACK_ID"]))
    if num_tracks * len(times) > MAX_GRID_CELLS:
        raise InputError(
            "too_large",
            f"{path}: {num_tracks} tracks x {len(times)} timestamps is more than {MAX_GRID_CELLS} track-steps; skipped",
            scenario_id=sid,
        )
    return cols, times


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
