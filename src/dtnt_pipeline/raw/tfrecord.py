"""TFRecord framing, read and written without TensorFlow.

A TFRecord file is a sequence of records, each
`uint64 length | uint32 masked_crc32c(length bytes) | data | uint32 masked_crc32c(data)`, little endian,
where masked_crc(c) = ((c >> 15) | (c << 17)) + 0xa282ead8 mod 2**32 over CRC-32C (Castagnoli).

The reader streams the file record by record (it never holds more than one record in memory) and checks both
CRCs. A record whose data CRC is wrong is skipped alone (its length is intact). A header whose length CRC is wrong
is resynchronised: the bytes up to the next intact record header (`next_header`) are skipped, and their count is
in the error. Each problem is one `InputError` naming the record index and byte offset, and reading goes on; the
record index of `raw.tfrecord_index` steps through the file with the same `iter_frames`, so every unit (a record,
or a stretch that holds none) counts once, whatever the split of a file over shards.
"""

from __future__ import annotations

import itertools
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import crc32c
import numpy as np

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.io.atomic import INCOMPLETE_SUFFIX, naming_file

HEADER_BYTES = 12  # uint64 length + uint32 masked crc of the length
FOOTER_BYTES = 4  # uint32 masked crc of the data
_MASK_DELTA = 0xA282EAD8
_U32 = 0xFFFFFFFF
_HEADER = struct.Struct("<QI")
_FOOTER = struct.Struct("<I")
RESYNC_CHUNK_BYTES = 1 << 20  # bytes scanned per step while looking for the next record header


@dataclass(frozen=True, slots=True)
class TFRecord:
    """One record: its 0-based `index` in the file, the byte `offset` of its header, its `data`."""

    index: int
    offset: int
    data: bytes


def masked_crc32c(data: bytes | bytearray | memoryview) -> int:
    """The TFRecord masked CRC-32C of `data`, a uint32 as int."""
    crc = crc32c.crc32c(data)
    return ((((crc >> 15) | (crc << 17)) & _U32) + _MASK_DELTA) & _U32


def encode_record(data: bytes) -> bytes:
    """One record's full framing: header (length, masked crc of the length), data, footer (masked crc)."""
    length = struct.pack("<Q", len(data))
    return b"".join((length, _FOOTER.pack(masked_crc32c(length)), data, _FOOTER.pack(masked_crc32c(data))))


def write_tfrecord(path: str | os.PathLike[str], records: Iterable[bytes]) -> int:
    """Write `records` (serialised payloads, in order) as a TFRecord file; returns how many were written.

    The file is written to `<name>.incomplete`, fsynced and renamed, so a reader never sees half a file.
    Records are streamed: `records` may be a generator.
    """
    final = Path(path)
    tmp = final.with_name(final.name + INCOMPLETE_SUFFIX)
    count = 0
    try:
        with naming_file(final), open(tmp, "wb") as handle:
            for data in records:
                handle.write(encode_record(data))
                count += 1
            handle.flush()
            os.fsync(handle.fileno())
        with naming_file(final):
            os.replace(tmp, final)
    finally:
        tmp.unlink(missing_ok=True)
    return count


def _framing_error(kind: str, path: Path, index: int, offset: int, what: str) -> InputError:
    return InputError(kind, f"{path}: record {index} at byte offset {offset}: {what}")


@dataclass(frozen=True, slots=True)
class Frame:
    """One unit of a TFRecord file, found from the headers alone: a record or a stretch that holds none.

    offset: its first byte; end: the first byte of the next unit (the file size for the last one);
    length: the data bytes of a record whose header is intact, None otherwise; problem: None for an intact
    header, else (kind, sentence) of why the bytes offset..end hold no readable record.
    """

    offset: int
    end: int
    length: int | None
    problem: tuple[str, str] | None = None


def _header_length(header: bytes) -> int | None:
    """The data length of a 12-byte header whose masked CRC matches its length field, else None."""
    length, length_crc = _HEADER.unpack(header)
    return int(length) if masked_crc32c(header[:8]) == length_crc else None


def _read_at(handle: BinaryIO, offset: int, size: int) -> bytes:
    handle.seek(offset)
    return handle.read(size)


def _confirmed(handle: BinaryIO, offset: int, length: int, file_size: int) -> bool:
    """Whether the intact header at `offset` begins a real record: its data CRC matches, or another intact
    header (or the end of the file) follows the record it frames (a record whose own data is corrupt)."""
    end = offset + HEADER_BYTES + length + FOOTER_BYTES
    if end == file_size:
        return True
    if end + HEADER_BYTES <= file_size and _header_length(_read_at(handle, end, HEADER_BYTES)) is not None:
        return True
    payload = _read_at(handle, offset + HEADER_BYTES, length + FOOTER_BYTES)
    return masked_crc32c(payload[:length]) == _FOOTER.unpack(payload[length:])[0]


def _candidates(chunk: bytes, base: int, file_size: int) -> np.ndarray:
    """Positions in `chunk` (offsets from `base`) whose 8 bytes read as a length that fits the file."""
    count = len(chunk) - HEADER_BYTES + 1
    raw = np.frombuffer(chunk, dtype=np.uint8)
    lengths = np.zeros(count, dtype=np.uint64)
    for k in range(8):
        lengths |= raw[k : k + count].astype(np.uint64) << np.uint64(8 * k)
    room = file_size - base - np.arange(count, dtype=np.int64) - (HEADER_BYTES + FOOTER_BYTES)
    fits = (room >= 0) & (lengths <= np.maximum(room, 0).astype(np.uint64))
    return np.flatnonzero(fits)


