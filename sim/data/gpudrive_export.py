"""Scenarios -> GPUDrive JSON (the newer schema that GPUDrive and PufferDrive read).

The inverse of `sim.data.gpudrive_json` for the keys it reads: `scenario_id`, `name`, per object
`position` [{x, y, z}], `velocity` [{x, y}], `heading` (radians), `valid`, `width`, `length`,
`height`, `type`, `id`, `goalPosition` (its z: the last valid step's), `mark_as_expert` (false:
GPUDrive's flag for agents it must not control); per road `geometry` [{x, y, z}], `type`,
`map_element_id` (the roadgraph code the importer turns back into the sub-type), `id`;
`tl_states` {lane id: {state, x, y, z, time_index}} with every step; `metadata`
{sdc_track_index, tracks_to_predict [{track_index, difficulty}], objects_of_interest (agent
ids)}. The store keeps no WOMD difficulty: it is written
as 0. Values at invalid steps are written as stored, except non-finite ones (strict JSON has no
NaN), which become GPUDrive's fill value -10000; they are never used. JSON has no time step or
current time index: the importer assumes 0.1 s and step 10 (WOMD's), which every store holds.

`export_store` writes one `<scenario id>.json` per scene into a new directory, atomically (a
hidden temporary directory renamed into place when complete), with a marker file
`EXPORT_MARKER` (no `.json` suffix, so readers globbing `*.json` skip it). `--overwrite`
replaces only a directory holding that marker (or an empty one): never a source tree of JSON
files that the store was imported from.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import uuid
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sim.data.gpudrive_json import GOAL_FILL
from sim.data.scenario import AgentType, RoadType, Scenario, SignalState
from sim.data.store import ScenarioStore, replace_directory
from sim.errors import SpicedError

_TYPE_NAMES = {AgentType.VEHICLE: "vehicle", AgentType.PEDESTRIAN: "pedestrian",
               AgentType.CYCLIST: "cyclist"}
_ROAD_NAMES = {RoadType.LANE: "lane", RoadType.ROAD_LINE: "road_line",
               RoadType.ROAD_EDGE: "road_edge", RoadType.CROSSWALK: "crosswalk",
               RoadType.STOP_SIGN: "stop_sign", RoadType.SPEED_BUMP: "speed_bump",
               RoadType.DRIVEWAY: "driveway"}
# GPUDrive's roadgraph codes (WOMD tf.Example numbering): the first code of each road type,
# plus the sub-type for lanes, road lines and road edges.
_CODE_BASE = {RoadType.LANE: 0, RoadType.ROAD_LINE: 5, RoadType.ROAD_EDGE: 14,
              RoadType.STOP_SIGN: 17, RoadType.CROSSWALK: 18, RoadType.SPEED_BUMP: 19,
              RoadType.DRIVEWAY: 20}
_SUBTYPED = (RoadType.LANE, RoadType.ROAD_LINE, RoadType.ROAD_EDGE)
_SIGNAL_NAMES = {s.value: s.name.lower() for s in SignalState}
EXPORT_MARKER = ".spiced-export"


def _points(xs: np.ndarray, ys: np.ndarray, zs: np.ndarray | None = None) -> list[dict]:
    if zs is None:
        return [{"x": x, "y": y} for x, y in zip(xs.tolist(), ys.tolist(), strict=True)]
    return [{"x": x, "y": y, "z": z}
            for x, y, z in zip(xs.tolist(), ys.tolist(), zs.tolist(), strict=True)]


def _tracks(s: Scenario) -> dict[str, np.ndarray]:
    """Per-step arrays with non-finite values (only at invalid steps: `validate`) filled."""
    return {k: np.where(np.isfinite(v := getattr(s, k)), v, np.float32(GOAL_FILL))
            for k in ("x", "y", "z", "heading", "vx", "vy")}


def _objects(s: Scenario) -> list[dict]:
    out, t = [], _tracks(s)
    # The store keeps a 2-D goal; GPUDrive's files give it a z: the agent's last valid one.
    last = s.num_steps - 1 - np.argmax(s.valid[:, ::-1], axis=1)
    goal_z = t["z"][np.arange(s.num_agents), last]
    for a in range(s.num_agents):
        out.append({
            "position": _points(t["x"][a], t["y"][a], t["z"][a]),
            "width": float(s.width[a]), "length": float(s.length[a]),
            "height": float(s.height[a]),
            "heading": t["heading"][a].tolist(),
            "velocity": _points(t["vx"][a], t["vy"][a]),
            "valid": s.valid[a].tolist(),
            "goalPosition": {"x": float(s.goal[a, 0]), "y": float(s.goal[a, 1]),
                             "z": float(goal_z[a])},
            "type": _TYPE_NAMES[AgentType(int(s.agent_type[a]))],
            "id": int(s.agent_id[a]),
            "mark_as_expert": False,
        })
    return out


def _roads(s: Scenario) -> list[dict]:
    out = []
    for r in range(s.num_roads):
        road_type = RoadType(int(s.road_type[r]))
        p = s.polyline(r)
        code = _CODE_BASE[road_type] + (int(s.road_subtype[r]) if road_type in _SUBTYPED else 0)
        out.append({"geometry": _points(p[:, 0], p[:, 1], p[:, 2]),
                    "type": _ROAD_NAMES[road_type], "map_element_id": code,
                    "id": int(s.road_id[r])})
    return out


def _traffic_lights(s: Scenario) -> dict:
    steps = list(range(s.num_steps))
    out = {}
    for row, lane in enumerate(s.tl_lane_id.tolist()):
        x, y, z = (float(v) for v in s.tl_stop_point[row])
        out[str(lane)] = {"state": [_SIGNAL_NAMES[int(v)] for v in s.tl_state[row]],
                          "x": [x] * len(steps), "y": [y] * len(steps), "z": [z] * len(steps),
                          "time_index": steps}
    return out


def scenario_to_json(s: Scenario, name: str = "") -> dict:
    """One scenario as a GPUDrive JSON document (see the module docstring)."""
    return {
        "name": name or f"{s.scenario_id}.json",
        "scenario_id": s.scenario_id,
        "objects": _objects(s),
        "roads": _roads(s),
        "tl_states": _traffic_lights(s),
        "metadata": {
            "sdc_track_index": int(s.sdc_index),
            "tracks_to_predict": [{"track_index": int(i), "difficulty": 0}
                                  for i in s.tracks_to_predict.tolist()],
            "objects_of_interest": [int(s.agent_id[i]) for i in s.objects_of_interest.tolist()],
        },
    }


def file_name(scenario_id: str, taken: set[str]) -> str:
    """`<id>.json` with characters other than letters, digits, `.`, `_`, `-` replaced by `_`;
    a name already taken gets `-2`, `-3`, ... before the extension."""
    stem = re.sub(r"[^A-Za-z0-9._-]", "_", scenario_id).lstrip(".") or "scenario"
    name, k = f"{stem}.json", 1
    while name in taken:
        k += 1
        name = f"{stem}-{k}.json"
    taken.add(name)
    return name


def export_store(store_path: str | Path, out: str | Path, *, split: str | None = None,
                 limit: int | None = None, overwrite: bool = False,
                 on_progress: Callable[[int, int], None] | None = None) -> dict:
    """Write the store's scenes (of `split`, the first `limit`) as GPUDrive JSON files into the
    new directory `out`; -> {"out", "files", "scenarios"}. With `overwrite`, an existing `out`
    is replaced only if an earlier export wrote it (its `EXPORT_MARKER`) or it is empty."""
    store, out = ScenarioStore(store_path), Path(out)
    _check_out(out, overwrite)
    ids = store.ids(split)[:limit] if limit else store.ids(split)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        taken: set[str] = set()
        for start in range(0, len(ids), 64):
            for s in store.read(ids[start:start + 64]):
                name = file_name(s.scenario_id, taken)
                text = json.dumps(scenario_to_json(s, name), allow_nan=False)
                (tmp / name).write_text(text)
            if on_progress is not None:
                on_progress(min(start + 64, len(ids)), len(ids))
        (tmp / EXPORT_MARKER).write_text(json.dumps(
            {"format": "gpudrive-json", "store": str(store.path.resolve()),
             "scenarios": len(ids)}) + "\n")
        replace_directory(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"out": str(out), "files": len(taken), "scenarios": len(ids)}


def _check_out(out: Path, overwrite: bool) -> None:
    if not out.exists():
        if not out.parent.is_dir():
            raise SpicedError(f"parent directory {out.parent} of {out} does not exist")
        return
    if not overwrite:
        raise SpicedError(f"{out} exists (pass --overwrite to replace it)")
    if not out.is_dir() or not ((out / EXPORT_MARKER).is_file() or not any(out.iterdir())):
        raise SpicedError(f"{out} is not a GPUDrive JSON export written by spiced (no "
                          f"{EXPORT_MARKER} marker); refusing to replace it")
