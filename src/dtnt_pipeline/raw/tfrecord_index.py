"""Where the units of a TFRecord file start, from the headers alone (no payload is read while the file is intact).

Planning a stage by scenarios needs each file's record count and offsets before any worker starts; reading
only the 12-byte headers (and seeking over the data) keeps that cheap for files of hundreds of megabytes.
The units are those of `raw.tfrecord.iter_frames`, which the reader steps through too: a corrupt header is
one unit up to the next intact header (the same resynchronisation), so a shard that starts at any unit reads
exactly the units the index counted.
"""

from __future__ import annotations

import os
from pathlib import Path

from dtnt_pipeline.raw.tfrecord import iter_frames


def record_offsets(path: str | os.PathLike[str]) -> list[int]:
    """Byte offsets of the units (records, or stretches that hold none) of a TFRecord file, in order.

    An empty file has one unit at offset 0, so that a reader started there reports it.
    """
    with open(Path(path), "rb") as handle:
        offsets = [frame.offset for frame in iter_frames(handle)]
    return offsets or [0]
