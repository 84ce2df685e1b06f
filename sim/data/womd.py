"""WOMD importer: `Scenario` protobufs from TFRecord shards into `sim.data.scenario.Scenario`.

The schema is the subset of the public waymo-open-dataset `scenario.proto` / `map.proto` carried in
`sim/data/protos` (real field numbers; no TensorFlow, no waymo wheel).

Public API (reused by the realism metric):
    parse_scenario(data, where="")             -> scenario_pb2.Scenario
    scenario_from_proto(proto, source_file)    -> Scenario
    read_womd_protos(path)                     -> Iterator[scenario_pb2.Scenario]
    read_womd_file(path, on_error=None)        -> Iterator[Scenario]

Track-index mapping. Only vehicle, pedestrian and cyclist tracks are kept (`TYPE_UNSET` and
`TYPE_OTHER` are dropped), so kept agent a is source track `kept[a]` and source indices shift.
`sdc_index` and `tracks_to_predict` (source track indices) are remapped to agent indices; a
reference to a dropped track is removed (`sdc_index` becomes -1). `objects_of_interest` holds
track *ids* in the source and is mapped id -> agent index. `agent_id` keeps the source track id.

Per-agent sizes: WOMD gives a box per step; `length`, `width`, `height` are the medians over the
agent's valid steps (robust to single-frame perception flicker). Goals: last valid position.

Map features: lanes, road lines and road edges keep their polylines and WOMD sub-types;
crosswalks, speed bumps and driveways are polygons stored as closed polylines (first point
repeated at the end); a stop sign is a one-point polyline at its position. Features without
points (or of an unknown kind) are dropped, since a road polyline needs at least one point.

Traffic lights: every lane reported in `dynamic_map_states` becomes one row, in order of first
report; `tl_state[l, t]` is its state at step t (UNKNOWN where not reported) and
`tl_stop_point[l]` the first stop point reported for it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from operator import attrgetter
from pathlib import Path

import numpy as np
from google.protobuf.message import DecodeError

from sim.data.protos import scenario_pb2
from sim.data.scenario import (
    CURRENT_TIME_INDEX,
    DT_S,
    AgentType,
    RoadType,
    Scenario,
    last_valid_positions,
)
from sim.data.tfrecord import read_records
from sim.data.womd_wire import map_points, track_states
from sim.errors import ScenarioError, SourceError, SpicedError

SOURCE = "womd"
_KEPT_TYPES = tuple(t.value for t in AgentType)
# Oneof field name of a MapFeature -> road type; the polygon kinds are closed at import.
_FEATURE_KINDS = {
    "lane": RoadType.LANE,
    "road_line": RoadType.ROAD_LINE,
    "road_edge": RoadType.ROAD_EDGE,
    "stop_sign": RoadType.STOP_SIGN,
    "crosswalk": RoadType.CROSSWALK,
    "speed_bump": RoadType.SPEED_BUMP,
    "driveway": RoadType.DRIVEWAY,
}
_POLYGON_KINDS = ("crosswalk", "speed_bump", "driveway")
# Kinds whose message has a WOMD `type` sub-type.
_SUBTYPED = ("lane", "road_line", "road_edge")


def parse_scenario(data: bytes, where: str = "") -> scenario_pb2.Scenario:
    """Deserialize one WOMD `Scenario` message; `SourceError` (prefixed by `where`) if it fails."""
    try:
        return scenario_pb2.Scenario.FromString(data)
    except DecodeError as exc:
        prefix = f"{where}: " if where else ""
        raise SourceError(f"{prefix}not a WOMD Scenario message ({exc})") from exc


def read_womd_protos(path: str | Path) -> Iterator[scenario_pb2.Scenario]:
    """Every `Scenario` message of one TFRecord file, in order (framing and CRCs checked)."""
    for index, record in enumerate(read_records(path)):
        yield parse_scenario(record, f"{path}: record {index}")


def read_womd_file(
    path: str | Path, on_error: Callable[[SpicedError], None] | None = None
) -> Iterator[Scenario]:
    """Validated scenarios of one TFRecord file.

    Without `on_error` the first problem raises. With it, a record that does not parse or a
    scenario that fails validation is passed to `on_error` and skipped; a framing error (truncated
    file, bad CRC) is passed to `on_error` and ends the file, since later records cannot be
    located reliably.
    """
    records = read_records(path)
    index = 0
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except SpicedError as exc:
            if on_error is None:
                raise
            on_error(exc)
            return
        try:
            yield convert_record(record, str(path), index)
        except SpicedError as exc:
            if on_error is None:
                raise
            on_error(exc)
        index += 1


def convert_record(record: bytes, source_file: str, index: int) -> Scenario:
    """Parse, convert and validate one record; errors name the file and record (and scenario)."""
    where = f"{source_file}: record {index}"
    proto = parse_scenario(record, where)
    scenario = scenario_from_proto(proto, where, record=record)
    try:
        return scenario.validate()
    except ScenarioError as exc:
        raise ScenarioError(f"{where}: {exc}") from exc


def scenario_from_proto(proto: scenario_pb2.Scenario, source_file: str = "",
                        keep_all_tracks: bool = False, *,
                        record: bytes | None = None) -> Scenario:
    """Convert one parsed message (not yet validated: call `Scenario.validate()`).

    `source_file` only prefixes error messages. `keep_all_tracks=True` also keeps `TYPE_UNSET`
    and `TYPE_OTHER` tracks (the WOSAC realism metric simulates every object), which makes the
    scenario fail `validate()`; it is for the metric only. `record`, the bytes `proto` was
    parsed from, lets track states and map points be decoded by the compiled wire decoder
    (`sim.data.womd_wire`: identical values, several times faster) instead of through the protobuf
    runtime.
    """
    where = f"{source_file}: scenario {proto.scenario_id!r}"
    tracks = _tracks(proto, where, keep_all_tracks, record)
    roads = _roads(proto.map_features, record)
    lights = _traffic_lights(proto, tracks["x"].shape[1], where)
    return Scenario(
        scenario_id=proto.scenario_id,
        source=SOURCE,
        **tracks,
        current_time_index=(
            proto.current_time_index if proto.HasField("current_time_index")
            else CURRENT_TIME_INDEX
        ),
        dt_s=_dt_s(proto.timestamps_seconds),
        **roads,
        **lights,
    )


# ----------------------------------------------------------------------------- tracks

# ObjectState fields in the order of the state matrix columns.
_STATE_COLUMNS = ("center_x", "center_y", "center_z", "heading", "velocity_x", "velocity_y",
                  "length", "width", "height", "valid")


def _num_steps(proto: scenario_pb2.Scenario, where: str) -> int:
    steps = len(proto.timestamps_seconds)
    lengths = {len(t.states) for t in proto.tracks}
    if not steps:
        steps = max(lengths, default=0)
    if lengths - {steps}:
        raise SourceError(f"{where}: tracks have {sorted(lengths)} states, expected {steps} "
                          f"(one per timestamp)")
    return steps


def _tracks(proto: scenario_pb2.Scenario, where: str, keep_all_tracks: bool = False,
            record: bytes | None = None) -> dict[str, object]:
    steps = _num_steps(proto, where)
    kept = [i for i, t in enumerate(proto.tracks)
            if keep_all_tracks or t.object_type in _KEPT_TYPES]
    states = _kept_states(proto, kept, steps, record)
    valid = states[..., 9] != 0
    x, y = states[..., 0].astype(np.float32), states[..., 1].astype(np.float32)
    remap = np.full(len(proto.tracks), -1, np.int64)
    remap[kept] = np.arange(len(kept))
    ids = np.array([proto.tracks[i].id for i in kept], np.int64)
    return {
        "x": x, "y": y, "z": states[..., 2].astype(np.float32),
        "heading": states[..., 3].astype(np.float32),
        "vx": states[..., 4].astype(np.float32), "vy": states[..., 5].astype(np.float32),
        "valid": valid,
        **_sizes(states[..., 6:9], valid),
        "agent_type": np.array([proto.tracks[i].object_type for i in kept], np.int8),
        "agent_id": ids,
        "goal": last_valid_positions(x, y, valid),
        "sdc_index": _remap_sdc(proto, remap),
        "tracks_to_predict": _remap_indices([p.track_index for p in proto.tracks_to_predict],
                                            remap),
        "objects_of_interest": _ids_to_indices(proto.objects_of_interest, ids),
    }


def _kept_states(proto, kept: list[int], steps: int, record: bytes | None) -> np.ndarray:
    """float64 [A, T, 10] of the kept tracks, from the wire bytes when given."""
    if record is not None:
        every = track_states(record, len(proto.tracks), steps)
        if every is not None:
            return every[kept]
    return _state_matrix([proto.tracks[i] for i in kept], steps)


def _state_matrix(tracks: list, steps: int) -> np.ndarray:
    """float64 [A, T, 10] of the `_STATE_COLUMNS` of every state (doubles keep x, y exact)."""
    # One column at a time through `fromiter` is ~1.5x faster than a list of tuples.
    states = [s for t in tracks for s in t.states]
    columns = [np.fromiter(map(attrgetter(c), states), np.float64, count=len(states))
               for c in _STATE_COLUMNS]
    matrix = np.stack(columns, axis=-1) if states else np.zeros((0, len(_STATE_COLUMNS)))
    return matrix.reshape(len(tracks), steps, len(_STATE_COLUMNS))


def _sizes(boxes: np.ndarray, valid: np.ndarray) -> dict[str, np.ndarray]:
    """Median box size over valid steps, [A] each (0 for a never-valid agent)."""
    masked = np.where(valid[..., None], boxes, np.nan)
    # A never-valid agent gets zeros (not an all-NaN median).
    masked[~valid.any(axis=1)] = 0.0
    median = np.nanmedian(masked, axis=1) if masked.size else np.zeros((0, 3))
    median = median.astype(np.float32).reshape(-1, 3)
    return {"length": median[:, 0].copy(), "width": median[:, 1].copy(),
            "height": median[:, 2].copy()}


def _remap_sdc(proto: scenario_pb2.Scenario, remap: np.ndarray) -> int:
    if not proto.HasField("sdc_track_index"):
        return -1
    index = proto.sdc_track_index
    return int(remap[index]) if 0 <= index < remap.size else -1


def _remap_indices(indices: list[int], remap: np.ndarray) -> np.ndarray:
    idx = np.array([i for i in indices if 0 <= i < remap.size], np.int64)
    mapped = remap[idx] if idx.size else idx
    return mapped[mapped >= 0].astype(np.int32)


def _ids_to_indices(track_ids, agent_ids: np.ndarray) -> np.ndarray:
    position = {int(a): i for i, a in enumerate(agent_ids)}
    return np.array([position[t] for t in track_ids if t in position], np.int32)


def _dt_s(timestamps) -> float:
    if len(timestamps) < 2:
        return DT_S
    # Logged timestamps jitter by ~0.2 ms around the 10 Hz period; two decimals recover it.
    return float(np.round(np.median(np.diff(np.asarray(timestamps))), 2))


# ----------------------------------------------------------------------------- map


def _source_points(feature, kind: str | None) -> list:
    """The feature's MapPoint messages as the source lists them (polygons not closed)."""
    if kind not in _FEATURE_KINDS:
        return []
    data = getattr(feature, kind)
    if kind == "stop_sign":
        return [data.position] if data.HasField("position") else []
    return list(data.polygon if kind in _POLYGON_KINDS else data.polyline)


