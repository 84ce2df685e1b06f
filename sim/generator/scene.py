"""One generated scene: pick a layout, populate it, drive it, check it, place it in the world.

Randomness comes from one `numpy.random.Generator` per (seed, scene index, attempt), so scene i
does not depend on how many scenes are generated. The scene is simulated for `BURN_IN_STEPS`
before the 91 logged steps so that the log starts from settled traffic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim import portable_math as pm
from sim.data.scenario import (
    CURRENT_TIME_INDEX,
    STEPS_WOMD,
    AgentType,
    RoadType,
    Scenario,
    SignalState,
    last_valid_positions,
)
from sim.generator import grid, spread
from sim.generator import plausibility as check
from sim.generator.corridor import CorridorSpec, corridor_layout
from sim.generator.dials import DEFAULT_DIALS, TrafficDials
from sim.generator.driving import DT_S, Drivers, simulate, speed_envelope
from sim.generator.junction import JunctionSpec, junction_layout
from sim.generator.layout import (
    KIND_SIDEWALK,
    SEG_APPROACH,
    SEG_EXIT,
    Layout,
    path_samples,
)
from sim.generator.roundabout import RoundaboutSpec, roundabout_layout
from sim.generator.spread import (
    MAIN_LIMITS_MPH,
    MPH,
    SIDE_LIMITS_MPH,
    STRAIGHT_LIMITS_MPH,
    WALK_LIMIT_MPS,
)
from sim.generator.straight import StraightSpec, straight_layout
from sim.geometry import wrap_angle

BURN_IN_STEPS = 20
MAX_AGENTS = 40
MIN_AGENTS = 10
YELLOW_S = 4.0
ALL_RED_S = 1.5
WORLD_OFFSET_M = 1000.0
CORRIDOR_FAMILIES = ("curved", "on_ramp")
# Skewed junctions: angles (deg) of the side road to the main road, and how many draws may be
# tried for a layout that is clear everywhere.
SKEW_DEG = (60.0, 70.0, 80.0, 100.0, 110.0, 120.0)
SKEW_DRAWS = 6
ROUNDABOUT_RADII_M = (14.0, 17.0, 20.0)
# Curved roads: bend radii, clothoid length, and the stations a road's bends must fit in.
CURVE_RADII_M = (90.0, 140.0, 220.0, 350.0)
CLOTHOID_M = 30.0
CURVE_ROOM_M = 260.0


@dataclass
class GeneratedScene:
    """A scenario plus what the map format cannot hold: each lane's speed limit."""

    scenario: Scenario
    lane_speed_limit_mps: dict[int, float]  # road_id of a LANE polyline -> limit, m/s
    family: str
    dropped_agents: int  # removed for breaking a plausibility rule (not those out of view)


# ----------------------------------------------------------------------------- layouts


