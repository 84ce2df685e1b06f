"""Numba decoding of WOMD track states and map points straight from serialized `Scenario` bytes.

Reading ~23k `ObjectState` and ~20k `MapPoint` messages one attribute at a time through the
protobuf runtime was the slowest part of a WOMD import (~15 ms per scene); walking the protobuf
wire format in a compiled loop gives the same float64 values in about a millisecond. Used only
on bytes that the protobuf runtime has already parsed (so they are well-formed), and only where
the counts agree with the runtime's; the runtime path in `sim.data.womd` is the reference twin, and
`tests/sim/data/test_womd.py` checks that both agree bit for bit.

Public: `track_states(record, num_tracks, steps)`, `map_points(record, expected_counts)`.

Wire format (protobuf encoding): each field is a varint key (field_number << 3 | wire_type)
followed by a varint (type 0), 8 little-endian bytes (type 1), a varint length and that many bytes
(type 2), or 4 little-endian bytes (type 5). Absent fields keep their default (0 / False), a
repeated scalar keeps its last value, and fields of unknown number or unexpected wire type are
skipped, exactly as the runtime does.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# ObjectState field number -> column of the state matrix (see `sim.data.womd._STATE_COLUMNS`:
# center_x, center_y, center_z, heading, velocity_x, velocity_y, length, width, height, valid).
_COLUMN_OF_FIELD = np.full(16, -1, np.int64)
for _field, _column in {2: 0, 3: 1, 4: 2, 8: 3, 9: 4, 10: 5, 5: 6, 6: 7, 7: 8, 11: 9}.items():
    _COLUMN_OF_FIELD[_field] = _column
# Wire type each known field must have: doubles (1), floats (5), bool (0).
_WIRE_OF_FIELD = np.full(16, -1, np.int64)
for _field in (2, 3, 4):
    _WIRE_OF_FIELD[_field] = 1
for _field in (5, 6, 7, 8, 9, 10):
    _WIRE_OF_FIELD[_field] = 5
_WIRE_OF_FIELD[11] = 0

_SCENARIO_TRACKS = 2  # Scenario.tracks
_TRACK_STATES = 3  # Track.states


@njit(cache=True)
def _varint(buf, i):
    """(value, next index) of the varint at buf[i]."""
    value = np.uint64(0)
    shift = np.uint64(0)
    while True:
        byte = np.uint64(buf[i])
        i += 1
        value |= (byte & np.uint64(0x7F)) << shift
        if byte < 0x80:
            return value, i
        shift += np.uint64(7)


@njit(cache=True)
def _skip(buf, i, wire):
    """Index after a field value of wire type `wire` starting at buf[i]; -1 for groups."""
    if wire == 0:
        _, i = _varint(buf, i)
        return i
    if wire == 1:
        return i + 8
    if wire == 2:
        length, i = _varint(buf, i)
        return i + np.int64(length)
    if wire == 5:
        return i + 4
    return -1


@njit(cache=True)
def _fixed64(buf, i, scratch8, as_f64):
    """The little-endian double at buf[i:i + 8] (bit cast through a one-element array)."""
    bits = np.uint64(0)
    for k in range(8):
        bits |= np.uint64(buf[i + k]) << np.uint64(8 * k)
    scratch8[0] = bits
    return as_f64[0]


@njit(cache=True)
def _fixed32(buf, i, scratch4, as_f32):
    """The little-endian float at buf[i:i + 4], as float64."""
    bits = np.uint32(0)
    for k in range(4):
        bits |= np.uint32(buf[i + k]) << np.uint32(8 * k)
    scratch4[0] = bits
    return np.float64(as_f32[0])


@njit(cache=True)
def _state(buf, i, end, row, scratch, column_of, wire_of):
    """Decode the ObjectState in buf[i:end] into row [10]."""
    scratch8, as_f64, scratch4, as_f32 = scratch
    while i < end:
        key, i = _varint(buf, i)
        field = np.int64(key >> np.uint64(3))
        wire = np.int64(key & np.uint64(7))
        column = column_of[field] if field < column_of.size else -1
        if column < 0 or wire != wire_of[field]:
            i = _skip(buf, i, wire)
            if i < 0:
                return False
            continue
        if wire == 1:
            row[column] = _fixed64(buf, i, scratch8, as_f64)
            i += 8
        elif wire == 5:
            row[column] = _fixed32(buf, i, scratch4, as_f32)
            i += 4
        else:
            value, i = _varint(buf, i)
            row[column] = 1.0 if value != 0 else 0.0
    return i == end


@njit(cache=True)
def _track(buf, i, end, states, scratch, column_of, wire_of):
    """Decode the states of the Track in buf[i:end] into states [T, 10]; False on a mismatch."""
    step = 0
    while i < end:
        key, i = _varint(buf, i)
        field = np.int64(key >> np.uint64(3))
        wire = np.int64(key & np.uint64(7))
        if field == _TRACK_STATES and wire == 2:
            length, i = _varint(buf, i)
            stop = i + np.int64(length)
            if step >= states.shape[0]:
                return False
            if not _state(buf, i, stop, states[step], scratch, column_of, wire_of):
                return False
            step += 1
            i = stop
        else:
            i = _skip(buf, i, wire)
            if i < 0:
                return False
    return step == states.shape[0] and i == end


@njit(cache=True)
def _scenario_states(buf, out, column_of, wire_of):
    """Fill out [N, T, 10] with the states of the N tracks of a Scenario; False on a mismatch."""
    # One-element integer arrays and float views of them: bit casts without allocation.
    scratch8 = np.zeros(1, np.uint64)
    scratch4 = np.zeros(1, np.uint32)
    scratch = (scratch8, scratch8.view(np.float64), scratch4, scratch4.view(np.float32))
    track = 0
    i = 0
    while i < buf.size:
        key, i = _varint(buf, i)
        field = np.int64(key >> np.uint64(3))
        wire = np.int64(key & np.uint64(7))
        if field == _SCENARIO_TRACKS and wire == 2:
            length, i = _varint(buf, i)
            stop = i + np.int64(length)
            if track >= out.shape[0]:
                return False
            if not _track(buf, i, stop, out[track], scratch, column_of, wire_of):
                return False
            track += 1
            i = stop
        else:
            i = _skip(buf, i, wire)
            if i < 0:
                return False
    return track == out.shape[0]


def track_states(record: bytes, num_tracks: int, steps: int) -> np.ndarray | None:
    """float64 [num_tracks, steps, 10] of every track's states, or None if the counts differ."""
    out = np.zeros((num_tracks, steps, 10), np.float64)
    buf = np.frombuffer(record, np.uint8)
    if not _scenario_states(buf, out, _COLUMN_OF_FIELD, _WIRE_OF_FIELD):
        return None
    return out