def _point_count(feature, kind: str | None) -> int:
    if kind not in _FEATURE_KINDS:
        return 0
    data = getattr(feature, kind)
    if kind == "stop_sign":
        return int(data.HasField("position"))
    return len(data.polygon if kind in _POLYGON_KINDS else data.polyline)


def _all_points(features, kinds: list, counts: list[int], record: bytes | None) -> np.ndarray:
    """float64 [sum(counts), 3] of every feature's source points, from the wire when given."""
    if record is not None:
        points = map_points(record, np.array(counts, np.int64))
        if points is not None:
            return points
    messages = [p for f, k in zip(features, kinds, strict=True) for p in _source_points(f, k)]
    columns = [np.fromiter(map(attrgetter(c), messages), np.float64, count=len(messages))
               for c in "xyz"]
    return np.stack(columns, axis=-1)


def _roads(features, record: bytes | None = None) -> dict[str, np.ndarray]:
    kinds = [f.WhichOneof("feature_data") for f in features]
    counts = [_point_count(f, k) for f, k in zip(features, kinds, strict=True)]
    source = _all_points(features, kinds, counts, record)
    index: list[int] = []
    offsets, types, subtypes, ids = [0], [], [], []
    start = 0
    for feature, kind, count in zip(features, kinds, counts, strict=True):
        first, start = start, start + count
        if count == 0:
            continue
        index.extend(range(first, start))
        if kind in _POLYGON_KINDS and count > 1 and (source[first] != source[start - 1]).any():
            index.append(first)
        offsets.append(len(index))
        types.append(_FEATURE_KINDS[kind])
        subtypes.append(getattr(feature, kind).type if kind in _SUBTYPED else 0)
        ids.append(feature.id)
    return {
        "road_points": source[np.array(index, np.int64)].astype(np.float32).reshape(-1, 3),
        "road_offsets": np.array(offsets, np.int32),
        "road_type": np.array(types, np.int8),
        "road_subtype": np.array(subtypes, np.int8),
        "road_id": np.array(ids, np.int64),
    }


