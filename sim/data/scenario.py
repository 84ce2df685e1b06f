"""The scenario data model: one logged traffic scene as a small set of flat numpy arrays.

Units: positions in metres in a world frame, headings in radians (counter-clockwise from +x),
velocities in m/s, times in seconds. Shapes use A = agents (tracks), T = steps,
P = road points, R = road polylines, L = traffic-light lanes.

Every importer and the procedural generator produce `Scenario` objects; the store writes and reads
them bit-exactly; the simulator batches them. `Scenario.validate()` is the single gatekeeper: a
scenario that passes it is safe for every downstream step.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from enum import IntEnum

import numpy as np

from sim.errors import ScenarioError

STEPS_WOMD = 91
DT_S = 0.1
CURRENT_TIME_INDEX = 10
# The splits a scenario is assigned to, in the order a store lists them.
SPLITS = ("train", "val", "test")


class AgentType(IntEnum):
    """Agent (track) types kept at import; WOMD codes. Other types are dropped."""

    VEHICLE = 1
    PEDESTRIAN = 2
    CYCLIST = 3


class RoadType(IntEnum):
    """Road-graph polyline types. The first three are the observation's road classes."""

    LANE = 0
    ROAD_LINE = 1
    ROAD_EDGE = 2
    CROSSWALK = 3
    STOP_SIGN = 4
    SPEED_BUMP = 5
    DRIVEWAY = 6


class LaneSubtype(IntEnum):
    """WOMD `LaneCenter.LaneType`."""

    UNDEFINED = 0
    FREEWAY = 1
    SURFACE_STREET = 2
    BIKE_LANE = 3


class RoadLineSubtype(IntEnum):
    """WOMD `RoadLine.RoadLineType`."""

    UNKNOWN = 0
    BROKEN_SINGLE_WHITE = 1
    SOLID_SINGLE_WHITE = 2
    SOLID_DOUBLE_WHITE = 3
    BROKEN_SINGLE_YELLOW = 4
    BROKEN_DOUBLE_YELLOW = 5
    SOLID_SINGLE_YELLOW = 6
    SOLID_DOUBLE_YELLOW = 7
    PASSING_DOUBLE_YELLOW = 8


class RoadEdgeSubtype(IntEnum):
    """WOMD `RoadEdge.RoadEdgeType`."""

    UNKNOWN = 0
    BOUNDARY = 1
    MEDIAN = 2


class SignalState(IntEnum):
    """WOMD `TrafficSignalLaneState.State`; UNKNOWN also marks a lane absent at a step."""

    UNKNOWN = 0
    ARROW_STOP = 1
    ARROW_CAUTION = 2
    ARROW_GO = 3
    STOP = 4
    CAUTION = 5
    GO = 6
    FLASHING_STOP = 7
    FLASHING_CAUTION = 8


def _f32(shape: tuple[int, ...]) -> np.ndarray:
    return np.zeros(shape, np.float32)