def choose_layout(family: str, rng: np.random.Generator) -> tuple[Layout, np.ndarray]:
    """A layout of `family` and speed limits [3] (m/s) by limit class."""
    w = float(rng.choice([3.5, 3.7]))
    if family == "straight":
        spec = StraightSpec("straight", lanes=int(rng.choice([2, 3])), lane_width_m=w,
                            lane_drop=bool(rng.random() < 0.5))
        main = float(rng.choice(STRAIGHT_LIMITS_MPH)) * MPH
        return straight_layout(spec), np.array([main, main, WALK_LIMIT_MPS])
    if family in CORRIDOR_FAMILIES:
        main = float(rng.choice(STRAIGHT_LIMITS_MPH)) * MPH
        spec = (_curved_spec if family == "curved" else _ramp_spec)(rng, w)
        return corridor_layout(spec), np.array([main, main, WALK_LIMIT_MPS])
    if family == "roundabout":
        main = float(rng.choice(MAIN_LIMITS_MPH)) * MPH
        side = min(main, float(rng.choice(SIDE_LIMITS_MPH)) * MPH)
        return roundabout_layout(_roundabout_spec(rng, w)), np.array([main, side,
                                                                      WALK_LIMIT_MPS])
    rc = float(rng.choice([6.0, 9.0]))
    main = float(rng.choice(MAIN_LIMITS_MPH)) * MPH
    side = min(main, float(rng.choice(SIDE_LIMITS_MPH)) * MPH)
    n_main = int(rng.choice([1, 2]))
    if family == "four_way":
        n_side = int(rng.choice([1, 2])) if n_main == 2 else 1
        lanes = (n_main, n_side, n_main, n_side)
        control = rng.choice(["two_way_stop", "all_way_stop", "signal"], p=[0.4, 0.25, 0.35])
        spec = JunctionSpec("four_way", (0.0, 90.0, 180.0, 270.0), lanes, lanes,
                            (True, False, True, False), all_stop=control == "all_way_stop",
                            lane_width_m=w, corner_radius_m=rc, signal=control == "signal")
    elif family == "skewed":
        spec = _skewed_spec(rng, w, rc, n_main)
    elif family == "t_junction":
        spec = JunctionSpec("t_junction", (0.0, 180.0, 270.0), (n_main, n_main, 1),
                            (n_main, n_main, 1), (True, True, False), all_stop=False,
                            lane_width_m=w, corner_radius_m=rc)
    else:
        raise ValueError(family)
    return junction_layout(spec), np.array([main, side, WALK_LIMIT_MPS])


def _skewed_spec(rng: np.random.Generator, w: float, rc: float, n_main: int) -> JunctionSpec:
    """A junction whose side road meets the main road at 60-120 degrees, the main road kinked
    by up to 15 degrees, three or four arms with their own lane counts; the first draw whose
    layout keeps every path clear of the curbs and the stop lines (most do)."""
    for _ in range(SKEW_DRAWS):
        skew = float(rng.choice(SKEW_DEG))
        kink = float(rng.choice([0.0, 10.0, 15.0])) * float(rng.choice([-1.0, 1.0]))
        four = rng.random() < 0.65
        arms = [0.0, 180.0 + kink, skew] + ([180.0 + skew + kink] if four else [])
        sides = [int(rng.choice([1, 2])) for _ in arms[2:]]
        order = np.argsort(np.mod(arms, 360.0), kind="stable")
        arm_deg = tuple(float(np.mod(arms[i], 360.0)) for i in order)
        lanes = tuple(([n_main, n_main] + sides)[i] for i in order)
        main = tuple(bool(i < 2) for i in order)
        control = rng.choice(["two_way_stop", "all_way_stop", "signal"], p=[0.4, 0.25, 0.35])
        spec = JunctionSpec("skewed", arm_deg, lanes, lanes, main,
                            all_stop=control == "all_way_stop", lane_width_m=w,
                            corner_radius_m=rc, signal=control == "signal" and four)
        layout = junction_layout(spec)
        if not layout.rejected_paths and layout.setback_violations == 0:
            break
    return spec


