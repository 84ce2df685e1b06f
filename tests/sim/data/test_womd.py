"""WOMD importer on the two real Scenario shards in ../shared/data/womd (skipped without them).

Expected numbers are the ones published in ../shared/data/README.md; every value compared with
them is computed from the files.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from sim.data.protos import map_pb2, scenario_pb2
from sim.data.scenario import AgentType, RoadType
from sim.data.store import ScenarioStore, write_store
from sim.data.tfrecord import TFRecordError, read_records, write_records
from sim.data.womd import (
    _roads,
    _state_matrix,
    convert_record,
    parse_scenario,
    read_womd_file,
    scenario_from_proto,
)
from sim.data.womd_wire import map_points, track_states
from sim.errors import ScenarioError, SourceError
from tests.paths import SHARED_DATA

WOMD = SHARED_DATA / "womd"
ONE = WOMD / "motion_data_one_scenario.tfrecord"
INPUT = WOMD / "womd_scenario_input.tfrecord"


def needs_data(test):
    """Mark a test that reads ../shared/data/womd; it is skipped when the folder is absent."""
    skip = pytest.mark.skipif(not WOMD.is_dir(), reason="../shared/data/womd is absent")
    return pytest.mark.shared_data(skip(test))


# From ../shared/data/README.md.
PUBLISHED = {
    ONE.name: dict(scenario_id="637f20cafde22ff8", steps=91, tracks=83, vehicles=70,
                   pedestrians=10, cyclists=3, sdc=82, map_features=301, signals=True),
    INPUT.name: dict(scenario_id="ee519cf571686d19", steps=91, tracks=257, vehicles=189,
                     pedestrians=68, cyclists=0, sdc=256, map_features=None, signals=False),
}
_KINDS = {"lane": RoadType.LANE, "road_line": RoadType.ROAD_LINE,
          "road_edge": RoadType.ROAD_EDGE, "stop_sign": RoadType.STOP_SIGN,
          "crosswalk": RoadType.CROSSWALK, "speed_bump": RoadType.SPEED_BUMP,
          "driveway": RoadType.DRIVEWAY}


def _proto(path: Path) -> scenario_pb2.Scenario:
    return parse_scenario(next(read_records(path)))


@pytest.fixture(scope="module")
def imported():
    return {p.name: list(read_womd_file(p)) for p in (ONE, INPUT)}


@needs_data
@pytest.mark.parametrize("name", [ONE.name, INPUT.name])
def test_tracks_match_the_published_numbers(imported, name):
    (s,) = imported[name]
    want = PUBLISHED[name]
    assert s.scenario_id == want["scenario_id"] and s.source == "womd"
    assert (s.num_steps, s.num_agents, s.sdc_index) == (want["steps"], want["tracks"], want["sdc"])
    assert s.count_agents(AgentType.VEHICLE) == want["vehicles"]
    assert s.count_agents(AgentType.PEDESTRIAN) == want["pedestrians"]
    assert s.count_agents(AgentType.CYCLIST) == want["cyclists"]
    assert s.current_time_index == 10 and s.dt_s == pytest.approx(0.1)
    # The SDC is logged at every step.
    assert s.valid[s.sdc_index].all() and s.agent_type[s.sdc_index] == AgentType.VEHICLE


@needs_data
@pytest.mark.parametrize("name", [ONE.name, INPUT.name])
def test_map_features_and_signals_match_the_file(imported, name):
    (s,) = imported[name]
    proto = _proto(WOMD / name)
    by_kind = Counter(_KINDS[f.WhichOneof("feature_data")] for f in proto.map_features)
    assert {t: s.count_roads(t) for t in RoadType} == {t: by_kind.get(t, 0) for t in RoadType}
    if PUBLISHED[name]["map_features"] is not None:
        assert s.num_roads == PUBLISHED[name]["map_features"]
    lanes = {ls.lane for d in proto.dynamic_map_states for ls in d.lane_states}
    assert set(s.tl_lane_id.tolist()) == lanes
    assert bool(lanes) == PUBLISHED[name]["signals"]
    assert s.tl_state.shape == (len(lanes), s.num_steps)
    # Every lane a signal controls exists as a lane polyline.
    assert set(s.tl_lane_id.tolist()) <= set(s.road_id[s.road_type == RoadType.LANE].tolist())


@needs_data
def test_signal_states_per_step_match_the_messages(imported):
    (s,) = imported[ONE.name]
    proto = _proto(ONE)
    row = {lane: i for i, lane in enumerate(s.tl_lane_id.tolist())}
    reports = 0
    for t, dynamic in enumerate(proto.dynamic_map_states):
        for ls in dynamic.lane_states:
            assert s.tl_state[row[ls.lane], t] == ls.state
            reports += 1
    assert reports == 12 * 91
    assert set(np.unique(s.tl_state).tolist()) > {0}


@needs_data
def test_track_states_subtypes_and_geometry(imported):
    (s,) = imported[ONE.name]
    proto = _proto(ONE)
    track = proto.tracks[s.sdc_index]
    state = track.states[40]
    assert s.agent_id[s.sdc_index] == track.id
    assert s.x[s.sdc_index, 40] == np.float32(state.center_x)
    assert s.heading[s.sdc_index, 40] == np.float32(state.heading)
    assert s.vy[s.sdc_index, 40] == np.float32(state.velocity_y)
    for r, feature in enumerate(proto.map_features):
        kind = feature.WhichOneof("feature_data")
        assert s.road_id[r] == feature.id
        points = s.polyline(r)
        if kind in ("lane", "road_line", "road_edge"):
            assert s.road_subtype[r] == getattr(feature, kind).type
            assert len(points) == len(getattr(feature, kind).polyline)
        elif kind == "stop_sign":
            p = feature.stop_sign.position
            assert points.tolist() == [np.float32([p.x, p.y, p.z]).tolist()]
        else:
            polygon = getattr(feature, kind).polygon
            assert len(points) == len(polygon) + 1 and (points[0] == points[-1]).all()


@needs_data
def test_indices_and_goals(imported):
    (s,) = imported[INPUT.name]
    proto = _proto(INPUT)
    assert s.tracks_to_predict.tolist() == [p.track_index for p in proto.tracks_to_predict]
    ids = [t.id for t in proto.tracks]
    assert s.objects_of_interest.tolist() == [ids.index(i) for i in proto.objects_of_interest]
    last = s.num_steps - 1 - np.argmax(s.valid[:, ::-1], axis=1)
    a = s.sdc_index
    assert s.goal[a].tolist() == [s.x[a, last[a]], s.y[a, last[a]]]


@needs_data
def test_dropped_tracks_shift_indices_and_keep_ids(imported):
    (original,) = imported[ONE.name]
    proto = _proto(ONE)
    shifted = scenario_pb2.Scenario()
    shifted.CopyFrom(proto)
    del shifted.tracks[:]
    other = scenario_pb2.Track(id=9999, object_type=scenario_pb2.Track.TYPE_OTHER)
    other.states.extend(proto.tracks[0].states)
    shifted.tracks.extend([other, *proto.tracks])
    shifted.sdc_track_index = proto.sdc_track_index + 1
    for p in shifted.tracks_to_predict:
        p.track_index += 1
    s = scenario_from_proto(shifted).validate()
    assert s.num_agents == original.num_agents and 9999 not in s.agent_id
    assert s.sdc_index == original.sdc_index
    assert s.tracks_to_predict.tolist() == original.tracks_to_predict.tolist()
    assert (s.x == original.x).all() and (s.agent_id == original.agent_id).all()
    # Dropping the SDC's own track leaves no SDC rather than pointing at another agent.
    shifted.tracks[shifted.sdc_track_index].object_type = scenario_pb2.Track.TYPE_OTHER
    assert scenario_from_proto(shifted).sdc_index == -1


@needs_data
def test_store_round_trip_is_exact(imported, tmp_path):
    scenarios = imported[ONE.name] + imported[INPUT.name]
    write_store(scenarios, tmp_path / "store")
    store = ScenarioStore(tmp_path / "store")
    back = {s.scenario_id: s for s in store.read([s.scenario_id for s in scenarios])}
    for s in scenarios:
        assert back[s.scenario_id].equals(s)


# ----------------------------------------------------------------------------- bad input


def _rewrite(tmp_path: Path, edit, name: str = "bad.tfrecord") -> Path:
    proto = _proto(ONE)
    edit(proto)
    path = tmp_path / name
    write_records(path, [proto.SerializeToString()])
    return path


@needs_data
def test_truncated_and_corrupted_copies_fail_with_file_and_reason(tmp_path):
    data = ONE.read_bytes()
    truncated = tmp_path / "truncated.tfrecord"
    truncated.write_bytes(data[: len(data) // 2])
    corrupted = tmp_path / "corrupted.tfrecord"
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0x01
    corrupted.write_bytes(bytes(flipped))
    for path, fragment in ((truncated, "truncated payload"), (corrupted, "CRC32C mismatch")):
        with pytest.raises(TFRecordError) as info:
            list(read_womd_file(path))
        assert fragment in str(info.value) and str(path) in str(info.value)


@needs_data
def test_a_record_that_is_not_a_scenario_message(tmp_path):
    path = tmp_path / "garbage.tfrecord"
    record = next(read_records(ONE))
    write_records(path, [record[: len(record) // 3]])
    with pytest.raises(SourceError, match="not a WOMD Scenario message") as info:
        list(read_womd_file(path))
    assert str(path) in str(info.value) and "record 0" in str(info.value)


def _set_state(proto, field: str, value) -> None:
    setattr(proto.tracks[3].states[20], field, value)


@needs_data
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_valid_state_names_file_and_scenario(tmp_path, value):
    path = _rewrite(tmp_path, lambda p: _set_state(p, "center_x", value))
    with pytest.raises(ScenarioError) as info:
        list(read_womd_file(path))
    message = str(info.value)
    assert str(path) in message and "637f20cafde22ff8" in message and "non-finite x" in message


@needs_data
def test_non_finite_invalid_state_is_kept(tmp_path):
    def edit(p):
        _set_state(p, "center_x", math.nan)
        _set_state(p, "valid", False)
    (s,) = read_womd_file(_rewrite(tmp_path, edit))
    assert np.isnan(s.x[3, 20]) and not s.valid[3, 20]


@needs_data
def test_no_valid_agent(tmp_path):
    def edit(p):
        for track in p.tracks:
            for state in track.states:
                state.valid = False
    with pytest.raises(ScenarioError, match="no valid agent"):
        list(read_womd_file(_rewrite(tmp_path, edit)))


@needs_data
def test_tracks_of_unequal_length_are_refused(tmp_path):
    path = _rewrite(tmp_path, lambda p: p.tracks[5].states.pop())
    with pytest.raises(SourceError, match="states, expected 91"):
        list(read_womd_file(path))


@needs_data
def test_on_error_skips_bad_records_and_keeps_good_ones(tmp_path):
    good = next(read_records(ONE))
    other = next(read_records(INPUT))
    path = tmp_path / "mixed.tfrecord"
    write_records(path, [good, b"\x0a\xff", other])
    errors = []
    ids = [s.scenario_id for s in read_womd_file(path, on_error=errors.append)]
    assert ids == ["637f20cafde22ff8", "ee519cf571686d19"]
    assert len(errors) == 1 and "record 1" in str(errors[0])
    assert convert_record(other, str(path), 2).scenario_id == "ee519cf571686d19"


# ----------------------------------------------------------------------------- synthetic message
# Runs without ../shared/data: a hand-built message exercising every conversion rule.


def _point(x, y, z=0.0):
    return map_pb2.MapPoint(x=x, y=y, z=z)


def _synthetic() -> scenario_pb2.Scenario:
    proto = scenario_pb2.Scenario(scenario_id="synthetic", current_time_index=1,
                                  timestamps_seconds=[0.0, 0.1, 0.2], sdc_track_index=2,
                                  objects_of_interest=[30, 10])
    kinds = [(10, scenario_pb2.Track.TYPE_VEHICLE), (20, scenario_pb2.Track.TYPE_OTHER),
             (30, scenario_pb2.Track.TYPE_CYCLIST)]
    for track_id, kind in kinds:
        track = proto.tracks.add(id=track_id, object_type=kind)
        for t in range(3):
            track.states.add(center_x=track_id + t, center_y=-t, center_z=1.0, length=4.0 + t,
                             width=2.0, height=1.5, heading=0.5, velocity_x=10.0,
                             velocity_y=0.0, valid=t != 1)
    proto.tracks_to_predict.add(track_index=1)
    proto.tracks_to_predict.add(track_index=2)
    lane = proto.map_features.add(id=100)
    lane.lane.type = map_pb2.LaneCenter.TYPE_SURFACE_STREET
    lane.lane.polyline.extend([_point(0, 0), _point(5, 0)])
    walk = proto.map_features.add(id=101)
    walk.crosswalk.polygon.extend([_point(0, 0), _point(1, 0), _point(1, 1)])
    sign = proto.map_features.add(id=102)
    sign.stop_sign.position.CopyFrom(_point(7, 8, 9))
    proto.map_features.add(id=103)  # no geometry: dropped
    for t in range(3):
        state = proto.dynamic_map_states.add()
        if t:
            state.lane_states.add(lane=100, state=map_pb2.TrafficSignalLaneState.LANE_STATE_GO,
                                  stop_point=_point(5, 0, 1))
    return proto


def test_synthetic_message_converts_by_every_rule(tmp_path):
    path = tmp_path / "synthetic.tfrecord"
    write_records(path, [_synthetic().SerializeToString()])
    (s,) = read_womd_file(path)
    assert s.agent_id.tolist() == [10, 30] and s.agent_type.tolist() == [1, 3]
    assert s.sdc_index == 1 and s.tracks_to_predict.tolist() == [1]
    assert s.objects_of_interest.tolist() == [1, 0]
    assert s.valid.tolist() == [[True, False, True]] * 2
    assert s.x[1].tolist() == [30.0, 31.0, 32.0]
    # Sizes: median over the valid steps 0 and 2 only.
    assert s.length.tolist() == [5.0, 5.0]
    assert s.goal.tolist() == [[12.0, -2.0], [32.0, -2.0]]
    assert (s.current_time_index, s.dt_s) == (1, 0.1)
    assert s.road_type.tolist() == [RoadType.LANE, RoadType.CROSSWALK, RoadType.STOP_SIGN]
    assert s.road_subtype.tolist() == [2, 0, 0] and s.road_id.tolist() == [100, 101, 102]
    assert s.polyline(1).tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 0, 0]]
    assert s.polyline(2).tolist() == [[7, 8, 9]]
    assert s.tl_lane_id.tolist() == [100] and s.tl_state.tolist() == [[0, 6, 6]]
    assert s.tl_stop_point.tolist() == [[5, 0, 1]]


def test_synthetic_message_with_only_dropped_tracks_has_no_valid_agent(tmp_path):
    proto = _synthetic()
    for track in proto.tracks:
        track.object_type = scenario_pb2.Track.TYPE_UNSET
    path = tmp_path / "none.tfrecord"
    write_records(path, [proto.SerializeToString()])
    with pytest.raises(ScenarioError, match="no valid agent"):
        list(read_womd_file(path))


# ----------------------------------------------------------------------------- wire decoder twin
# `sim.data.womd_wire` (numba) against the protobuf runtime path, which is its reference.


@needs_data
@pytest.mark.parametrize("path", [ONE, INPUT])
def test_wire_decoder_matches_the_protobuf_runtime_on_real_files(path):
    record = next(read_records(path))
    proto = parse_scenario(record)
    fast = scenario_from_proto(proto, record=record)
    assert fast.equals(scenario_from_proto(proto))
    every = track_states(record, len(proto.tracks), fast.num_steps)
    reference = _state_matrix(list(proto.tracks), fast.num_steps)
    assert every.tobytes() == reference.tobytes()


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        low, value = value & 0x7F, value >> 7
        out.append(low | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _field(number: int, wire: int, payload: bytes) -> bytes:
    if wire == 2:
        payload = _varint(len(payload)) + payload
    return _varint(number << 3 | wire) + payload


def test_wire_decoder_follows_protobuf_rules_on_unusual_encodings():
    state = b"".join([
        _field(11, 0, b"\x01"),                       # fields out of order
        _field(3, 1, struct.pack("<d", 2.5)),
        _field(2, 1, struct.pack("<d", 1.0)),
        _field(2, 1, struct.pack("<d", -7.25)),        # repeated scalar: the last one wins
        _field(8, 5, struct.pack("<f", 0.3)),
        _field(15, 0, _varint(300)),                   # unknown field
        _field(9, 0, _varint(5)),                      # known field, wrong wire type: unknown
        _field(14, 2, b"abc"),                         # unknown length-delimited field
        _field(6, 5, struct.pack("<f", float("nan"))),
    ])
    track = (_field(1, 0, _varint(7)) + _field(2, 0, _varint(1)) + _field(3, 2, state)
             + _field(3, 2, b""))                      # an empty state: all defaults
    record = (_field(5, 2, b"odd") + _field(2, 2, track) + _field(10, 0, _varint(0))
              + _field(2, 2, track))
    proto = parse_scenario(record)
    assert len(proto.tracks) == 2 and proto.tracks[0].states[0].center_x == -7.25
    reference = _state_matrix(list(proto.tracks), 2)
    assert track_states(record, 2, 2).tobytes() == reference.tobytes()
    assert track_states(record, 2, 3) is None  # a step count that does not match


def test_wire_decoder_matches_on_the_synthetic_message():
    proto = _synthetic()
    record = proto.SerializeToString()
    assert scenario_from_proto(proto, record=record).equals(scenario_from_proto(proto))


def _map_point(x: float, y: float, z: float) -> bytes:
    return b"".join(_field(n, 1, struct.pack("<d", v)) for n, v in ((3, z), (1, x), (2, y)))


def _roads_equal(a: dict, b: dict) -> bool:
    return all(a[k].dtype == b[k].dtype and a[k].tobytes() == b[k].tobytes() for k in a)


def test_map_point_decoder_follows_protobuf_rules_on_unusual_encodings():
    lane = (_field(2, 0, _varint(2)) + _field(8, 2, _map_point(1, 2, 3))
            + _field(20, 0, _varint(9))                # unknown field inside the lane
            + _field(8, 2, _map_point(4, 5, 6) + _field(7, 0, _varint(1))))
    polygon = b"".join(_field(1, 2, _map_point(x, y, 0)) for x, y in ((0, 0), (1, 0), (1, 1)))
    features = [
        _field(1, 0, _varint(5)) + _field(3, 2, lane),
        _field(8, 2, polygon) + _field(1, 0, _varint(6)),  # id after the oneof
        _field(1, 0, _varint(8)),                          # no geometry at all
    ]
    record = b"".join(_field(8, 2, f) for f in features)
    proto = parse_scenario(record)
    assert _roads_equal(_roads(proto.map_features, record), _roads(proto.map_features))
    assert map_points(record, np.array([2, 3, 0])) is not None
    # Two oneof members (the runtime keeps the last) or a merged stop-sign position: the
    # decoder's counts differ from the runtime's and conversion falls back to the runtime.
    line = _field(2, 2, _map_point(9, 9, 9))
    edge = _field(2, 2, _map_point(7, 7, 7)) + _field(2, 2, _map_point(8, 8, 8))
    sign = _field(2, 2, _field(1, 1, struct.pack("<d", 1.0))) + _field(
        2, 2, _field(2, 1, struct.pack("<d", 2.0)))
    odd = [_field(4, 2, line) + _field(5, 2, edge), _field(7, 2, sign)]
    record = b"".join(_field(8, 2, f) for f in odd)
    proto = parse_scenario(record)
    assert proto.map_features[0].WhichOneof("feature_data") == "road_edge"
    position = proto.map_features[1].stop_sign.position
    assert (position.x, position.y) == (1, 2)
    assert map_points(record, np.array([2, 1])) is None
    assert _roads_equal(_roads(proto.map_features, record), _roads(proto.map_features))
