"""Either-way roads: an unmarked straight two-way road on which no driving side is forced.

What makes the family: every vehicle starts and ends near the road's centre line, the road has
no lanes (so no lane direction), only two road edges (each drawn in both directions) and a
broken yellow centre line, so its road graph is its own mirror across the centre line, and
opposing vehicles meet halfway along their drives, so each opposing pair must pick a side to
pass on. A policy trained by self-play on these scenes may settle on either side; one that
keeps right (or left) here does so by its own convention, not because a lane or a goal put it
there. That is what the convention-switch grid measures.

The logged tracks are a plain reference drive, not a rule-based population: constant speed
per direction (8-12 m/s), each vehicle moving smoothly from the centre line to one side
between 1.0 s and 3.0 s, holding it while opposing traffic passes (every opposing pair is
side by side only between 3.0 s and 6.5 s), and moving back to the centre line by 8.5 s. The
side of the log is drawn per scene (keep right or keep left, 50/50), so the family's logs as a
whole favour neither convention. The tracks keep the scene contract: no two boxes overlap,
no box touches a road edge, speeds and accelerations stay plausible, every vehicle is valid for
the whole log. `traffic_side="left"` mirrors the scene (y -> -y), which swaps the log's side.

Layout frame: the road runs along x with its centre line at y = 0, two lane widths wide; the
scene is then mirrored (left), rotated and moved in the world like the other families.
"""

from __future__ import annotations

import numpy as np

from sim import portable_math as pm
from sim.data.scenario import (
    CURRENT_TIME_INDEX,
    STEPS_WOMD,
    AgentType,
    RoadEdgeSubtype,
    RoadLineSubtype,
    RoadType,
    Scenario,
    last_valid_positions,
)
from sim.generator import geometry as g
from sim.generator.driving import DT_S
from sim.generator.scene import WORLD_OFFSET_M, GeneratedScene

FAMILY = "either_way"
HALF_LENGTH_M = 140.0
SPEEDS_MPS = (8.0, 12.0)
FOLLOWER_GAP_M = (12.0, 18.0)
# When vehicles move to their side and back (s from the log's start), and the span in which
# every opposing pair is side by side, within `PASS_CLEARANCE_M` of each other along the road.
SIDE_RAMP_S = ((1.0, 3.0), (6.5, 8.5))
PASS_CLEARANCE_M = 9.0
START_JITTER_M = 0.25
CENTRE_LINE_SUBTYPE = RoadLineSubtype.BROKEN_SINGLE_YELLOW


def build_either_way(seed: int, index: int, attempt: int, traffic_side: str,
                     scenario_id: str) -> GeneratedScene:
    """Scene `index` of `seed` (deterministic); `attempt` only reseeds, for the caller's loop."""
    rng = np.random.default_rng([seed, index, attempt])
    lane_w = float(rng.choice([3.5, 3.7]))
    keep = int(rng.choice([1, -1]))  # +1: the log keeps right, -1: it keeps left
    counts = rng.integers(1, 3, 2)  # vehicles eastbound, westbound
    speeds = rng.uniform(*SPEEDS_MPS, 2)
    direction = np.repeat([1.0, -1.0], counts)
    x0 = _meeting_starts(rng, counts, speeds)
    speed = np.repeat(speeds, counts)
    jitter = rng.uniform(-START_JITTER_M, START_JITTER_M, len(direction))
    length, width = rng.uniform(4.0, 5.2, len(direction)), rng.uniform(1.7, 2.1, len(direction))
    t = (np.arange(STEPS_WOMD + 1) - 1) * DT_S  # from the step before the log
    x = x0[:, None] + (direction * speed)[:, None] * t[None, :]
    y = jitter[:, None] - (keep * direction * lane_w / 2)[:, None] * side_ramp(t)[None, :]
    theta = rng.uniform(-np.pi, np.pi)
    offset = rng.uniform(-WORLD_OFFSET_M, WORLD_OFFSET_M, 2)
    mirror = traffic_side == "left"
    x, y = _to_world(x, y, theta, offset, mirror)
    roads = [_to_world_points(p, theta, offset, mirror) for p in _road_polylines(lane_w)]
    sdc = int(rng.integers(len(direction)))
    scenario = _scenario(scenario_id, x, y, length, width, roads, sdc)
    return GeneratedScene(scenario, {}, FAMILY, 0)


def side_ramp(t_s: np.ndarray) -> np.ndarray:
    """How far each vehicle of the log has moved from the centre line to its side, 0..1, at
    times `t_s` (s from the log's start): a smoothstep up, a hold, a smoothstep down."""
    (a0, a1), (b0, b1) = SIDE_RAMP_S
    up = np.clip((t_s - a0) / (a1 - a0), 0.0, 1.0)
    down = np.clip((b1 - t_s) / (b1 - b0), 0.0, 1.0)
    u = np.minimum(up, down)
    return u * u * (3.0 - 2.0 * u)