def _roundabout_spec(rng: np.random.Generator, w: float) -> RoundaboutSpec:
    """3-5 arms, evenly spread give or take 15 degrees (never more than 180 apart), a ring of
    radius 14-20 m; the first two arms (opposite each other) form the main road."""
    m = int(rng.choice([3, 4, 5], p=[0.3, 0.5, 0.2]))
    base = np.arange(m) * 360.0 / m
    jitter = rng.choice([-15.0, -10.0, 0.0, 10.0, 15.0], size=m) * (np.arange(m) > 0)
    arm_deg = tuple(float(a) for a in np.sort(np.mod(base + jitter, 360.0)))
    main = tuple(bool(k in (0, m // 2)) for k in range(m))
    return RoundaboutSpec("roundabout", arm_deg, main, w,
                          float(rng.choice(ROUNDABOUT_RADII_M)))


def _bend_knots(start: float, radius: float, sweep_deg: float) -> list[tuple[float, float]]:
    """Curvature knots of one bend from station `start`: a clothoid in, an arc, a clothoid out,
    turning by sweep_deg in all (signed, left positive)."""
    kappa = np.sign(sweep_deg) / radius
    arc = np.deg2rad(abs(sweep_deg)) * radius - CLOTHOID_M
    return [(start, 0.0), (start + CLOTHOID_M, kappa), (start + CLOTHOID_M + arc, kappa),
            (start + 2 * CLOTHOID_M + arc, 0.0)]


def _bend_span(radius: float, sweep_deg: float) -> float:
    return np.deg2rad(abs(sweep_deg)) * radius + CLOTHOID_M


def _curved_spec(rng: np.random.Generator, w: float) -> CorridorSpec:
    """One bend or an S-bend (two opposite bends), radius 90-350 m, 1-3 lanes each way."""
    forward = int(rng.choice([1, 2, 3]))
    backward = forward if rng.random() < 0.6 else int(rng.choice([1, 2, 3]))
    radius = float(rng.choice(CURVE_RADII_M))
    side = float(rng.choice([-1.0, 1.0]))
    lead = float(rng.choice([30.0, 50.0]))
    room = CURVE_ROOM_M - lead
    if rng.random() < 0.4:
        sweeps = [s for s in (25, 35, 45) if 2 * _bend_span(radius, s) + 10.0 <= room]
        sweep = float(rng.choice(sweeps or [15])) * side
        second = lead + _bend_span(radius, sweep) + CLOTHOID_M + 10.0
        knots = _bend_knots(lead, radius, sweep) + _bend_knots(second, radius, -sweep)
    else:
        sweeps = [s for s in (30, 45, 60, 75) if _bend_span(radius, s) <= room]
        knots = _bend_knots(lead, radius, float(rng.choice(sweeps or [20])) * side)
    return CorridorSpec("curved", forward, backward, w, tuple(knots))


def _ramp_spec(rng: np.random.Generator, w: float) -> CorridorSpec:
    """A straight or gently curving road whose forward side an on-ramp joins."""
    forward = int(rng.choice([1, 2, 3]))
    backward = int(rng.choice([1, 2]))
    radius = float(rng.choice([np.inf, 400.0, 600.0]))
    kappa = float(rng.choice([-1.0, 1.0])) / radius
    ramp = (float(rng.choice([12.0, 20.0])), float(rng.choice([90.0, 120.0])),
            float(rng.choice([75.0, 100.0])))
    return CorridorSpec("on_ramp", forward, backward, w, ((0.0, kappa),), ramp=ramp)


# ----------------------------------------------------------------------------- population


class _Population:
    """Accumulates agents (type, size, path, s, v, driver parameters); `dials` scale how many
    of each kind are placed."""

    def __init__(self, rng: np.random.Generator, dials: TrafficDials = DEFAULT_DIALS):
        self.rng = rng
        self.dials = dials
        self.rows: list[dict] = []

    def add(self, agent_type: int, path: int, s: float, v: float, length: float, width: float,
            lc_target: int = -1) -> None:
        r = self.rng
        if agent_type == AgentType.PEDESTRIAN:
            params = dict(speed_factor=1.0, v_max=r.uniform(1.0, 1.6), a_max=0.6, b_comf=1.0,
                          headway_s=1.0, min_gap_m=0.6, height=r.uniform(1.5, 1.9))
        elif agent_type == AgentType.CYCLIST:
            params = dict(speed_factor=1.0, v_max=r.uniform(4.0, 6.5), a_max=r.uniform(0.8, 1.2),
                          b_comf=1.5, headway_s=r.uniform(1.0, 1.5), min_gap_m=1.5,
                          height=r.uniform(1.6, 1.9))
        else:
            params = dict(speed_factor=r.uniform(0.88, 1.05), v_max=np.inf,
                          a_max=r.uniform(1.0, 2.0), b_comf=r.uniform(1.5, 2.5),
                          headway_s=r.uniform(1.0, 1.8), min_gap_m=r.uniform(1.5, 3.0),
                          height=r.uniform(1.4, 1.9))
        self.rows.append(dict(agent_type=agent_type, path=path, s=s, v=v, length=length,
                              width=width, lc_target=lc_target,
                              stop_steps=int(r.integers(8, 21)), gap_time_s=r.uniform(4.5, 7.0),
                              **params))

    def vehicle_size(self) -> tuple[float, float]:
        return self.rng.uniform(4.0, 5.2), self.rng.uniform(1.7, 2.1)

    def cyclist_size(self) -> tuple[float, float]:
        return self.rng.uniform(1.6, 1.9), self.rng.uniform(0.6, 0.8)

    def drivers(self) -> tuple[Drivers, dict[str, np.ndarray]]:
        col = {k: np.array([row[k] for row in self.rows]) for k in self.rows[0]}
        d = Drivers(**{k: col[k] for k in Drivers.__dataclass_fields__ if k in col})
        return d, col


def _turn_of(layout: Layout, p: int) -> float:
    xyhk, _ = path_samples(layout, p)
    return float(xyhk[-1, 2] - xyhk[0, 2])


def populate_junction(layout: Layout, limits: np.ndarray, pop: _Population) -> None:
    """Queues of vehicles (a few cyclists in the kerb lanes) on every approach, some vehicles
    already leaving on the exit lanes, pedestrians on the sidewalks."""
    r = pop.rng
    env = np.sqrt(np.maximum(speed_envelope(layout, limits), 0.0))
    busy = r.uniform(0.4, 1.0)
    for sid, seg in enumerate(layout.segments):
        if seg.kind == SEG_APPROACH:
            _fill_approach(layout, sid, env, busy, pop)
        elif seg.kind == SEG_EXIT:
            _fill_exit(layout, sid, env, busy, pop)
    _add_pedestrians(layout, pop, pop.dials.pedestrians(int(r.integers(3, 10))))


def _fill_approach(layout: Layout, sid: int, env: np.ndarray, busy: float, pop: _Population):
    r = pop.rng
    paths = layout.paths_starting_with(sid)
    if paths.size == 0:
        return
    turns = np.array([_turn_of(layout, p) for p in paths])
    rightmost = layout.segments[sid].lane == max(
        s.lane for s in layout.segments if s.kind == SEG_APPROACH and s.arm ==
        layout.segments[sid].arm)
    count = pop.dials.count(r, 5, 0.3 + 0.45 * busy)
    front_gap = r.uniform(0.5, 25.0)
    seg_len = layout.conn_start[paths[0]]
    v_prev = np.inf
    for _ in range(count):
        cyclist = rightmost and r.random() < 0.12 * pop.dials.cyclist_scale
        length, width = pop.cyclist_size() if cyclist else pop.vehicle_size()
        s = seg_len - front_gap - length / 2
        if s - length / 2 < 3.0:
            break
        allowed = turns < 0.5 if cyclist else np.ones(len(paths), bool)
        weight = np.where(np.abs(turns[allowed]) < 0.5, 2.0, 1.0)
        p = int(r.choice(paths[allowed], p=weight / weight.sum()))
        v = float(layout.interp(p, s, env)) * r.uniform(0.5, 0.9)
        v = min(v, np.sqrt(3.0 * max(front_gap - 2.0, 0.0)), v_prev + 0.3 * front_gap)
        kind = AgentType.CYCLIST if cyclist else AgentType.VEHICLE
        pop.add(kind, p, s, min(v, 6.0) if cyclist else v, length, width)
        v_prev = v
        front_gap += length + r.uniform(4.0, 22.0)


def _fill_exit(layout: Layout, sid: int, env: np.ndarray, busy: float, pop: _Population):
    r = pop.rng
    paths = np.array([p for p in layout.paths_through(sid) if layout.path_segments[p, 2] == sid])
    if paths.size == 0:
        return
    u = r.uniform(3.0, 30.0)
    for _ in range(pop.dials.count(r, 3, 0.2 + 0.4 * busy)):
        p = int(r.choice(paths))
        length, width = pop.vehicle_size()
        s = layout.conn_end[p] + u + length / 2
        if s + length / 2 > layout.path_length[p] - 20.0:
            break
        v = float(layout.interp(p, s, env)) * r.uniform(0.8, 1.0)
        pop.add(AgentType.VEHICLE, p, s, v, length, width)
        u += length + r.uniform(10.0, 35.0)


def _add_pedestrians(layout: Layout, pop: _Population, count: int) -> None:
    r = pop.rng
    walks = np.flatnonzero((layout.path_kind == KIND_SIDEWALK) & layout.usable)
    placed: list[tuple[int, float]] = []
    for _ in range(count):
        p = int(r.choice(walks))
        s = r.uniform(3.0, layout.path_length[p] - 3.0)
        if any(q == p and abs(s - s2) < 3.0 for q, s2 in placed):
            continue
        size = r.uniform(0.5, 0.9)
        pop.add(AgentType.PEDESTRIAN, p, s, r.uniform(0.6, 1.3), size, size * r.uniform(0.8, 1))
        placed.append((p, s))


def populate_straight(layout: Layout, limits: np.ndarray, pop: _Population) -> None:
    """Spaced traffic in every lane (a few cyclists in the kerb lanes); half the vehicles want a
    lane change, all on a dropped lane must merge; pedestrians on the sidewalks."""
    r = pop.rng
    env = np.sqrt(np.maximum(speed_envelope(layout, limits), 0.0))
    lane_paths = sorted(layout.lane_changes)
    lane_paths += [p for p in range(layout.num_paths) if layout.path_kind[p] != KIND_SIDEWALK
                   and p not in layout.lane_changes and _is_lane_path(layout, p)]
    outer = {}
    for p in lane_paths:
        seg = layout.segments[layout.path_segments[p, 0]]
        if p != layout.lane_drop_path:
            outer[seg.direction] = max(outer.get(seg.direction, -1), seg.lane)
    spacing = pop.dials.spacing(r.uniform(25.0, 60.0))
    for p in sorted(set(lane_paths)):
        seg = layout.segments[layout.path_segments[p, 0]]
        end = layout.path_length[p] - 5.0
        if p == layout.lane_drop_path:
            end = max(s for s, _, _ in layout.lane_changes[p]) - 10.0
        targets = sorted({t for _, _, t in layout.lane_changes.get(p, [])})
        s = r.uniform(3.0, spacing)
        while True:
            cyclist = (seg.lane == outer.get(seg.direction)
                       and r.random() < 0.06 * pop.dials.cyclist_scale)
            length, width = pop.cyclist_size() if cyclist else pop.vehicle_size()
            s += length / 2
            if s + length / 2 > end:
                break
            v = float(layout.interp(p, s, env)) * r.uniform(0.8, 1.0)
            v = min(v, 6.0) if cyclist else v
            target = -1
            if p == layout.lane_drop_path:
                target = targets[0]  # the lane ends: must merge
            elif targets and not cyclist and r.random() < 0.5:
                target = int(r.choice(targets))
            pop.add(AgentType.CYCLIST if cyclist else AgentType.VEHICLE, p, s, v, length, width,
                    target)
            s += length / 2 + r.uniform(0.5, 1.5) * spacing
    _add_pedestrians(layout, pop, pop.dials.pedestrians(int(r.integers(1, 6))))


def populate(family: str, layout: Layout, limits: np.ndarray, pop: _Population) -> None:
    """Place the family's traffic: lane traffic on roads, queues at junctions."""
    if family == "straight" or family in CORRIDOR_FAMILIES:
        populate_straight(layout, limits, pop)
    else:
        populate_junction(layout, limits, pop)
    if family == grid.FAMILY:  # drivers go on through the next junctions
        hops = grid.route_hops(layout)
        for row in pop.rows:
            row["route"] = grid.draw_route(layout, row["path"], pop.rng, hops)


def _is_lane_path(layout: Layout, p: int) -> bool:
    return layout.path_segments[p, 1] < 0 and layout.segments[layout.path_segments[p, 0]].lane >= 0


def _cap_agents(pop: _Population) -> None:
    """Keep at most MAX_AGENTS (more in denser traffic: `TrafficDials.agent_cap`), dropping
    pedestrians and then random vehicles; random agents from the start where the agent mix
    asks for more pedestrians (dropping them first would undo the mix)."""
    r = pop.rng
    peds_first = pop.dials.pedestrian_scale <= 1.0
    while len(pop.rows) > pop.dials.agent_cap(MAX_AGENTS):
        peds = [i for i, row in enumerate(pop.rows) if row["agent_type"] == AgentType.PEDESTRIAN]
        victim = peds[-1] if peds_first and len(peds) > 2 else int(r.integers(len(pop.rows)))
        pop.rows.pop(victim)


# ----------------------------------------------------------------------------- the scene


def build_scene(family: str, seed: int, index: int, attempt: int, traffic_side: str,
                scenario_id: str, geometry_spread: float | None = None,
                dials: TrafficDials = DEFAULT_DIALS) -> GeneratedScene | None:
    """Generate one scene; None when no vehicle stays in view for the whole log (caller retries).
    Layouts come from versions 1 and 2's discrete draws (`choose_layout`) when
    `geometry_spread` is None, else from version 3's at that spread; `dials` scale the
    traffic placed on them."""
    rng = np.random.default_rng([seed, index, attempt])
    if geometry_spread is None:
        layout, limits = choose_layout(family, rng)
    else:
        layout, limits = spread.choose_layout(family, rng, geometry_spread)
    pop = _Population(rng, dials)
    populate(family, layout, limits, pop)
    _cap_agents(pop)
    drivers, col = pop.drivers()
    steps = BURN_IN_STEPS + STEPS_WOMD
    signal = signal_plan(layout, rng, steps)
    s_hist, p_hist = simulate(layout, drivers, limits, steps, signal)
    tracks = _tracks(layout, limits, s_hist, p_hist, rng, mirror=traffic_side == "left")
    log = slice(BURN_IN_STEPS - 1, None)
    runners = check.red_light_runners(s_hist[:, log], p_hist[:, log], layout.conn_start,
                                      signal[:, log], drivers.length / 2)
    keep = tracks["valid"].any(1) & ~runners
    tracks, col = _subset(tracks, keep), {k: v[keep] for k, v in col.items()}
    tracks, col, dropped = _drop_violators(tracks, col)
    if len(col["agent_type"]) < 2:
        return None
    sdc = _choose_sdc(tracks, col, layout, rng)
    if sdc < 0:
        return None
    scenario, lane_limits = _scenario(scenario_id, tracks, col, sdc, layout, limits, rng,
                                      signal[:, BURN_IN_STEPS:])
    return GeneratedScene(scenario, lane_limits, family, dropped + int(runners.sum()))


def signal_plan(layout: Layout, rng, steps: int) -> np.ndarray:
    """The light facing each path [P, steps] (0 green, 1 yellow, 2 red): main-road arms and
    side-road arms take turns, each green followed by yellow and an all-red interval; the
    cycle starts at a random point. All green (0) on layouts without lights."""
    plan = np.zeros((layout.num_paths, steps), np.int8)
    if not layout.signalised:
        return plan
    green_main, green_side = rng.uniform(8.0, 14.0), rng.uniform(6.0, 12.0)
    cycle = green_main + green_side + 2 * (YELLOW_S + ALL_RED_S)
    tau = (np.arange(steps) * DT_S + rng.uniform(0.0, cycle)) % cycle
    main = np.where(tau < green_main, 0, np.where(tau < green_main + YELLOW_S, 1, 2))
    tb = tau - (green_main + YELLOW_S + ALL_RED_S)
    side = np.where((tb >= 0) & (tb < green_side), 0,
                    np.where((tb >= green_side) & (tb < green_side + YELLOW_S), 1, 2))
    spec = layout.key[0]
    for p in np.flatnonzero(layout.path_arm >= 0):
        plan[p] = main if spec.main[layout.path_arm[p]] else side
    return plan


def _tracks(layout: Layout, limits, s_hist, p_hist, rng, mirror: bool) -> dict[str, np.ndarray]:
    """World-frame logged tracks [A, 91] (float32) from arc lengths; velocities are
    displacements / dt (the step before the log comes from the burn-in)."""
    x, y, h = (layout.interp(p_hist, s_hist, layout.sample_xyhk[:, k]) for k in range(3))
    inside = s_hist < layout.path_length[p_hist] - 0.05
    cls = layout.sample_class[layout.sample_index(p_hist, s_hist)[0]]
    limit = np.minimum(limits[cls[..., 0]], limits[cls[..., 1]])
    theta = rng.uniform(-np.pi, np.pi)
    offset = rng.uniform(-WORLD_OFFSET_M, WORLD_OFFSET_M, 2)
    x, y, h = _place(x, y, h, theta, offset, mirror)
    t0 = BURN_IN_STEPS
    vx, vy = np.diff(x, axis=1) / DT_S, np.diff(y, axis=1) / DT_S
    valid = inside[:, t0:] & inside[:, t0 - 1:-1]
    out = {"x": x[:, t0:], "y": y[:, t0:], "heading": wrap_angle(h[:, t0:]),
           "vx": vx[:, t0 - 1:], "vy": vy[:, t0 - 1:]}
    out = {k: np.where(valid, v, 0.0).astype(np.float32) for k, v in out.items()}
    out["valid"] = valid
    out["limit"] = limit[:, t0:]
    out["placement"] = np.array([theta, offset[0], offset[1], float(mirror)])
    return out


def _place(x, y, h, theta: float, offset: np.ndarray, mirror: bool):
    """Layout frame -> world frame: optional mirror y -> -y (left-hand traffic), rotation by
    theta, translation by offset."""
    if mirror:
        y, h = -y, -h
    c, s = pm.cos(theta), pm.sin(theta)
    return c * x - s * y + offset[0], s * x + c * y + offset[1], h + theta


def _subset(tracks: dict, keep: np.ndarray) -> dict:
    return {k: (v[keep] if k != "placement" else v) for k, v in tracks.items()}


def _drop_violators(tracks, col):
    """Remove agents that overlap another agent, accelerate too hard or speed; returns the
    surviving tracks, columns and the number removed."""
    f64 = {k: tracks[k].astype(np.float64) for k in ("x", "y", "heading")}
    valid = tracks["valid"]
    bad = check.accel_violators(f64["x"], f64["y"], f64["heading"], valid, DT_S)
    bad |= check.speed_violators(f64["x"], f64["y"], valid, tracks["limit"], DT_S)
    pairs = check.overlapping_pairs(f64["x"], f64["y"], f64["heading"], col["length"],
                                    col["width"], valid & ~bad[:, None])
    drop = set(np.flatnonzero(bad).tolist()) | check.agents_to_drop(pairs)
    keep = np.ones(len(col["agent_type"]), bool)
    keep[list(drop)] = False
    return _subset(tracks, keep), {k: v[keep] for k, v in col.items()}, len(drop)


def _choose_sdc(tracks, col, layout: Layout, rng) -> int:
    """A vehicle valid over the whole log, preferring one that moves and crosses the junction."""
    full = tracks["valid"].all(1) & (col["agent_type"] == AgentType.VEHICLE)
    if not full.any():
        return -1
    moved = np.hypot(tracks["x"][:, -1] - tracks["x"][:, 0], tracks["y"][:, -1] - tracks["y"][:, 0])
    crosses = np.isfinite(layout.conn_start[col["path"]]) & (
        col["s"] < layout.conn_start[col["path"]])
    score = full * (1.0 + (moved > 10.0) + crosses)
    best = np.flatnonzero(score == score.max())
    return int(rng.choice(best))


def _scenario(scenario_id, tracks, col, sdc, layout: Layout, limits, rng, signal):
    A = len(col["agent_type"])
    theta, ox, oy, mirror = tracks["placement"]
    tl_lane, tl_state, tl_stop = _lights(layout, signal, theta, np.array([ox, oy]), bool(mirror))
    pts = []
    for poly in layout.road_polylines:
        x, y, _ = _place(poly[:, 0], poly[:, 1], 0.0, theta, np.array([ox, oy]), bool(mirror))
        pts.append(np.column_stack([x, y, np.zeros(len(x))]))
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in pts])]).astype(np.int32)
    road_id = np.arange(len(pts), dtype=np.int64) + 1
    valid = tracks["valid"]
    goal = last_valid_positions(tracks["x"], tracks["y"], valid)
    scenario = Scenario(
        scenario_id=scenario_id, source="generated",
        x=tracks["x"], y=tracks["y"], z=np.zeros_like(tracks["x"]), heading=tracks["heading"],
        vx=tracks["vx"], vy=tracks["vy"], valid=valid,
        length=col["length"].astype(np.float32), width=col["width"].astype(np.float32),
        height=col["height"].astype(np.float32), agent_type=col["agent_type"].astype(np.int8),
        agent_id=np.arange(A, dtype=np.int64) + 1, goal=goal, sdc_index=sdc,
        tracks_to_predict=_tracks_to_predict(tracks, col, sdc, rng),
        objects_of_interest=np.zeros(0, np.int32),
        current_time_index=CURRENT_TIME_INDEX, dt_s=DT_S,
        road_points=np.concatenate(pts).astype(np.float32), road_offsets=offsets,
        road_type=layout.road_type.astype(np.int8),
        road_subtype=layout.road_subtype.astype(np.int8),
        road_id=road_id, tl_lane_id=tl_lane, tl_state=tl_state, tl_stop_point=tl_stop,
    )
    lanes = np.flatnonzero(layout.road_type == RoadType.LANE)
    cls = layout.road_classes
    lane_limits = {int(road_id[r]): float(min(limits[cls[r, 0]], limits[cls[r, 1]]))
                   for r in lanes}
    return scenario, lane_limits