# ----------------------------------------------------------------------------- map points

_SCENARIO_MAP_FEATURES = 8  # Scenario.map_features
# MapFeature oneof field number -> field number of its points inside that message:
# lane.polyline (8), road_line / road_edge .polyline (2), stop_sign.position (2),
# crosswalk / speed_bump / driveway .polygon (1).
_POINTS_FIELD = np.full(16, -1, np.int64)
for _field, _points in {3: 8, 4: 2, 5: 2, 7: 2, 8: 1, 9: 1, 10: 1}.items():
    _POINTS_FIELD[_field] = _points


@njit(cache=True)
def _map_point(buf, i, end, row, scratch8, as_f64):
    """Decode the MapPoint in buf[i:end] (x, y, z doubles, fields 1-3) into row [3]."""
    while i < end:
        key, i = _varint(buf, i)
        field = np.int64(key >> np.uint64(3))
        wire = np.int64(key & np.uint64(7))
        if 1 <= field <= 3 and wire == 1:
            row[field - 1] = _fixed64(buf, i, scratch8, as_f64)
            i += 8
        else:
            i = _skip(buf, i, wire)
            if i < 0:
                return False
    return i == end


@njit(cache=True)
def _feature_points(buf, i, end, points_field, points, n, scratch8, as_f64):
    """Append the points of the kind message in buf[i:end]; next free row, or -1."""
    while i < end:
        key, i = _varint(buf, i)
        field = np.int64(key >> np.uint64(3))
        wire = np.int64(key & np.uint64(7))
        if field == points_field and wire == 2:
            length, i = _varint(buf, i)
            stop = i + np.int64(length)
            if n >= points.shape[0] or not _map_point(buf, i, stop, points[n], scratch8, as_f64):
                return -1
            n += 1
            i = stop
        else:
            i = _skip(buf, i, wire)
            if i < 0:
                return -1
    return n


@njit(cache=True)
def _feature(buf, i, end, points, n, points_field_of, scratch8, as_f64):
    """Append the points of the MapFeature in buf[i:end]; next free row, or -1."""
    while i < end:
        key, i = _varint(buf, i)
        field = np.int64(key >> np.uint64(3))
        wire = np.int64(key & np.uint64(7))
        inner = points_field_of[field] if field < points_field_of.size else -1
        if inner >= 0 and wire == 2:
            length, i = _varint(buf, i)
            stop = i + np.int64(length)
            n = _feature_points(buf, i, stop, inner, points, n, scratch8, as_f64)
            if n < 0:
                return -1
            i = stop
        else:
            i = _skip(buf, i, wire)
            if i < 0:
                return -1
    return n


@njit(cache=True)
def _scenario_map_points(buf, points, counts, points_field_of):
    """Fill points [P, 3] with every feature's points in order and counts [F] per feature."""
    scratch8 = np.zeros(1, np.uint64)
    as_f64 = scratch8.view(np.float64)
    feature = 0
    n = 0
    i = 0
    while i < buf.size:
        key, i = _varint(buf, i)
        field = np.int64(key >> np.uint64(3))
        wire = np.int64(key & np.uint64(7))
        if field == _SCENARIO_MAP_FEATURES and wire == 2:
            length, i = _varint(buf, i)
            stop = i + np.int64(length)
            if feature >= counts.size:
                return False
            start = n
            n = _feature(buf, i, stop, points, n, points_field_of, scratch8, as_f64)
            if n < 0:
                return False
            counts[feature] = n - start
            feature += 1
            i = stop
        else:
            i = _skip(buf, i, wire)
            if i < 0:
                return False
    return feature == counts.size and n == points.shape[0]


def map_points(record: bytes, expected_counts: np.ndarray) -> np.ndarray | None:
    """float64 [sum(expected_counts), 3]: every map feature's points in order (polygons not yet
    closed), or None unless each feature has exactly its expected number of points (the count
    the protobuf runtime reports, so a message the runtime reads differently falls back)."""
    expected = np.asarray(expected_counts, np.int64)
    points = np.zeros((int(expected.sum()), 3), np.float64)
    counts = np.zeros(expected.size, np.int64)
    buf = np.frombuffer(record, np.uint8)
    if not _scenario_map_points(buf, points, counts, _POINTS_FIELD):
        return None
    return points if np.array_equal(counts, expected) else None
