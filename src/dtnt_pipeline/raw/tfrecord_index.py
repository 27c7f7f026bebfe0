"""Where the records of a TFRecord file start, from the headers alone (no payload is read).

Planning a stage by scenarios needs each file's record count and offsets before any worker starts; reading
only the 12-byte headers (and seeking over the data) keeps that cheap for files of hundreds of megabytes.
"""

from __future__ import annotations

import os
from pathlib import Path

from dtnt_pipeline.raw.tfrecord import _HEADER, FOOTER_BYTES, HEADER_BYTES, masked_crc32c


def record_offsets(path: str | os.PathLike[str]) -> list[int]:
    """Byte offsets of the records of a TFRecord file, in order.

    A framing problem (a truncated record, a header whose length CRC does not match, an empty file) ends the
    list with the offset where it starts, so a reader started there reports the problem as that record.
    """
    offsets: list[int] = []
    with open(Path(path), "rb") as handle:
        size = os.fstat(handle.fileno()).st_size
        offset = 0
        while offset < size or not offsets:
            offsets.append(offset)
            header = handle.read(HEADER_BYTES)
            if len(header) < HEADER_BYTES:
                break
            length, length_crc = _HEADER.unpack(header)
            end = offset + HEADER_BYTES + length + FOOTER_BYTES
            if masked_crc32c(header[:8]) != length_crc or end > size:
                break
            offset = end
            handle.seek(offset)
    return offsets
