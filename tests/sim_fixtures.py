"""Small hand-built scenarios for simulator tests (no generator or real data needed)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.data.scenario import AgentType, RoadType, Scenario, last_valid_positions
from sim.data.store import write_store

DT_S = 0.1


@dataclass
class Track:
    """One agent's log: arrays [T]; velocity defaults to finite differences of position."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    valid: np.ndarray
    length: float = 4.5
    width: float = 1.8
    agent_type: int = AgentType.VEHICLE
    vx: np.ndarray | None = None
    vy: np.ndarray | None = None


def straight_track(x0: float, y0: float, heading: float, speed: float, steps: int = 91,
                   accel: float = 0.0, yaw_rate: float = 0.0, **kw) -> Track:
    """A track moving along its heading with constant acceleration and yaw rate."""
    x, y, h = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    vx, vy = np.zeros(steps), np.zeros(steps)
    px, py, ph, v = x0, y0, heading, speed
    for t in range(steps):
        x[t], y[t], h[t] = px, py, ph
        vx[t], vy[t] = v * np.cos(ph), v * np.sin(ph)
        px += v * np.cos(ph) * DT_S
        py += v * np.sin(ph) * DT_S
        ph = (ph + yaw_rate * DT_S + np.pi) % (2 * np.pi) - np.pi
        v = max(0.0, v + accel * DT_S)
    return Track(x, y, h, np.ones(steps, bool), vx=vx, vy=vy, **kw)


def make_scenario(tracks: list[Track], roads: list[tuple[int, np.ndarray]] | None = None,
                  sdc_index: int = 0, scenario_id: str = "fixture",
                  goals: np.ndarray | None = None) -> Scenario:
    """A valid Scenario from tracks and (road type, points [n, 2]) polylines."""
    roads = roads or []
    def f32(name: str) -> np.ndarray:
        return np.stack([getattr(t, name) for t in tracks]).astype(np.float32)

    x, y = f32("x"), f32("y")
    valid = np.stack([t.valid for t in tracks]).astype(bool)
    vx = np.stack([t.vx if t.vx is not None else np.gradient(t.x) / DT_S for t in tracks])
    vy = np.stack([t.vy if t.vy is not None else np.gradient(t.y) / DT_S for t in tracks])
    a = len(tracks)
    pts = [np.column_stack([p, np.zeros(len(p))]) for _, p in roads]
    offsets = np.zeros(len(roads) + 1, np.int32)
    offsets[1:] = np.cumsum([len(p) for p in pts])
    heading = f32("heading")
    for arr in (x, y, heading):
        arr[~valid] = -10000.0  # fill values where invalid, as in real data
    return Scenario(
        scenario_id=scenario_id, source="fixture", x=x, y=y,
        z=np.zeros_like(x), heading=heading, vx=vx.astype(np.float32), vy=vy.astype(np.float32),
        valid=valid,
        length=np.array([t.length for t in tracks], np.float32),
        width=np.array([t.width for t in tracks], np.float32),
        height=np.full(a, 1.5, np.float32),
        agent_type=np.array([t.agent_type for t in tracks], np.int8),
        agent_id=np.arange(a, dtype=np.int64),
        goal=last_valid_positions(x, y, valid) if goals is None else goals.astype(np.float32),
        sdc_index=sdc_index, current_time_index=min(10, x.shape[1] - 1),
        road_points=(np.concatenate(pts) if pts else np.zeros((0, 3))).astype(np.float32),
        road_offsets=offsets,
        road_type=np.array([r for r, _ in roads], np.int8),
        road_subtype=np.zeros(len(roads), np.int8),
        road_id=np.arange(len(roads), dtype=np.int64),
        tl_state=np.zeros((0, x.shape[1]), np.int8),
    ).validate()


def straight_road(length_m: float = 300.0, half_width_m: float = 6.0, x0: float = -50.0,
                  spacing_m: float = 0.5) -> list[tuple[int, np.ndarray]]:
    """Two road edges at y = +-half_width, lane centres at y = +-2, a centre line at y = 0."""
    xs = np.arange(x0, x0 + length_m + 1e-9, spacing_m)

    def line(y: float) -> np.ndarray:
        return np.column_stack([xs, np.full(len(xs), y)])

    return [(RoadType.ROAD_EDGE, line(half_width_m)), (RoadType.ROAD_EDGE, line(-half_width_m)),
            (RoadType.LANE, line(2.0)), (RoadType.LANE, line(-2.0)),
            (RoadType.ROAD_LINE, line(0.0))]


def traffic_scene(n_agents: int = 12, seed: int = 0, steps: int = 91,
                  scenario_id: str = "traffic") -> Scenario:
    """Agents driving along a straight two-lane road, spaced so logs do not collide."""
    rng = np.random.default_rng(seed)
    jitter = rng.uniform(-1.0, 1.0, n_agents)
    # One speed per lane keeps the log collision-free.
    tracks = [straight_track(-40.0 + 9.0 * k + jitter[k], 2.0 if k % 2 else -2.0, 0.0,
                             8.0 if k % 2 else 6.0, steps=steps) for k in range(n_agents)]
    return make_scenario(tracks, straight_road(), sdc_index=0, scenario_id=scenario_id)


def write_traffic_store(path, count: int, id_prefix: str,
                        fractions: tuple[float, float, float] = (1.0, 0.0, 0.0)):
    """A store of `count` `traffic_scene`s (seeds 0..count-1), all in train by default."""
    write_store([traffic_scene(seed=k, scenario_id=f"{id_prefix}-{k:02d}") for k in range(count)],
                path, fractions=fractions)
    return path
