"""Range checks on Waymo enum fields (declared int32 on the wire) and the error for an unexpected failure.

A value outside its enum is never cast into a narrower integer column (where it would wrap around): a
target's `difficulty` outside RequiredPrediction.DifficultyLevel skips the record ("bad_value"); an
object type or map-feature type outside its enum is recorded as a "bad_value" warning and stored as 0
(unknown / undefined).
"""

from __future__ import annotations

import struct

import numpy as np

from dtnt_pipeline.errors import InputError
from dtnt_pipeline.raw.tfrecord import masked_crc32c

DIFFICULTY_LEVELS = (0, 1, 2)  # NONE, LEVEL_1, LEVEL_2
OBJECT_TYPES = range(0, 5)  # TYPE_UNSET, VEHICLE, PEDESTRIAN, CYCLIST, OTHER
MAX_MAP_TYPE = 20  # the largest LaneCenter / RoadLine / RoadEdge type code is 8; int8-safe headroom


def checked_difficulty(values: list[int], scenario_id: str) -> np.ndarray:
    """(S,) int8 difficulty; InputError("bad_value") for a value outside DifficultyLevel."""
    for value in values:
        if value not in DIFFICULTY_LEVELS:
            raise InputError(
                "bad_value",
                f"tracks_to_predict has difficulty {value}, not one of "
                f"{', '.join(map(str, DIFFICULTY_LEVELS))} (RequiredPrediction.DifficultyLevel)",
                scenario_id=scenario_id,
            )
    return np.asarray(values, dtype=np.int8)


def checked_object_types(codes: np.ndarray, warnings: list[tuple[str, str]]) -> np.ndarray:
    """(A,) codes with values outside Track.ObjectType set to 0 (TYPE_UNSET), one warning for them."""
    codes = np.asarray(codes, dtype=np.int64)
    bad = (codes < OBJECT_TYPES.start) | (codes >= OBJECT_TYPES.stop)
    if bad.any():
        warnings.append(
            (
                "bad_value",
                f"{int(bad.sum())} track(s) have an object_type outside Track.ObjectType "
                f"(e.g. {int(codes[bad][0])}); read as unknown",
            )
        )
        codes = np.where(bad, 0, codes)
    return codes


def checked_map_types(codes: np.ndarray, warnings: list[tuple[str, str]]) -> np.ndarray:
    """(P,) int8 map-feature type codes; values outside [0, MAX_MAP_TYPE] become 0 with one warning."""
    codes = np.asarray(codes, dtype=np.int64)
    bad = (codes < 0) | (codes > MAX_MAP_TYPE)
    if bad.any():
        warnings.append(
            (
                "bad_value",
                f"{int(bad.sum())} map feature(s) have a type code outside their enum "
                f"(e.g. {int(codes[bad][0])}); read as undefined",
            )
        )
    return np.where(bad, 0, codes).astype(np.int8)


def unexpected_record_error(exc: Exception, path: str, index: int, offset: int) -> InputError:
    """An InputError for a record whose conversion failed in an unforeseen way (the next records are still read)."""
    return InputError(
        "bad_record",
        f"{path}: record {index} at byte offset {offset} could not be converted ({type(exc).__name__}: {exc}); skipped",
    )


def located(error: InputError, path: str, index: int, offset: int) -> InputError:
    """`error` with its message naming the file, record index and byte offset (when it does not already)."""
    if "byte offset" in error.message:
        return error
    message = f"{path}: record {index} at byte offset {offset}: {error.message}"
    return InputError(error.kind, message, scenario_id=error.scenario_id)


_GZIP_MAGIC = b"\x1f\x8b"


def compression_error(path: str) -> InputError | None:
    """InputError("compressed") for a gzip-compressed TFRecord file (TFRecordWriter with GZIP options).

    A file starting with the gzip magic bytes whose first TFRecord header fails its CRC is not a TFRecord.
    """
    with open(path, "rb") as handle:
        head = handle.read(12)
    if head[:2] != _GZIP_MAGIC or len(head) < 12:
        return None
    if masked_crc32c(head[:8]) == struct.unpack("<I", head[8:12])[0]:
        return None  # a real record whose length happens to start with those bytes
    return InputError(
        "compressed",
        f"{path} is a gzip-compressed TFRecord: decompress it first (gunzip -c {path} > NAME.tfrecord); this "
        "reader takes uncompressed TFRecords",
    )