# ----------------------------------------------------------------------------- traffic lights


def _traffic_lights(proto: scenario_pb2.Scenario, steps: int, where: str) -> dict:
    dynamic = proto.dynamic_map_states
    if len(dynamic) not in (0, steps):
        raise SourceError(f"{where}: dynamic_map_states has {len(dynamic)} steps, "
                          f"expected {steps}")
    row: dict[int, int] = {}
    stop_points: list[tuple[float, float, float]] = []
    reports: list[tuple[int, int, int]] = []
    for t, state in enumerate(dynamic):
        for lane_state in state.lane_states:
            lane = lane_state.lane
            if lane not in row:
                row[lane] = len(row)
                stop_points.append(None)
            if stop_points[row[lane]] is None and lane_state.HasField("stop_point"):
                p = lane_state.stop_point
                stop_points[row[lane]] = (p.x, p.y, p.z)
            reports.append((row[lane], t, lane_state.state))
    tl_state = np.zeros((len(row), steps), np.int8)
    if reports:
        r, t, s = np.array(reports, np.int64).T
        tl_state[r, t] = s
    return {
        "tl_lane_id": np.array(list(row), np.int64),
        "tl_state": tl_state,
        "tl_stop_point": np.array([p or (0.0, 0.0, 0.0) for p in stop_points],
                                  np.float32).reshape(-1, 3),
    }