def _meeting_starts(rng: np.random.Generator, counts: np.ndarray,
                    speeds: np.ndarray) -> np.ndarray:
    """Positions along the road at the step before the log [A] (eastbound first) such that the
    leaders meet at time tau and the last opposing pair has passed within the hold of the side
    ramp: every pair is within PASS_CLEARANCE_M only between its ends."""
    gaps = [np.concatenate([[0.0], np.cumsum(rng.uniform(*FOLLOWER_GAP_M, n - 1))])
            for n in counts]
    closing = float(speeds.sum())
    margin = PASS_CLEARANCE_M / closing
    lo = SIDE_RAMP_S[0][1] + margin
    hi = SIDE_RAMP_S[1][0] - margin - (gaps[0][-1] + gaps[1][-1]) / closing
    tau = rng.uniform(lo, hi)
    x_meet = rng.uniform(-15.0, 15.0)
    t_before = -DT_S
    east = x_meet + speeds[0] * (t_before - tau) - gaps[0]
    west = x_meet - speeds[1] * (t_before - tau) + gaps[1]
    return np.concatenate([east, west])


def _road_polylines(lane_w: float) -> list[tuple[np.ndarray, int, int]]:
    """(points [P, 2], road type, subtype) in the layout frame: each edge in both directions,
    then the centre line. Observations see a segment's direction, and edges drawn one way
    (the road on each edge's left, as in the other families) would tell a driver which edge
    runs along its own heading: the right one under right-hand traffic, so a side cue. In both
    directions the road graph is the same as its mirror across the centre line."""
    half = HALF_LENGTH_M
    edges = []
    for y in (lane_w, -lane_w):
        east = g.line_piece(np.array([-half, y]), np.array([half, y]), 2.0)[:, :2]
        edges += [(east, RoadType.ROAD_EDGE, RoadEdgeSubtype.BOUNDARY),
                  (east[::-1].copy(), RoadType.ROAD_EDGE, RoadEdgeSubtype.BOUNDARY)]
    centre = g.line_piece(np.array([-half, 0.0]), np.array([half, 0.0]), 2.0)[:, :2]
    return [*edges, (centre, RoadType.ROAD_LINE, CENTRE_LINE_SUBTYPE)]


def _to_world(x, y, theta: float, offset: np.ndarray, mirror: bool):
    """Layout frame -> world frame: optional mirror y -> -y, rotation by theta, translation."""
    if mirror:
        y = -y
    c, s = pm.cos(theta), pm.sin(theta)
    return c * x - s * y + offset[0], s * x + c * y + offset[1]


def _to_world_points(road, theta: float, offset: np.ndarray, mirror: bool):
    pts, kind, subtype = road
    x, y = _to_world(pts[:, 0], pts[:, 1], theta, offset, mirror)
    return np.column_stack([x, y, np.zeros(len(x))]), kind, subtype


def _scenario(scenario_id: str, x, y, length, width, roads, sdc: int) -> Scenario:
    """The scene from world-frame positions [A, 92] (the first column the step before the log):
    velocities are displacements / dt and headings point along them."""
    vx, vy = np.diff(x, axis=1) / DT_S, np.diff(y, axis=1) / DT_S
    heading = pm.arctan2(vy, vx)
    x, y = x[:, 1:], y[:, 1:]
    A = x.shape[0]
    valid = np.ones(x.shape, bool)
    f32 = {k: v.astype(np.float32) for k, v in dict(x=x, y=y, vx=vx, vy=vy,
                                                      heading=heading).items()}
    pts = [p for p, _, _ in roads]
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in pts])]).astype(np.int32)
    others = np.array([a for a in range(A) if a != sdc], np.int32)
    return Scenario(
        scenario_id=scenario_id, source="generated", x=f32["x"], y=f32["y"],
        z=np.zeros_like(f32["x"]), heading=f32["heading"], vx=f32["vx"], vy=f32["vy"],
        valid=valid, length=length.astype(np.float32), width=width.astype(np.float32),
        height=np.full(A, 1.6, np.float32), agent_type=np.full(A, AgentType.VEHICLE, np.int8),
        agent_id=np.arange(A, dtype=np.int64) + 1,
        goal=last_valid_positions(f32["x"], f32["y"], valid), sdc_index=sdc,
        tracks_to_predict=np.concatenate([[sdc], others]).astype(np.int32),
        objects_of_interest=np.zeros(0, np.int32),
        current_time_index=CURRENT_TIME_INDEX, dt_s=DT_S,
        road_points=np.concatenate(pts).astype(np.float32), road_offsets=offsets,
        road_type=np.array([k for _, k, _ in roads], np.int8),
        road_subtype=np.array([s for _, _, s in roads], np.int8),
        road_id=np.arange(len(pts), dtype=np.int64) + 1, tl_lane_id=np.zeros(0, np.int64),
        tl_state=np.zeros((0, STEPS_WOMD), np.int8), tl_stop_point=np.zeros((0, 3), np.float32),
    )