@dataclass(eq=False)
class Scenario:
    """One logged scene. Arrays are owned by the scenario; treat them as read-only.

    Tracks (per agent a, step t):
      x, y, z        float32 [A, T]  centre position, m (world frame)
      heading        float32 [A, T]  yaw, rad, counter-clockwise from +x, in [-pi, pi]
      vx, vy         float32 [A, T]  velocity, m/s (world frame)
      valid          bool    [A, T]  whether the state at (a, t) was observed
      length, width, height float32 [A]  box size, m (length along heading)
      agent_type     int8    [A]     `AgentType`
      agent_id       int64   [A]     the source's track id
      goal           float32 [A, 2]  goal position, m (default: last valid position)
    Scene:
      sdc_index              int      index of the self-driving car in [0, A), or -1 if none
      sdc_stand_in           bool     the SDC is a stand-in ego chosen at import for a scene
                                      whose source flags none (`sim.data.stand_in`)
      tracks_to_predict      int32 [K] agent indices
      objects_of_interest    int32 [J] agent indices
      current_time_index     int      index of "now" in the log (10 for WOMD)
      dt_s                   float    time between steps, s (0.1)
    Road graph (R polylines of flat points; polyline r is points[offsets[r]:offsets[r+1]]):
      road_points    float32 [P, 3]  x, y, z, m
      road_offsets   int32   [R + 1] with road_offsets[0] == 0 and road_offsets[-1] == P
      road_type      int8    [R]     `RoadType`
      road_subtype   int8    [R]     WOMD sub-type code of that type (lane / line / edge type)
      road_id        int64   [R]     the source's map feature id (traffic lights refer to lanes)
    Traffic lights (L controlled lanes):
      tl_lane_id     int64   [L]     map feature id of the controlled lane
      tl_state       int8    [L, T]  `SignalState` per step (UNKNOWN where not reported)
      tl_stop_point  float32 [L, 3]  stop point, m
    """

    scenario_id: str
    source: str
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    heading: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    valid: np.ndarray
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    agent_type: np.ndarray
    agent_id: np.ndarray
    goal: np.ndarray
    sdc_index: int = -1
    sdc_stand_in: bool = False
    tracks_to_predict: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    objects_of_interest: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    current_time_index: int = CURRENT_TIME_INDEX
    dt_s: float = DT_S
    road_points: np.ndarray = field(default_factory=lambda: _f32((0, 3)))
    road_offsets: np.ndarray = field(default_factory=lambda: np.zeros(1, np.int32))
    road_type: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    road_subtype: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    road_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    tl_lane_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    tl_state: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.int8))
    tl_stop_point: np.ndarray = field(default_factory=lambda: _f32((0, 3)))

    def __post_init__(self) -> None:
        # The empty default cannot know T; give it the track's step count.
        if self.tl_state.size == 0 and self.tl_lane_id.size == 0 and self.x.ndim == 2:
            self.tl_state = np.zeros((0, self.x.shape[1]), np.int8)

    @property
    def sdc_source(self) -> str:
        """Where the SDC comes from: 'logged' (the source flags it), 'stand-in' (chosen at
        import by `sim.data.stand_in`'s rule) or 'none'."""
        if self.sdc_index < 0:
            return "none"
        return "stand-in" if self.sdc_stand_in else "logged"

    @property
    def num_agents(self) -> int:
        return int(self.x.shape[0])

    @property
    def num_steps(self) -> int:
        return int(self.x.shape[1])

    @property
    def num_roads(self) -> int:
        return int(self.road_type.shape[0])

    def polyline(self, r: int) -> np.ndarray:
        """Points [n, 3] of road polyline r."""
        return self.road_points[self.road_offsets[r] : self.road_offsets[r + 1]]

    def roads_of_type(self, road_type: RoadType) -> list[np.ndarray]:
        """Every polyline of one type, each [n, 3]."""
        return [self.polyline(r) for r in np.flatnonzero(self.road_type == road_type)]

    def count_agents(self, agent_type: AgentType) -> int:
        return int(np.sum(self.agent_type == agent_type))

    def count_roads(self, road_type: RoadType) -> int:
        return int(np.sum(self.road_type == road_type))

    def validate(self) -> Scenario:
        """Check shapes, dtypes, finiteness and indices; raise `ScenarioError` naming the scene."""
        for spec in _ARRAY_SPECS:
            _check_array(self, *spec)
        _check_consistency(self)
        return self

    def equals(self, other: Scenario) -> bool:
        """Bit-exact equality of every field (NaN payloads included)."""
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray):
                if a.dtype != b.dtype or a.shape != b.shape:
                    return False
                if a.tobytes() != b.tobytes():
                    return False
            elif a != b:
                return False
        return True


