"""GPUDrive / Nocturne JSON importer on the real scenes in ../shared/data (skipped without them).

Per-file expectations come from ../shared/data/gpudrive_json_index.tsv and README.md; the values
compared with them are computed from the files.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from sim.data.gpudrive_json import read_json_file, scenario_from_json
from sim.data.scenario import AgentType, RoadEdgeSubtype, RoadLineSubtype, RoadType, SignalState
from sim.errors import ScenarioError, SourceError
from tests.paths import SHARED_DATA

DATA = SHARED_DATA
GPUDRIVE = DATA / "gpudrive_json"
NOCTURNE = DATA / "nocturne_json"
INDEX = DATA / "gpudrive_json_index.tsv"
# A new-schema file with metadata (SDC, tracks_to_predict, objects_of_interest).
WITH_METADATA = (GPUDRIVE
                 / "data_processed_debug_gpudrive_tfrecord-00000-of-00150_6d2a107f2e8390a.json")



def needs_data(test):
    """Mark a test that reads ../shared/data; it is skipped when the folder is absent."""
    skip = pytest.mark.skipif(not INDEX.is_file(), reason="../shared/data is absent")
    return pytest.mark.shared_data(skip(test))


def _index() -> list[dict]:
    with INDEX.open() as handle:
        return list(csv.DictReader(handle, delimiter="\t"))


@pytest.fixture(scope="module")
def scenes():
    files = sorted(GPUDRIVE.glob("*.json")) + sorted(NOCTURNE.glob("*.json"))
    return {p: read_json_file(p) for p in files}


@needs_data
def test_every_indexed_file_matches_the_index(scenes):
    rows = _index()
    assert len(rows) == 75
    for row in rows:
        s = scenes[GPUDRIVE / row["file"]]
        sdc = -1 if row["sdc_index"] == "None" else int(row["sdc_index"])
        got = (s.num_steps, s.sdc_index, s.num_agents, s.num_roads, s.source)
        want = (int(row["steps"]), sdc, int(row["objects"]), int(row["roads"]),
                "gpudrive-json" if row["new_format"] == "True" else "nocturne-json")
        assert got == want, row["file"]


@needs_data
def test_schema_generations_as_published(scenes):
    new = [s for p, s in scenes.items() if p.parent == GPUDRIVE and s.source == "gpudrive-json"]
    assert len(new) == 25
    assert sum(s.sdc_index >= 0 for s in new) == 13
    short = sorted(p.name for p, s in scenes.items() if s.num_steps == 11)
    assert len(short) == 3
    assert all(s.source == "nocturne-json" for p, s in scenes.items() if p.parent == NOCTURNE)
    ids = [s.scenario_id for s in scenes.values()]
    assert len(set(ids)) == len(ids)
    assert scenes[NOCTURNE / "example_scenario.json"].scenario_id == "example_scenario"


def _moving_heading_error(s) -> np.ndarray:
    """|heading - direction of motion| (rad) over consecutive valid steps of moving vehicles."""
    dx, dy = np.diff(s.x, axis=1), np.diff(s.y, axis=1)
    both = s.valid[:, 1:] & s.valid[:, :-1]
    speed = np.hypot(dx, dy) / s.dt_s
    moving = both & (speed > 3.0) & (s.agent_type == AgentType.VEHICLE)[:, None]
    motion = np.arctan2(dy, dx)[moving]
    error = np.angle(np.exp(1j * (s.heading[:, 1:][moving] - motion)))
    return np.abs(error)


@needs_data
def test_headings_are_radians_along_the_direction_of_motion(scenes):
    for path, s in scenes.items():
        assert np.all(np.abs(s.heading[s.valid]) <= np.float32(np.pi)), path.name
        error = _moving_heading_error(s)
        if error.size >= 20:
            # Vehicles drive forwards: the heading agrees with the motion to within a few degrees.
            assert np.median(error) < 0.1, (path.name, s.source, np.median(error))


# An old-schema file, and one with a scenario_id but no object ids: both store degrees.
@needs_data
@pytest.mark.parametrize("name", ["maps.50_tfrecord-00080-of-01000_219.json",
                                  "data_debug_tfrecord-ab2a72c63f8fd589.json"])
@needs_data
def test_degree_headings_are_converted(scenes, name):
    path = GPUDRIVE / name
    raw = json.loads(path.read_text())
    s = scenes[path]
    valid = np.array([o["valid"] for o in raw["objects"]])
    degrees = np.array([o["heading"] for o in raw["objects"]])[valid]
    expected = np.angle(np.exp(1j * np.radians(degrees)))
    got = s.heading[valid]
    # Compare on the circle: wrapping may put +-pi on either side.
    assert np.abs(np.angle(np.exp(1j * (got - expected)))).max() < 1e-5
    assert np.abs(degrees).max() > 2 * np.pi  # so the source really was in degrees


@needs_data
def test_position_as_dict_of_lists_and_traffic_lights(scenes):
    path = NOCTURNE / "state_test.json"
    raw = json.loads(path.read_text())
    s = scenes[path]
    obj = raw["objects"][0]
    assert s.x[0].tolist() == np.float32(obj["position"]["x"]).tolist()
    assert s.vy[0].tolist() == np.float32(obj["velocity"]["y"]).tolist()
    lanes = list(raw["tl_states"])
    assert s.tl_lane_id.tolist() == [int(k) for k in lanes]
    first = raw["tl_states"][lanes[0]]
    for t, name in zip(first["time_index"], first["state"], strict=True):
        assert s.tl_state[0, t] == SignalState[name.upper()]
    assert s.tl_stop_point[0, 0] == np.float32(first["x"][0])


@needs_data
def test_metadata_indices_goals_and_ids(scenes):
    raw = json.loads(WITH_METADATA.read_text())
    s = scenes[WITH_METADATA]
    meta = raw["metadata"]
    assert s.sdc_index == meta["sdc_track_index"]
    assert s.tracks_to_predict.tolist() == [p["track_index"] for p in meta["tracks_to_predict"]]
    ids = [o["id"] for o in raw["objects"]]
    assert s.agent_id.tolist() == ids
    assert s.objects_of_interest.tolist() == [ids.index(i) for i in meta["objects_of_interest"]
                                              if i in ids]
    goals = [[o["goalPosition"]["x"], o["goalPosition"]["y"]] for o in raw["objects"]]
    assert np.array_equal(s.goal, np.float32(goals))


@needs_data
def test_road_types_subtypes_and_closed_polygons(scenes):
    path = GPUDRIVE / "data_processed_debug_gpudrive_tfrecord-00004-of-00150_a5c442237e79e506.json"
    raw = json.loads(path.read_text())
    s = scenes[path]
    names = {t: t.name.lower() for t in RoadType}
    assert [names[RoadType(t)] for t in s.road_type] == [r["type"] for r in raw["roads"]]
    codes = {"road_line": {6: RoadLineSubtype.BROKEN_SINGLE_WHITE,
                           12: RoadLineSubtype.SOLID_DOUBLE_YELLOW},
             "road_edge": {15: RoadEdgeSubtype.BOUNDARY, 16: RoadEdgeSubtype.MEDIAN}}
    checked = 0
    for r, road in enumerate(raw["roads"]):
        want = codes.get(road["type"], {}).get(road.get("map_element_id"))
        if want is not None:
            assert s.road_subtype[r] == want
            checked += 1
        if road["type"] in ("crosswalk", "speed_bump", "driveway"):
            points = s.polyline(r)
            assert len(points) == len(road["geometry"]) + 1 and (points[0] == points[-1]).all()
    assert checked > 0


# ----------------------------------------------------------------------------- synthetic edits


def _doc() -> dict:
    return json.loads(WITH_METADATA.read_text())


@needs_data
def test_dropped_objects_shift_indices(tmp_path):
    doc = _doc()
    base = scenario_from_json(doc, WITH_METADATA)
    extra = dict(doc["objects"][0], type="other", id=-5)
    doc["objects"].insert(0, extra)
    doc["metadata"]["sdc_track_index"] += 1
    for p in doc["metadata"]["tracks_to_predict"]:
        p["track_index"] += 1
    s = scenario_from_json(doc, WITH_METADATA).validate()
    assert s.num_agents == base.num_agents and -5 not in s.agent_id
    assert s.sdc_index == base.sdc_index
    assert s.tracks_to_predict.tolist() == base.tracks_to_predict.tolist()
    assert s.objects_of_interest.tolist() == base.objects_of_interest.tolist()


@needs_data
def test_fill_value_goal_falls_back_to_last_valid_position():
    doc = _doc()
    doc["objects"][0]["goalPosition"] = {"x": -10000.0, "y": -10000.0}
    del doc["objects"][1]["goalPosition"]
    s = scenario_from_json(doc, WITH_METADATA)
    for a in (0, 1):
        last = np.flatnonzero(s.valid[a])[-1]
        assert s.goal[a].tolist() == [s.x[a, last], s.y[a, last]]


def _write(tmp_path: Path, text: str, name: str = "bad.json") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@needs_data
def test_not_json(tmp_path):
    path = _write(tmp_path, WITH_METADATA.read_text()[:5000])
    with pytest.raises(SourceError, match="not valid JSON") as info:
        read_json_file(path)
    assert str(path) in str(info.value)


@needs_data
@pytest.mark.parametrize("edit, fragment", [
    (lambda d: d.pop("objects"), "required key 'objects'"),
    (lambda d: d.pop("roads"), "required key 'roads'"),
    (lambda d: d["objects"][2].pop("valid"), "objects[2] lacks required keys ['valid']"),
    (lambda d: d["objects"][1]["heading"].pop(), "different lengths"),
    (lambda d: d["roads"][0].update(type="river"), "unknown type 'river'"),
    (lambda d: d["roads"][0].pop("geometry"), "malformed (KeyError"),
])
@needs_data
def test_missing_or_malformed_keys(tmp_path, edit, fragment):
    doc = _doc()
    edit(doc)
    path = _write(tmp_path, json.dumps(doc))
    with pytest.raises(SourceError) as info:
        read_json_file(path)
    message = str(info.value)
    assert fragment in message and str(path) in message


@needs_data
def test_non_finite_valid_state(tmp_path):
    doc = _doc()
    doc["objects"][0]["valid"][30] = True
    doc["objects"][0]["position"][30]["x"] = float("nan")
    path = _write(tmp_path, json.dumps(doc))  # json writes NaN, which json.loads reads back
    with pytest.raises(ScenarioError) as info:
        read_json_file(path)
    message = str(info.value)
    assert "non-finite x" in message and str(path) in message and "6d2a107f2e8390a" in message


@needs_data
def test_no_valid_agent(tmp_path):
    doc = _doc()
    for obj in doc["objects"]:
        obj["valid"] = [False] * len(obj["valid"])
    with pytest.raises(ScenarioError, match="no valid agent"):
        read_json_file(_write(tmp_path, json.dumps(doc)))


# ----------------------------------------------------------------------------- synthetic documents
# Run without ../shared/data.


def _tiny_old() -> dict:
    """An old-schema scene: degrees, dict-of-lists positions, a dropped object, a light."""
    car = {"position": {"x": [0.0, 1.0, 2.0], "y": [0.0, 0.0, 0.0]},
           "velocity": {"x": [10.0] * 3, "y": [0.0] * 3}, "heading": [0.0, 90.0, 270.0],
           "valid": [True, True, False], "width": 2.0, "length": 4.5, "type": "vehicle",
           "goalPosition": {"x": 50.0, "y": 5.0}}
    cone = dict(car, type="unset")
    walker = dict(car, type="pedestrian", heading=[-180.0, 180.0, 540.0],
                  goalPosition={"x": -10000.0, "y": -10000.0})
    road = {"geometry": [{"x": 0.0, "y": 0.0}, {"x": 1.0, "y": 0.0}, {"x": 1.0, "y": 1.0}],
            "type": "speed_bump"}
    lights = {"7": {"state": ["go", "arrow_caution"], "x": [1.0, 1.0], "y": [2.0, 2.0],
                    "time_index": [0, 2]}}
    return {"name": "x.json", "objects": [cone, car, walker], "roads": [road],
            "tl_states": lights}


def test_tiny_old_document_converts_by_every_rule():
    s = scenario_from_json(_tiny_old(), Path("some/tiny_scene.json")).validate()
    assert (s.scenario_id, s.source, s.sdc_index) == ("tiny_scene", "nocturne-json", -1)
    assert s.agent_type.tolist() == [AgentType.VEHICLE, AgentType.PEDESTRIAN]
    assert s.agent_id.tolist() == [1, 2]  # positions in `objects`, the dropped one included
    assert np.allclose(s.heading[0], [0.0, np.pi / 2, -np.pi / 2], atol=1e-6)
    assert np.allclose(np.abs(s.heading[1]), np.pi, atol=1e-6)
    assert s.x[0].tolist() == [0.0, 1.0, 2.0] and s.z.tolist() == [[0.0] * 3] * 2
    assert s.height.tolist() == [0.0, 0.0]
    # Car: its goalPosition; walker: fill value, so its last valid position.
    assert s.goal.tolist() == [[50.0, 5.0], [1.0, 0.0]]
    assert s.polyline(0)[:, :2].tolist() == [[0, 0], [1, 0], [1, 1], [0, 0]]
    assert s.road_type.tolist() == [RoadType.SPEED_BUMP]
    assert s.tl_lane_id.tolist() == [7]
    assert s.tl_state.tolist() == [[SignalState.GO, SignalState.UNKNOWN,
                                    SignalState.ARROW_CAUTION]]
    assert s.tl_stop_point.tolist() == [[1.0, 2.0, 0.0]]


def test_tiny_document_with_object_ids_keeps_radians():
    doc = _tiny_old()
    for i, obj in enumerate(doc["objects"]):
        obj.update(id=100 + i, heading=[0.0, 1.0, -1.0])
    doc["scenario_id"] = "abc"
    s = scenario_from_json(doc, Path("x.json"))
    assert (s.scenario_id, s.source) == ("abc", "gpudrive-json")
    assert s.agent_id.tolist() == [101, 102]
    assert np.allclose(s.heading[0], [0.0, 1.0, -1.0])


def test_tiny_document_bad_signal_name():
    doc = _tiny_old()
    doc["tl_states"]["7"]["state"][0] = "purple"
    with pytest.raises(SourceError, match="unknown state 'purple'"):
        scenario_from_json(doc, Path("x.json"))
