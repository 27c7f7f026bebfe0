"""TFRecord framing, read and written without TensorFlow.

A TFRecord file is a sequence of records, each
`uint64 length | uint32 masked_crc32c(length bytes) | data | uint32 masked_crc32c(data)`, little endian,
where masked_crc(c) = ((c >> 15) | (c << 17)) + 0xa282ead8 mod 2**32 over CRC-32C (Castagnoli).

The reader streams the file record by record (it never holds more than one record in memory) and
checks both CRCs; a framing problem raises `InputError` naming the record index and byte offset.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import crc32c

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.io.atomic import INCOMPLETE_SUFFIX, naming_file

HEADER_BYTES = 12  # uint64 length + uint32 masked crc of the length
FOOTER_BYTES = 4  # uint32 masked crc of the data
_MASK_DELTA = 0xA282EAD8
_U32 = 0xFFFFFFFF
_HEADER = struct.Struct("<QI")
_FOOTER = struct.Struct("<I")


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


def _read_header(handle: BinaryIO, path: Path, index: int, offset: int, file_size: int) -> int:
    """Read and check one record header at `offset`; returns the data length in bytes."""
    header = handle.read(HEADER_BYTES)
    if len(header) < HEADER_BYTES:
        what = f"the file ends after {len(header)} of the {HEADER_BYTES} header bytes (truncated file)"
        raise _framing_error("truncated_record", path, index, offset, what)
    length, length_crc = _HEADER.unpack(header)
    if masked_crc32c(header[:8]) != length_crc:
        what = "the CRC of the length field does not match (corrupt header)"
        raise _framing_error("crc_mismatch", path, index, offset, what)
    needed = HEADER_BYTES + length + FOOTER_BYTES
    if offset + needed > file_size:
        what = f"the record needs {needed} bytes but only {file_size - offset} remain in the file (truncated file)"
        raise _framing_error("truncated_record", path, index, offset, what)
    return int(length)


def _read_payload(handle: BinaryIO, path: Path, index: int, offset: int, length: int) -> bytes:
    """Read one record's data and footer (the header already read) and check the data CRC."""
    data = handle.read(length)
    footer = handle.read(FOOTER_BYTES)
    if len(data) < length or len(footer) < FOOTER_BYTES:
        what = "the file ended while reading the record (truncated, or changed while being read)"
        raise _framing_error("truncated_record", path, index, offset, what)
    if masked_crc32c(data) != _FOOTER.unpack(footer)[0]:
        what = f"the CRC of the {length} data bytes does not match (corrupt data)"
        raise _framing_error("crc_mismatch", path, index, offset, what)
    return data


def iter_tfrecord(path: str | os.PathLike[str], start: tuple[int, int] = (0, 0)) -> Iterator[TFRecord]:
    """Stream the records of a TFRecord file, checking the length CRC and the data CRC of each.

    Yields `TFRecord(index, offset, data)` in file order. Raises `InputError` with kind "empty_file"
    (zero bytes), "truncated_record" (the file ends inside a record) or "crc_mismatch"; records before
    the bad one have already been yielded, nothing after it is read. `start` (index, offset) begins at a
    record other than the first (its offset from `raw.tfrecord_index.record_offsets`).
    """
    path = Path(path)
    with open(path, "rb") as handle:
        file_size = os.fstat(handle.fileno()).st_size
        if file_size == 0:
            raise InputError("empty_file", f"{path}: the file is empty (0 bytes), no TFRecord records")
        index, offset = start  # (record index, byte offset) to start at: see raw/tfrecord_index.py
        handle.seek(offset)
        while offset < file_size:
            length = _read_header(handle, path, index, offset, file_size)
            data = _read_payload(handle, path, index, offset, length)
            yield TFRecord(index, offset, data)
            offset += HEADER_BYTES + length + FOOTER_BYTES
            index += 1