def next_header(handle: BinaryIO, start: int, file_size: int) -> int | None:
    """The first offset >= `start` where a record begins (resynchronisation after a corrupt header), or None.

    A record begins where 8 bytes read as a length that fits in the rest of the file, the next 4 bytes are
    that length's masked CRC-32C and `_confirmed` holds (its data CRC matches, or an intact header or the end
    of the file follows it). The file is scanned in chunks of RESYNC_CHUNK_BYTES (numpy finds the
    lengths that fit; only those are CRC-checked).
    """
    base = start
    while base + HEADER_BYTES <= file_size:
        chunk = _read_at(handle, base, RESYNC_CHUNK_BYTES + HEADER_BYTES - 1)
        if len(chunk) < HEADER_BYTES:
            return None
        for position in _candidates(chunk, base, file_size).tolist():
            length = _header_length(chunk[position : position + HEADER_BYTES])
            if length is not None and _confirmed(handle, base + position, length, file_size):
                return base + position
        base += len(chunk) - HEADER_BYTES + 1
    return None


def frame_at(handle: BinaryIO, offset: int, file_size: int) -> Frame:
    """The unit that starts at `offset` (< file_size), from its header (and, after a corrupt one, the next)."""
    header = _read_at(handle, offset, HEADER_BYTES)
    if len(header) < HEADER_BYTES:
        what = f"the file ends after {len(header)} of the {HEADER_BYTES} header bytes (truncated file)"
        return Frame(offset, file_size, None, ("truncated_record", what))
    length = _header_length(header)
    if length is None:
        found = next_header(handle, offset + 1, file_size)
        end = file_size if found is None else found
        what = "the CRC of the length field does not match (corrupt header): "
        what += f"{end - offset} bytes skipped, " + (
            "no intact record header after it" if found is None else f"resynchronised at byte offset {found}"
        )
        return Frame(offset, end, None, ("crc_mismatch", what))
    needed = HEADER_BYTES + length + FOOTER_BYTES
    if offset + needed > file_size:
        what = f"the record needs {needed} bytes but only {file_size - offset} remain in the file (truncated file)"
        return Frame(offset, file_size, None, ("truncated_record", what))
    return Frame(offset, offset + needed, length)


def iter_frames(handle: BinaryIO, start: int = 0) -> Iterator[Frame]:
    """The units of an open TFRecord file from byte `start` on (what the reader and the record index share)."""
    file_size = os.fstat(handle.fileno()).st_size
    offset = start
    while offset < file_size:
        frame = frame_at(handle, offset, file_size)
        yield frame
        offset = frame.end


def _read_payload(handle: BinaryIO, path: Path, index: int, frame: Frame) -> TFRecord | InputError:
    """One intact-header record's data, its data CRC checked (a mismatch is that record's error only)."""
    assert frame.length is not None
    payload = _read_at(handle, frame.offset + HEADER_BYTES, frame.length + FOOTER_BYTES)
    if len(payload) < frame.length + FOOTER_BYTES:
        what = "the file ended while reading the record (truncated, or changed while being read)"
        return _framing_error("truncated_record", path, index, frame.offset, what)
    data = payload[: frame.length]
    if masked_crc32c(data) != _FOOTER.unpack(payload[frame.length :])[0]:
        what = f"the CRC of the {frame.length} data bytes does not match (corrupt data); the record is skipped"
        return _framing_error("crc_mismatch", path, index, frame.offset, what)
    return TFRecord(index, frame.offset, data)


def read_records(
    path: str | os.PathLike[str], start: tuple[int, int] = (0, 0), count: int | None = None
) -> Iterator[TFRecord | InputError]:
    """Stream the units of a TFRecord file: a `TFRecord` per intact record, an `InputError` per unit that
    holds none, reading on after each.

    Kinds: "empty_file" (zero bytes), "crc_mismatch" (a record's data CRC: that record is skipped, the
    length is intact so the next record follows it; or a corrupt length: the bytes up to the next record
    header, `next_header`, are skipped and counted in the message), "truncated_record" (the file ends
    inside a record). Every unit has an index (its position in the file) and its byte offset. `start`
    (index, offset) begins at a unit other than the first (from `raw.tfrecord_index.record_offsets`), `count`
    reads only that many units.
    """
    path = Path(path)
    with open(path, "rb") as handle:
        if os.fstat(handle.fileno()).st_size == 0:
            yield InputError("empty_file", f"{path}: the file is empty (0 bytes), no TFRecord records")
            return
        index, offset = start
        frames = iter_frames(handle, offset)
        for frame in frames if count is None else itertools.islice(frames, count):
            if frame.problem is not None:
                yield _framing_error(frame.problem[0], path, index, frame.offset, frame.problem[1])
            else:
                yield _read_payload(handle, path, index, frame)
            index += 1


def iter_tfrecord(path: str | os.PathLike[str], start: tuple[int, int] = (0, 0)) -> Iterator[TFRecord]:
    """Stream the records of a TFRecord file, strictly: the first unit without a readable record raises its
    `InputError` (see `read_records`; records before it have been yielded). For files that must be intact
    (written by this project); the Waymo reader uses `read_records`, which reads on.
    """
    for item in read_records(path, start):
        if isinstance(item, InputError):
            raise item
        yield item
