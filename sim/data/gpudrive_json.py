"""GPUDrive / Nocturne JSON importer: one JSON scene file into `sim.data.scenario.Scenario`.

Schema generations:
- new ("gpudrive-json"): a `scenario_id` key, optional `metadata` {sdc_track_index,
  tracks_to_predict, objects_of_interest};
- old ("nocturne-json"): no scenario id (the file stem is used: stable for a given file name),
  no SDC (-1).
The `source` of each scenario names its generation. Heading units do NOT follow that split: on
the real files, headings are radians exactly when the objects carry `id` / `mark_as_expert`
(GPUDrive's current converter); files without them, including some with a `scenario_id`, store
DEGREES (|heading| up to ~800). So headings are read as degrees unless the objects carry ids and
no valid heading exceeds 2 pi; degrees are converted to radians. Every heading is wrapped to
[-pi, pi). Objects without `id` get their position in `objects` as id.

Per object: `position` is a list of {x, y[, z]} per step; one old file stores it as
{x: [...], y: [...]} instead, which is read the same way (as is `velocity`). Missing z and
`height` are stored as 0. `valid` decides which steps are real; the values at invalid steps are
stored as given (fill values such as -10000) and never used.

Goal: `goalPosition` when present, finite and not the -10000 fill value; otherwise the agent's
last valid position.

Track-index mapping: objects whose `type` is not vehicle / pedestrian / cyclist are dropped, so
agent a is source object `kept[a]`; `metadata.sdc_track_index` and `tracks_to_predict` (object
indices) are remapped, references to dropped objects removed; `objects_of_interest` (object ids)
is mapped id -> agent index.

Roads: `type` strings map to `RoadType`; `map_element_id` is GPUDrive's roadgraph code (the
WOMD tf.Example numbering: lanes 0-3, road lines 5-13, road edges 14-16, then stop sign,
crosswalk, speed bump, driveway) and is turned back into the WOMD sub-type of that type.
Crosswalk, speed-bump and driveway polygons are closed (first point repeated at the end).

Traffic lights (`tl_states`): {lane id: {state: [names], x, y[, z]: [stop point], time_index:
[steps]}} -> one row per lane in key order; states at unreported steps are UNKNOWN.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from sim.data.scenario import (
    CURRENT_TIME_INDEX,
    DT_S,
    AgentType,
    RoadType,
    Scenario,
    SignalState,
    last_valid_positions,
)
from sim.errors import ScenarioError, SourceError
from sim.geometry import wrap_angle

SOURCE_NEW = "gpudrive-json"
SOURCE_OLD = "nocturne-json"
GOAL_FILL = -10000.0

_AGENT_TYPES = {"vehicle": AgentType.VEHICLE, "pedestrian": AgentType.PEDESTRIAN,
                "cyclist": AgentType.CYCLIST}
_ROAD_TYPES = {"lane": RoadType.LANE, "road_line": RoadType.ROAD_LINE,
               "road_edge": RoadType.ROAD_EDGE, "crosswalk": RoadType.CROSSWALK,
               "stop_sign": RoadType.STOP_SIGN, "speed_bump": RoadType.SPEED_BUMP,
               "driveway": RoadType.DRIVEWAY}
_POLYGON_TYPES = (RoadType.CROSSWALK, RoadType.SPEED_BUMP, RoadType.DRIVEWAY)
# First roadgraph code of each sub-typed road type, and how many sub-types it has.
_SUBTYPE_BASE = {RoadType.LANE: (0, 4), RoadType.ROAD_LINE: (5, 9), RoadType.ROAD_EDGE: (14, 3)}
_SIGNALS = {s.name.lower(): s.value for s in SignalState}
_OBJECT_KEYS = ("position", "velocity", "heading", "valid", "width", "length", "type")


def read_json_file(path: str | Path) -> Scenario:
    """Read, convert and validate one JSON scene; `SourceError`/`ScenarioError` name the file."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise SourceError(f"{path}: cannot read ({exc.strerror})") from exc
    try:
        doc = json.loads(text)
    except (ValueError, UnicodeDecodeError) as exc:
        raise SourceError(f"{path}: not valid JSON ({exc})") from exc
    scenario = scenario_from_json(doc, path)
    try:
        return scenario.validate()
    except ScenarioError as exc:
        raise ScenarioError(f"{path}: {exc}") from exc


def is_new_schema(doc: dict) -> bool:
    return "scenario_id" in doc