def last_valid_positions(x: np.ndarray, y: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Goal positions [A, 2]: each agent's last valid (x, y); zeros for a never-valid agent."""
    steps = valid.shape[1]
    last = steps - 1 - np.argmax(valid[:, ::-1], axis=1)
    rows = np.arange(valid.shape[0])
    goal = np.stack([x[rows, last], y[rows, last]], axis=1).astype(np.float32)
    goal[~valid.any(axis=1)] = 0.0
    return goal


# (name, dtype, shape spelled with the symbols A, T, P, R, R1, L, K, J and literal ints)
_ARRAY_SPECS: list[tuple[str, type, tuple]] = [
    ("x", np.float32, ("A", "T")),
    ("y", np.float32, ("A", "T")),
    ("z", np.float32, ("A", "T")),
    ("heading", np.float32, ("A", "T")),
    ("vx", np.float32, ("A", "T")),
    ("vy", np.float32, ("A", "T")),
    ("valid", np.bool_, ("A", "T")),
    ("length", np.float32, ("A",)),
    ("width", np.float32, ("A",)),
    ("height", np.float32, ("A",)),
    ("agent_type", np.int8, ("A",)),
    ("agent_id", np.int64, ("A",)),
    ("goal", np.float32, ("A", 2)),
    ("tracks_to_predict", np.int32, ("K",)),
    ("objects_of_interest", np.int32, ("J",)),
    ("road_points", np.float32, ("P", 3)),
    ("road_offsets", np.int32, ("R1",)),
    ("road_type", np.int8, ("R",)),
    ("road_subtype", np.int8, ("R",)),
    ("road_id", np.int64, ("R",)),
    ("tl_lane_id", np.int64, ("L",)),
    ("tl_state", np.int8, ("L", "T")),
    ("tl_stop_point", np.float32, ("L", 3)),
]


def _fail(scenario: Scenario, message: str) -> None:
    raise ScenarioError(f"scenario {scenario.scenario_id!r}: {message}")


def _dims(s: Scenario) -> dict[str, int]:
    return {
        "A": s.x.shape[0] if s.x.ndim == 2 else -1,
        "T": s.x.shape[1] if s.x.ndim == 2 else -1,
        "P": s.road_points.shape[0] if s.road_points.ndim == 2 else -1,
        "R": s.road_type.shape[0] if s.road_type.ndim == 1 else -1,
        "R1": s.road_type.shape[0] + 1 if s.road_type.ndim == 1 else -1,
        "L": s.tl_lane_id.shape[0] if s.tl_lane_id.ndim == 1 else -1,
    }


def _check_array(s: Scenario, name: str, dtype: type, shape: tuple) -> None:
    value = getattr(s, name)
    if not isinstance(value, np.ndarray):
        _fail(s, f"{name} must be a numpy array, got {type(value).__name__}")
    if value.dtype != dtype:
        _fail(s, f"{name} must have dtype {np.dtype(dtype).name}, got {value.dtype.name}")
    if value.ndim != len(shape):
        _fail(s, f"{name} has shape {value.shape}, expected {shape}")
    dims = _dims(s)
    # Symbols missing from `dims` (K, J) are free lengths.
    expected = tuple(
        d if isinstance(d, int) else dims.get(d, n) for d, n in zip(shape, value.shape, strict=True)
    )
    if value.shape != expected:
        _fail(s, f"{name} has shape {value.shape}, expected {shape} = {expected}")


def _check_consistency(s: Scenario) -> None:
    if not s.scenario_id:
        _fail(s, "empty scenario id")
    if s.num_agents == 0 or not s.valid.any():
        _fail(s, "no valid agent")
    if s.num_steps < 1:
        _fail(s, "no steps")
    for name in ("x", "y", "z", "heading", "vx", "vy"):
        values = getattr(s, name)[s.valid]
        if not np.isfinite(values).all():
            a, t = np.argwhere(s.valid & ~np.isfinite(getattr(s, name)))[0]
            _fail(s, f"non-finite {name} at agent {a} step {t} of a valid state")
    sizes = np.stack([s.length, s.width, s.height])
    if not (np.isfinite(sizes).all() and (sizes >= 0).all()):
        _fail(s, "agent sizes must be finite and non-negative")
    if not np.isfinite(s.goal).all():
        _fail(s, "non-finite goal")
    if not np.isin(s.agent_type, [t.value for t in AgentType]).all():
        _fail(s, f"agent_type outside {[t.value for t in AgentType]}")
    if not -1 <= s.sdc_index < s.num_agents:
        _fail(s, f"sdc_index {s.sdc_index} outside [-1, {s.num_agents})")
    for name in ("tracks_to_predict", "objects_of_interest"):
        idx = getattr(s, name)
        if idx.size and (idx.min() < 0 or idx.max() >= s.num_agents):
            _fail(s, f"{name} indexes outside [0, {s.num_agents})")
    _check_roads(s)
    if not (s.dt_s > 0 and 0 <= s.current_time_index < s.num_steps):
        _fail(s, f"bad timing: dt_s={s.dt_s}, current_time_index={s.current_time_index}")


def _check_roads(s: Scenario) -> None:
    off = s.road_offsets
    if off[0] != 0 or off[-1] != s.road_points.shape[0] or (np.diff(off) < 1).any():
        _fail(s, "road_offsets must start at 0, end at the point count and grow by >= 1")
    if not np.isfinite(s.road_points).all():
        _fail(s, "non-finite road points")
    if not np.isin(s.road_type, [t.value for t in RoadType]).all():
        _fail(s, f"road_type outside {[t.value for t in RoadType]}")
    if not np.isin(s.tl_state, [t.value for t in SignalState]).all():
        _fail(s, "tl_state outside the WOMD signal states")
