"""Column extraction from a Waymo `Scenario`: the bulk arrays (track states, map points) in one go.

Two sources give the same `TrackColumns` / `MapColumns`:
- `columns_from_wire(payload)`: a numba walk over the protobuf wire format (two passes: count, then
  fill) that copies each value's bits into preallocated arrays; numpy then views the bits as floats.
  No Python object per state or per map point. It gives up (returns None) on anything it does not
  expect (a known field with another wire type, a feature with two oneof members, a group, a bad
  varint or length), and the caller falls back to
- `tracks_from_proto(message)` / `map_from_proto(message)`: the same arrays read through the protobuf
  message API (one attribute access per value, about ten times slower).

The walk only checks the parts it reads: a corrupt field it skips (say, a lane's neighbours) is not
noticed, whereas a full protobuf parse would reject the record.

proto2 semantics are kept: an absent optional field reads as 0 / False, the last occurrence wins.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from operator import attrgetter
from typing import Any

import numba as nb
import numpy as np

# ObjectState value fields in column order (the field number is 2 + the column index) and their dtypes.
STATE_FIELDS: tuple[tuple[str, type], ...] = (
    ("center_x", np.float64),
    ("center_y", np.float64),
    ("center_z", np.float64),
    ("length", np.float32),
    ("width", np.float32),
    ("height", np.float32),
    ("heading", np.float32),
    ("velocity_x", np.float32),
    ("velocity_y", np.float32),
)
# MapFeature oneof field numbers (feature_data): lane, road_line, road_edge, stop_sign, crosswalk, ...
FEATURE_NUMBERS = {"lane": 3, "road_line": 4, "road_edge": 5, "stop_sign": 7, "crosswalk": 8, "speed_bump": 9}
FEATURE_NUMBERS["driveway"] = 10
_WITH_POINTS = {"lane": "polyline", "road_line": "polyline", "road_edge": "polyline", "crosswalk": "polygon"}


@dataclass(frozen=True)
class TrackColumns:
    """Track states, flat over tracks: state `k` of track `a` is row `a * T + k` when all have T states.

    ids: (A,) int64 Track.id; object_types: (A,) int64 Track.object_type; lengths: (A,) int64 states per
    track; values: STATE_FIELDS name -> (S,) float64 / float32 (metres, radians, m/s); valid: (S,) bool.
    """

    ids: np.ndarray
    object_types: np.ndarray
    lengths: np.ndarray
    values: dict[str, np.ndarray]
    valid: np.ndarray


@dataclass(frozen=True)
class MapColumns:
    """Every MapFeature in file order.

    ids: (F,) int64; which: (F,) int64 oneof field number (FEATURE_NUMBERS, 0 none); types: (F,) int64
    LaneCenter/RoadLine/RoadEdge type (0 otherwise); offsets: (F + 1,) int64 CSR into points_m;
    points_m: (N, 2) float64 x, y metres of lane/road-line/road-edge polylines and crosswalk polygons
    (no points for the other kinds).
    """

    ids: np.ndarray
    which: np.ndarray
    types: np.ndarray
    offsets: np.ndarray
    points_m: np.ndarray


def _csr(lengths: np.ndarray) -> np.ndarray:
    offsets = np.zeros(len(lengths) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    return offsets


# --------------------------------------------------------------------------------------------- protobuf API
def tracks_from_proto(message: Any) -> TrackColumns:
    """TrackColumns read through the message API (one pass over all states per field)."""
    tracks = message.tracks
    states = list(itertools.chain.from_iterable(track.states for track in tracks))
    count = len(states)
    values: dict[str, np.ndarray] = {
        name: np.fromiter(map(attrgetter(name), states), dtype=dtype, count=count) for name, dtype in STATE_FIELDS
    }
    return TrackColumns(
        ids=np.fromiter((t.id for t in tracks), dtype=np.int64, count=len(tracks)),
        object_types=np.fromiter((t.object_type for t in tracks), dtype=np.int64, count=len(tracks)),
        lengths=np.fromiter((len(t.states) for t in tracks), dtype=np.int64, count=len(tracks)),
        values=values,
        valid=np.fromiter(map(attrgetter("valid"), states), dtype=bool, count=count),
    )


def _feature_parts(feature: Any) -> tuple[int, int, Any]:
    """(oneof field number, type code, repeated MapPoint or ()) of one MapFeature."""
    which = feature.WhichOneof("feature_data")
    if which is None:
        return 0, 0, ()
    sub = getattr(feature, which)
    points = getattr(sub, _WITH_POINTS[which]) if which in _WITH_POINTS else ()
    return FEATURE_NUMBERS[which], int(getattr(sub, "type", 0)), points


def map_from_proto(message: Any) -> MapColumns:
    """MapColumns read through the message API (one pass over all points per coordinate)."""
    features = message.map_features
    parts = [_feature_parts(feature) for feature in features]
    point_lists = [points for _, _, points in parts]
    flat = list(itertools.chain.from_iterable(point_lists))
    xs = np.fromiter(map(attrgetter("x"), flat), dtype=np.float64, count=len(flat))
    ys = np.fromiter(map(attrgetter("y"), flat), dtype=np.float64, count=len(flat))
    return MapColumns(
        ids=np.fromiter((f.id for f in features), dtype=np.int64, count=len(features)),
        which=np.array([which for which, _, _ in parts], dtype=np.int64),
        types=np.array([code for _, code, _ in parts], dtype=np.int64),
        offsets=_csr(np.array([len(points) for points in point_lists], dtype=np.int64)),
        points_m=np.stack([xs, ys], axis=-1),
    )


# --------------------------------------------------------------------------------------------- wire walk
# Every walker returns the new cursor (or count) and -1 for "give up".


@nb.njit(cache=True, nogil=True)
def _varint(buf: np.ndarray, pos: int, end: int) -> tuple[np.uint64, int]:  # pragma: no cover - jitted
    """(value, new cursor) of the varint at `pos`; cursor -1 when it runs past `end` or 10 bytes."""
    if pos < end and buf[pos] < 0x80:  # one-byte varints (most keys and flags) skip the loop
        return np.uint64(buf[pos]), pos + 1
    result = np.uint64(0)
    shift = np.uint64(0)
    while pos < end and shift < 64:
        byte = buf[pos]
        pos += 1
        result |= np.uint64(byte & 0x7F) << shift
        if byte < 0x80:
            return result, pos
        shift += np.uint64(7)
    return result, -1


@nb.njit(cache=True, nogil=True)
def _skip(buf: np.ndarray, pos: int, end: int, wire_type: int) -> int:  # pragma: no cover - jitted
    """Cursor after a value of `wire_type` at `pos` that nobody reads; -1 for groups or an overrun."""
    if wire_type == 0:
        _, pos = _varint(buf, pos, end)
        return pos
    if wire_type == 1:
        pos += 8
    elif wire_type == 5:
        pos += 4
    elif wire_type == 2:
        length, pos = _varint(buf, pos, end)
        if pos < 0 or length > np.uint64(end - pos):
            return -1
        pos += int(length)
    else:
        return -1
    return pos if pos <= end else -1


@nb.njit(cache=True, nogil=True)
def _sub_end(buf: np.ndarray, pos: int, end: int) -> tuple[int, int]:  # pragma: no cover - jitted
    """(start, end) of a length-delimited value at `pos`; (-1, -1) when it overruns `end`."""
    length, pos = _varint(buf, pos, end)
    if pos < 0 or length > np.uint64(end - pos):
        return -1, -1
    return pos, pos + int(length)


@nb.njit(cache=True, nogil=True)
def _bits(buf: np.ndarray, pos: int, width: int) -> np.uint64:  # pragma: no cover - jitted
    """The `width` bytes at `pos` as a little-endian unsigned integer (the caller checks the bounds)."""
    bits = np.uint64(0)
    for k in range(width):
        bits |= np.uint64(buf[pos + k]) << np.uint64(8 * k)
    return bits


@nb.njit(cache=True, nogil=True)
def _walk_state(  # pragma: no cover - jitted
    buf: np.ndarray, pos: int, end: int, fill: bool, s: int, state_bits: np.ndarray, valid: np.ndarray
) -> int:
    """Walk ObjectState `s` in buf[pos:end]: value bits into state_bits[:, s], valid[s]; 0 or -1."""
    while pos < end:
        key, pos = _varint(buf, pos, end)
        if pos < 0:
            return -1
        field, wire_type = int(key >> np.uint64(3)), int(key & np.uint64(7))
        if (2 <= field <= 4 and wire_type == 1) or (5 <= field <= 10 and wire_type == 5):
            width = 8 if wire_type == 1 else 4
            if pos + width > end:
                return -1
            if fill:
                state_bits[field - 2, s] = _bits(buf, pos, 8) if width == 8 else _bits(buf, pos, 4)
            pos += width
        elif field == 11 and wire_type == 0:
            flag, pos = _varint(buf, pos, end)
            if fill:
                valid[s] = flag != 0
        elif 2 <= field <= 11:
            return -1
        else:
            pos = _skip(buf, pos, end, wire_type)
        if pos < 0 or pos > end:
            return -1
    return 0


@nb.njit(cache=True, nogil=True)
def _walk_track(  # pragma: no cover - jitted
    buf: np.ndarray,
    pos: int,
    end: int,
    fill: bool,
    t: int,
    s: int,
    track_scalars: np.ndarray,
    state_bits: np.ndarray,
    valid: np.ndarray,
) -> int:
    """Walk Track `t` (its states numbered from `s`): id, type, count into track_scalars[t]; new `s`."""
    first = s
    while pos < end:
        key, pos = _varint(buf, pos, end)
        if pos < 0:
            return -1
        field, wire_type = int(key >> np.uint64(3)), int(key & np.uint64(7))
        if (field == 1 or field == 2) and wire_type == 0:
            number, pos = _varint(buf, pos, end)
            if fill:
                track_scalars[t, field - 1] = number
        elif field == 3 and wire_type == 2:
            start, stop = _sub_end(buf, pos, end)
            if start < 0:
                return -1
            if fill and _walk_state(buf, start, stop, fill, s, state_bits, valid) < 0:
                return -1
            s += 1
            pos = stop
        elif 1 <= field <= 3:
            return -1
        else:
            pos = _skip(buf, pos, end, wire_type)
        if pos < 0:
            return -1
    if fill:
        track_scalars[t, 2] = s - first
    return s


@nb.njit(cache=True, nogil=True)
def _walk_point(  # pragma: no cover - jitted
    buf: np.ndarray, pos: int, end: int, fill: bool, p: int, point_bits: np.ndarray
) -> int:
    """Walk MapPoint `p`: the bits of x and y into point_bits[p]; 0 or -1."""
    while pos < end:
        key, pos = _varint(buf, pos, end)
        if pos < 0:
            return -1
        field, wire_type = int(key >> np.uint64(3)), int(key & np.uint64(7))
        if (field == 1 or field == 2) and wire_type == 1:
            if pos + 8 > end:
                return -1
            if fill:
                point_bits[p, field - 1] = _bits(buf, pos, 8)
            pos += 8
        elif 1 <= field <= 3 and wire_type != 1:
            return -1
        else:
            pos = _skip(buf, pos, end, wire_type)
        if pos < 0 or pos > end:
            return -1
    return 0


@nb.njit(cache=True, nogil=True)
def _walk_owner(  # pragma: no cover - jitted
    buf: np.ndarray,
    pos: int,
    end: int,
    fill: bool,
    owner: int,
    f: int,
    p: int,
    feature_scalars: np.ndarray,
    point_bits: np.ndarray,
) -> int:
    """Walk a lane / road line / road edge / crosswalk; returns the new point count."""
    type_field = 2 if owner == 3 else (1 if owner == 4 or owner == 5 else -1)
    points_field = 8 if owner == 3 else (2 if owner == 4 or owner == 5 else 1)
    while pos < end:
        key, pos = _varint(buf, pos, end)
        if pos < 0:
            return -1
        field, wire_type = int(key >> np.uint64(3)), int(key & np.uint64(7))
        if field == points_field and wire_type == 2:
            start, stop = _sub_end(buf, pos, end)
            if start < 0 or _walk_point(buf, start, stop, fill, p, point_bits) < 0:
                return -1
            p += 1
            pos = stop
        elif field == type_field and wire_type == 0:
            code, pos = _varint(buf, pos, end)
            if fill:
                feature_scalars[f, 2] = code
        elif field in (points_field, type_field):
            return -1
        else:
            pos = _skip(buf, pos, end, wire_type)
        if pos < 0:
            return -1
    return p


@nb.njit(cache=True, nogil=True)
def _walk_feature(  # pragma: no cover - jitted
    buf: np.ndarray,
    pos: int,
    end: int,
    fill: bool,
    f: int,
    p: int,
    feature_scalars: np.ndarray,
    point_bits: np.ndarray,
) -> int:
    """Walk one MapFeature; returns the new point count."""
    first = p
    which = 0
    while pos < end:
        key, pos = _varint(buf, pos, end)
        if pos < 0:
            return -1
        field, wire_type = int(key >> np.uint64(3)), int(key & np.uint64(7))
        oneof = field == 3 or field == 4 or field == 5 or (7 <= field <= 10)
        if field == 1 and wire_type == 0:
            number, pos = _varint(buf, pos, end)
            if fill:
                feature_scalars[f, 0] = number
        elif oneof and wire_type == 2 and which == 0:
            which = field
            start, stop = _sub_end(buf, pos, end)
            if start < 0:
                return -1
            if field != 7 and field != 9 and field != 10:
                p = _walk_owner(buf, start, stop, fill, field, f, p, feature_scalars, point_bits)
                if p < 0:
                    return -1
            pos = stop
        elif field == 1 or oneof:
            return -1  # wrong wire type, or a second oneof member (protobuf merges/replaces)
        else:
            pos = _skip(buf, pos, end, wire_type)
        if pos < 0:
            return -1
    if fill:
        feature_scalars[f, 1] = which
        feature_scalars[f, 3] = p - first
    return p


@nb.njit(cache=True, nogil=True)
def _walk_scenario(  # pragma: no cover - jitted
    buf: np.ndarray,
    fill: bool,
    counts: np.ndarray,
    track_scalars: np.ndarray,
    state_bits: np.ndarray,
    valid: np.ndarray,
    feature_scalars: np.ndarray,
    point_bits: np.ndarray,
) -> bool:
    """Count (fill=False) or fill (fill=True) tracks, states, features, points; False to give up."""
    pos, end = 0, len(buf)
    t, s, f, p = 0, 0, 0, 0
    while pos < end:
        key, pos = _varint(buf, pos, end)
        if pos < 0:
            return False
        field, wire_type = int(key >> np.uint64(3)), int(key & np.uint64(7))
        if (field == 2 or field == 8) and wire_type == 2:
            start, stop = _sub_end(buf, pos, end)
            if start < 0:
                return False
            if field == 2:
                s = _walk_track(buf, start, stop, fill, t, s, track_scalars, state_bits, valid)
                t += 1
            else:
                p = _walk_feature(buf, start, stop, fill, f, p, feature_scalars, point_bits)
                f += 1
            if s < 0 or p < 0:
                return False
            pos = stop
        elif field == 2 or field == 8:
            return False
        else:
            pos = _skip(buf, pos, end, wire_type)
        if pos < 0:
            return False
    counts[0], counts[1], counts[2], counts[3] = t, s, f, p
    return True


# --------------------------------------------------------------------------------------------- columns
def _walk(buf: np.ndarray) -> tuple[np.ndarray, ...] | None:
    """Run the two passes of the wire walk; None when the walker gives up."""
    counts = np.zeros(4, dtype=np.int64)
    empty, empty_valid = np.zeros((0, 0), np.uint64), np.zeros(0, bool)
    if not _walk_scenario(buf, False, counts, empty, empty, empty_valid, empty, empty):
        return None
    num_tracks, num_states, num_features, num_points = (int(c) for c in counts)
    track_scalars = np.zeros((num_tracks, 3), dtype=np.uint64)
    state_bits = np.zeros((9, num_states), dtype=np.uint64)
    valid = np.zeros(num_states, dtype=bool)
    feature_scalars = np.zeros((num_features, 4), dtype=np.uint64)
    point_bits = np.zeros((num_points, 2), dtype=np.uint64)
    args = (track_scalars, state_bits, valid, feature_scalars, point_bits)
    if not _walk_scenario(buf, True, counts, *args):
        return None
    return args


def _as_float(bits: np.ndarray, dtype: type) -> np.ndarray:
    """Float values from their IEEE bits (uint64; a float32's bits in the low half)."""
    if dtype is np.float64:
        return bits.view(np.float64)
    return bits.astype(np.uint32).view(np.float32)


def _as_int32(raw: np.ndarray) -> np.ndarray:
    """int32 proto field values from raw uint64 varints (low 32 bits, two's complement), as int64."""
    return raw.astype(np.uint32).view(np.int32).astype(np.int64)


def columns_from_wire(payload: bytes) -> tuple[TrackColumns, MapColumns] | None:
    """TrackColumns and MapColumns straight from a serialised Scenario; None if the walk gives up."""
    buf = np.frombuffer(payload, dtype=np.uint8)
    walked = _walk(buf)
    if walked is None:
        return None
    track_scalars, state_bits, valid, feature_scalars, point_bits = walked
    values = {name: _as_float(state_bits[column], dtype) for column, (name, dtype) in enumerate(STATE_FIELDS)}
    tracks = TrackColumns(
        ids=_as_int32(track_scalars[:, 0]),
        object_types=_as_int32(track_scalars[:, 1]),
        lengths=track_scalars[:, 2].astype(np.int64),
        values=values,
        valid=valid,
    )
    map_columns = MapColumns(
        ids=feature_scalars[:, 0].view(np.int64).copy(),
        which=feature_scalars[:, 1].astype(np.int64),
        types=_as_int32(feature_scalars[:, 2]),
        offsets=_csr(feature_scalars[:, 3].astype(np.int64)),
        points_m=point_bits.view(np.float64),
    )
    return tracks, map_columns