def scenario_from_json(doc: object, path: str | Path) -> Scenario:
    """Convert a parsed JSON document (not yet validated: call `Scenario.validate()`).

    `path` names the scene in errors and, for old-schema files, gives the scenario id.
    """
    path = Path(path)
    if not isinstance(doc, dict):
        raise SourceError(f"{path}: top level is {type(doc).__name__}, expected an object")
    for key in ("objects", "roads"):
        if not isinstance(doc.get(key), list):
            raise SourceError(f"{path}: missing or non-list required key {key!r}")
    new = is_new_schema(doc)
    scenario_id = str(doc["scenario_id"]) if new else path.stem
    where = f"{path}: scenario {scenario_id!r}"
    try:
        tracks = _tracks(doc, where)
        roads = _roads(doc["roads"], where)
        lights = _traffic_lights(doc.get("tl_states") or {}, tracks["x"].shape[1], where)
    except (KeyError, TypeError, ValueError) as exc:
        raise SourceError(f"{where}: malformed ({type(exc).__name__}: {exc})") from exc
    # JSON carries no time index: WOMD's "now" (step 10), or the last step of a shorter scene.
    now = max(0, min(CURRENT_TIME_INDEX, tracks["x"].shape[1] - 1))
    return Scenario(scenario_id=scenario_id, source=SOURCE_NEW if new else SOURCE_OLD,
                    **tracks, current_time_index=now, dt_s=DT_S, **roads, **lights)


# ----------------------------------------------------------------------------- tracks


def _series(value: object) -> tuple[list, list, list | None]:
    """x, y, z lists from [{x, y[, z]}, ...] or {x: [...], y: [...][, z: [...]]}."""
    if isinstance(value, dict):
        return list(value["x"]), list(value["y"]), (list(value["z"]) if "z" in value else None)
    xs = [p["x"] for p in value]
    ys = [p["y"] for p in value]
    zs = [p["z"] for p in value] if value and "z" in value[0] else None
    return xs, ys, zs


def _object_arrays(obj: dict, index: int, where: str) -> dict[str, np.ndarray]:
    missing = [k for k in _OBJECT_KEYS if k not in obj]
    if missing:
        raise SourceError(f"{where}: objects[{index}] lacks required keys {missing}")
    x, y, z = _series(obj["position"])
    vx, vy, _ = _series(obj["velocity"])
    columns = {"x": x, "y": y, "z": z if z is not None else [0.0] * len(x), "vx": vx, "vy": vy,
               "heading": list(obj["heading"]), "valid": list(obj["valid"])}
    lengths = {k: len(v) for k, v in columns.items()}
    if len(set(lengths.values())) != 1:
        raise SourceError(f"{where}: objects[{index}] has per-step lists of different lengths "
                          f"{lengths}")
    arrays = {k: np.array(v, np.float64) for k, v in columns.items() if k != "valid"}
    arrays["valid"] = np.array(columns["valid"], np.bool_)
    return arrays


def _tracks(doc: dict, where: str) -> dict[str, object]:
    objects = doc["objects"]
    for i, o in enumerate(objects):
        if not isinstance(o, dict):
            raise SourceError(f"{where}: objects[{i}] is {type(o).__name__}, expected an object")
    kept = [i for i, o in enumerate(objects) if o.get("type") in _AGENT_TYPES]
    per_object = [_object_arrays(objects[i], i, where) for i in kept]
    steps = {a["valid"].size for a in per_object}
    if len(steps) > 1:
        raise SourceError(f"{where}: objects have different step counts {sorted(steps)}")
    num_steps = steps.pop() if steps else 0
    stacked = {k: np.stack([a[k] for a in per_object]) if per_object
               else np.zeros((0, num_steps), np.bool_ if k == "valid" else np.float64)
               for k in ("x", "y", "z", "heading", "vx", "vy", "valid")}
    heading = stacked.pop("heading")
    if _headings_in_degrees(objects, kept, heading, stacked["valid"]):
        heading = np.radians(heading)
    tracks = {k: v.astype(np.float32) if k != "valid" else v for k, v in stacked.items()}
    tracks["heading"] = wrap_angle(heading).astype(np.float32)
    sizes = {k: np.array([float(objects[i].get(k, 0.0)) for i in kept], np.float32)
             for k in ("length", "width", "height")}
    ids = np.array([objects[i].get("id", i) for i in kept], np.int64)
    goal = _goals([objects[i] for i in kept], tracks["x"], tracks["y"], tracks["valid"])
    return {**tracks, **sizes,
            "agent_type": np.array([_AGENT_TYPES[objects[i]["type"]] for i in kept], np.int8),
            "agent_id": ids, "goal": goal,
            **_metadata(doc.get("metadata") or {}, kept, len(objects), ids)}