_WOMD_SIGNAL = np.array([SignalState.GO, SignalState.CAUTION, SignalState.STOP], np.int8)


def _lights(layout: Layout, signal: np.ndarray, theta: float, offset: np.ndarray, mirror: bool):
    """Traffic-light fields: one controlled lane per junction connector (its road id = index + 1),
    WOMD states per logged step, and the stop point (the connector's start) in the world."""
    if not layout.signalised:
        return np.zeros(0, np.int64), np.zeros((0, STEPS_WOMD), np.int8), np.zeros((0, 3),
                                                                                   np.float32)
    paths = np.flatnonzero(layout.path_arm >= 0)
    lane = layout.segment_road[layout.path_segments[paths, 1]] + 1
    sx = layout.interp(paths, layout.conn_start[paths], layout.sample_xyhk[:, 0])
    sy = layout.interp(paths, layout.conn_start[paths], layout.sample_xyhk[:, 1])
    x, y, _ = _place(sx, sy, 0.0, theta, offset, mirror)
    stop = np.column_stack([x, y, np.zeros(len(x))]).astype(np.float32)
    return lane.astype(np.int64), _WOMD_SIGNAL[signal[paths]], stop


def _tracks_to_predict(tracks, col, sdc: int, rng) -> np.ndarray:
    """The SDC and up to four other mostly-valid vehicles or cyclists nearest to it now."""
    t = CURRENT_TIME_INDEX
    valid = tracks["valid"]
    ok = valid[:, t] & (valid.sum(1) >= 80) & (col["agent_type"] != AgentType.PEDESTRIAN)
    ok[sdc] = False
    dist = np.hypot(tracks["x"][:, t] - tracks["x"][sdc, t],
                    tracks["y"][:, t] - tracks["y"][sdc, t])
    others = np.flatnonzero(ok)[np.argsort(dist[ok], kind="stable")][: int(rng.integers(2, 5))]
    return np.concatenate([[sdc], others]).astype(np.int32)

