"""TFRecord framing on hand-built files: a corrupt record is skipped alone, a corrupt header is resynchronised on
the next intact one, and the record index (how a file is split over shards) counts the same units."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.raw import tfrecord
from dtnt_pipeline.raw.tfrecord import (
    HEADER_BYTES,
    TFRecord,
    encode_record,
    iter_tfrecord,
    masked_crc32c,
    read_records,
    write_tfrecord,
)
from dtnt_pipeline.raw.tfrecord_index import record_offsets

PAYLOADS = [bytes([65 + i]) * (40 + 7 * i) for i in range(5)]  # five records of different lengths


def _offsets(payloads: list[bytes]) -> list[int]:
    """Byte offsets of the records of an intact file of `payloads`, worked out from the record sizes."""
    sizes = [len(p) + 16 for p in payloads]
    return [sum(sizes[:i]) for i in range(len(payloads))]


def _write(tmp_path: Path, data: bytes, name: str = "f.tfrecord") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


def _flip(data: bytes, position: int) -> bytes:
    changed = bytearray(data)
    changed[position] ^= 0x40
    return bytes(changed)


def _summary(items: list[TFRecord | InputError]) -> list[tuple[str, int]]:
    """(payload or error kind, index) per unit, for comparisons."""
    out = []
    for item in items:
        if isinstance(item, TFRecord):
            out.append((item.data[:1].decode(), item.index))
        else:
            index = int(item.message.split(": record ")[1].split(" ")[0])
            out.append((item.kind, index))
    return out


@pytest.fixture()
def intact(tmp_path: Path) -> bytes:
    path = tmp_path / "intact.tfrecord"
    write_tfrecord(path, PAYLOADS)
    return path.read_bytes()


def test_a_bad_data_crc_skips_that_record_only(tmp_path: Path, intact: bytes) -> None:
    offsets = _offsets(PAYLOADS)
    path = _write(tmp_path, _flip(intact, offsets[1] + HEADER_BYTES + 3))
    items = list(read_records(path))
    assert _summary(items) == [("A", 0), ("crc_mismatch", 1), ("C", 2), ("D", 3), ("E", 4)]
    kept = [item for item in items if isinstance(item, TFRecord)]
    assert [r.data for r in kept] == [PAYLOADS[i] for i in (0, 2, 3, 4)]
    assert [r.offset for r in kept] == [offsets[i] for i in (0, 2, 3, 4)]
    error = items[1]
    assert isinstance(error, InputError) and f"byte offset {offsets[1]}" in error.message and "data" in error.message
    assert record_offsets(path) == offsets


@pytest.mark.parametrize("byte", [0, 5, 7, 9])  # the length field (0-7) and its CRC (8-11)
def test_a_bad_length_is_resynchronised_on_the_next_header(tmp_path: Path, intact: bytes, byte: int) -> None:
    offsets = _offsets(PAYLOADS)
    path = _write(tmp_path, _flip(intact, offsets[1] + byte))
    items = list(read_records(path))
    assert _summary(items) == [("A", 0), ("crc_mismatch", 1), ("C", 2), ("D", 3), ("E", 4)]
    error = items[1]
    assert isinstance(error, InputError)
    skipped = offsets[2] - offsets[1]
    assert f"{skipped} bytes skipped" in error.message
    assert f"resynchronised at byte offset {offsets[2]}" in error.message
    assert record_offsets(path) == offsets


def test_junk_between_records_is_one_unit_with_its_size(tmp_path: Path, intact: bytes) -> None:
    offsets = _offsets(PAYLOADS)
    junk = b"\x00\x01junk" * 5 + b"\xff" * 3  # 33 bytes that hold no header
    path = _write(tmp_path, intact[: offsets[2]] + junk + intact[offsets[2] :])
    items = list(read_records(path))
    assert _summary(items) == [("A", 0), ("B", 1), ("crc_mismatch", 2), ("C", 3), ("D", 4), ("E", 5)]
    assert "33 bytes skipped" in items[2].message  # type: ignore[union-attr]
    assert record_offsets(path) == [*offsets[:3], *(o + len(junk) for o in offsets[2:])]


def test_a_corrupt_last_header_skips_to_the_end(tmp_path: Path, intact: bytes) -> None:
    offsets = _offsets(PAYLOADS)
    path = _write(tmp_path, _flip(intact, offsets[4] + 2))
    items = list(read_records(path))
    assert _summary(items) == [("A", 0), ("B", 1), ("C", 2), ("D", 3), ("crc_mismatch", 4)]
    assert f"{len(intact) - offsets[4]} bytes skipped, no intact record header after it" in items[4].message  # type: ignore[union-attr]


def test_resynchronisation_confirms_a_header_three_ways(tmp_path: Path) -> None:
    """A header found after a corrupt one is taken when its data CRC matches, or when an intact header or the end
    of the file follows it; a fake header inside the corrupt record (neither) is passed over."""
    fake = struct.pack("<Q", 3)
    fake += struct.pack("<I", masked_crc32c(fake)) + b"xyz" + b"\x00\x00\x00\x00"  # 3 data bytes, a wrong CRC
    payloads = [b"first", b"hid" + fake + b"tail", b"second", b"third"]
    data = b"".join(encode_record(p) for p in payloads)
    offsets = _offsets(payloads)
    # record 1's header corrupt; record 2 is followed by junk, so only its data CRC confirms it; record 3 ends the file
    junk = b"\x13" * 9
    broken = _flip(data, offsets[1] + 1)
    broken = broken[: offsets[3]] + junk + broken[offsets[3] :]
    path = _write(tmp_path, broken)
    items = list(read_records(path))
    assert [i.data if isinstance(i, TFRecord) else i.kind for i in items] == [
        b"first", "crc_mismatch", b"second", "crc_mismatch", b"third"
    ]  # fmt: skip
    assert f"resynchronised at byte offset {offsets[2]}" in items[1].message  # type: ignore[union-attr]
    # record 2's data also corrupt: the header after it (record 3, followed by the end) still confirms it
    both = _flip(_flip(data, offsets[1] + 1), offsets[2] + HEADER_BYTES)
    items = list(read_records(_write(tmp_path, both, "both.tfrecord")))
    assert [i.data if isinstance(i, TFRecord) else i.kind for i in items] == [
        b"first", "crc_mismatch", "crc_mismatch", b"third"
    ]  # fmt: skip
    assert record_offsets(tmp_path / "both.tfrecord") == offsets


def test_resynchronisation_across_scan_chunks(tmp_path: Path, intact: bytes, monkeypatch: pytest.MonkeyPatch) -> None:
    """The header search reads the file in chunks: a header that straddles two chunks is still found."""
    offsets = _offsets(PAYLOADS)
    path = _write(tmp_path, _flip(intact, offsets[1]))
    expected = list(read_records(path))
    for chunk in (1, 5, 13, 64):
        monkeypatch.setattr(tfrecord, "RESYNC_CHUNK_BYTES", chunk)
        assert _summary(list(read_records(path))) == _summary(expected)
        assert record_offsets(path) == offsets


def test_any_split_over_shards_reads_the_units_of_the_index(tmp_path: Path, intact: bytes) -> None:
    """Reading `count` units from any unit of the index gives exactly those units of a whole-file read."""
    offsets = _offsets(PAYLOADS)
    corrupt = _flip(_flip(intact, offsets[1] + 4), offsets[3] + HEADER_BYTES + 1)
    path = _write(tmp_path, corrupt)
    whole = _summary(list(read_records(path)))
    index = record_offsets(path)
    assert len(index) == len(whole) == 5
    for start in range(5):
        for count in range(1, 6 - start):
            part = list(read_records(path, (start, index[start]), count))
            assert _summary(part) == whole[start : start + count]


def test_truncation_and_empty_files(tmp_path: Path, intact: bytes) -> None:
    offsets = _offsets(PAYLOADS)
    cut = _write(tmp_path, intact[: offsets[3] + 20], "cut.tfrecord")
    assert _summary(list(read_records(cut))) == [("A", 0), ("B", 1), ("C", 2), ("truncated_record", 3)]
    assert record_offsets(cut) == offsets[:4]
    short = _write(tmp_path, intact[: offsets[1] + 5], "short.tfrecord")
    items = list(read_records(short))
    assert _summary(items) == [("A", 0), ("truncated_record", 1)] and "5 of the 12 header bytes" in items[1].message  # type: ignore[union-attr]
    empty = _write(tmp_path, b"", "empty.tfrecord")
    (error,) = list(read_records(empty))
    assert isinstance(error, InputError) and error.kind == "empty_file"
    assert record_offsets(empty) == [0]


def test_iter_tfrecord_is_strict(tmp_path: Path, intact: bytes) -> None:
    """iter_tfrecord (for files this project wrote) raises at the first unit without a record."""
    offsets = _offsets(PAYLOADS)
    path = _write(tmp_path, _flip(intact, offsets[2] + HEADER_BYTES))
    seen = []
    with pytest.raises(InputError, match="record 2"):
        for record in iter_tfrecord(path):
            seen.append(record.data)
    assert seen == PAYLOADS[:2]