def _headings_in_degrees(objects: list, kept: list[int], heading: np.ndarray,
                         valid: np.ndarray) -> bool:
    with_ids = any("id" in objects[i] or "mark_as_expert" in objects[i] for i in kept)
    beyond_radians = bool(heading.size) and bool((np.abs(heading[valid]) > 2 * np.pi + 1e-3).any())
    return not with_ids or beyond_radians


def _goals(objects: list[dict], x: np.ndarray, y: np.ndarray, valid: np.ndarray) -> np.ndarray:
    goal = last_valid_positions(x, y, valid)
    for a, obj in enumerate(objects):
        g = obj.get("goalPosition")
        if not isinstance(g, dict):
            continue
        gx, gy = g.get("x"), g.get("y")
        if (isinstance(gx, int | float) and isinstance(gy, int | float)
                and math.isfinite(gx) and math.isfinite(gy) and GOAL_FILL not in (gx, gy)):
            goal[a] = (gx, gy)
    return goal


def _metadata(meta: dict, kept: list[int], num_objects: int, ids: np.ndarray) -> dict:
    remap = np.full(num_objects, -1, np.int64)
    remap[kept] = np.arange(len(kept))
    sdc = meta.get("sdc_track_index")
    sdc_index = int(remap[sdc]) if isinstance(sdc, int) and 0 <= sdc < num_objects else -1
    predict = [p["track_index"] for p in meta.get("tracks_to_predict", [])
               if 0 <= p["track_index"] < num_objects]
    predict_idx = remap[np.array(predict, np.int64)] if predict else np.zeros(0, np.int64)
    position = {int(a): i for i, a in enumerate(ids)}
    interest = [position[t] for t in meta.get("objects_of_interest", []) if t in position]
    return {"sdc_index": sdc_index,
            "tracks_to_predict": predict_idx[predict_idx >= 0].astype(np.int32),
            "objects_of_interest": np.array(interest, np.int32)}


# ----------------------------------------------------------------------------- roads


def _subtype(road_type: RoadType, code: object) -> int:
    base, count = _SUBTYPE_BASE.get(road_type, (0, 0))
    if isinstance(code, int) and base <= code < base + count:
        return code - base
    return 0


def _roads(roads: list, where: str) -> dict[str, np.ndarray]:
    points: list[tuple[float, float, float]] = []
    offsets, types, subtypes, ids = [0], [], [], []
    for r, road in enumerate(roads):
        road_type = _ROAD_TYPES.get(road.get("type"))
        if road_type is None:
            raise SourceError(f"{where}: roads[{r}] has unknown type {road.get('type')!r}")
        xyz = [(p["x"], p["y"], p.get("z", 0.0)) for p in road["geometry"]]
        if not xyz:
            continue
        if road_type in _POLYGON_TYPES and len(xyz) > 1 and xyz[0] != xyz[-1]:
            xyz.append(xyz[0])
        points.extend(xyz)
        offsets.append(len(points))
        types.append(road_type)
        subtypes.append(_subtype(road_type, road.get("map_element_id")))
        ids.append(road.get("id", r))
    return {"road_points": np.array(points, np.float32).reshape(-1, 3),
            "road_offsets": np.array(offsets, np.int32),
            "road_type": np.array(types, np.int8),
            "road_subtype": np.array(subtypes, np.int8),
            "road_id": np.array(ids, np.int64)}


# ----------------------------------------------------------------------------- traffic lights


def _traffic_lights(tl_states: dict, steps: int, where: str) -> dict[str, np.ndarray]:
    lanes = list(tl_states)
    tl_state = np.zeros((len(lanes), steps), np.int8)
    stop = np.zeros((len(lanes), 3), np.float32)
    for row, lane in enumerate(lanes):
        entry = tl_states[lane]
        names, times = entry["state"], entry.get("time_index", range(len(entry["state"])))
        for name, t in zip(names, times, strict=True):
            if name not in _SIGNALS:
                raise SourceError(f"{where}: traffic light {lane}: unknown state {name!r}")
            if not 0 <= t < steps:
                raise SourceError(f"{where}: traffic light {lane}: time_index {t} outside "
                                  f"[0, {steps})")
            tl_state[row, t] = _SIGNALS[name]
        if entry.get("x"):
            zs = entry.get("z") or [0.0]
            stop[row] = (entry["x"][0], entry["y"][0], zs[0])
    return {"tl_lane_id": np.array([int(lane) for lane in lanes], np.int64),
            "tl_state": tl_state, "tl_stop_point": stop}
