"""Batched world state: many scenarios at once as flat structure-of-arrays.

Agents of all worlds are concatenated (world w owns agents `agent_start[w]:agent_start[w + 1]`);
road segments of all worlds likewise, each world with a uniform grid of `cell_m` cells built once
at load. Two segment sets per world:
  - edge segments: every consecutive point pair of each road-edge polyline, exactly as logged,
    registered in every grid cell their bounding box touches (off-road tests);
  - observed segments: lanes, road lines and road edges simplified by `decimate_polyline`,
    each registered in the cell of its midpoint (each is observed once).
World w owns edge segments `edge_seg_start[w]:edge_seg_start[w + 1]` (and likewise observed
segments). Grid cells of all worlds are numbered globally: cell (ix, iy) of world w is
`cell_base[w] + iy * grid_nx[w] + ix`; a CSR table maps cells to segment indices, so a run of
cells along a row is one contiguous slice of items.
`edge_pack` float64 [len(edge_items), 4] is `edge_seg[edge_items]`: the edge segments in table
order.

Static agent arrays (N agents, T = longest log):
  world_of int32 [N]; log_x, log_y, log_heading, log_vx, log_vy float32 [N, T] (m, rad, m/s);
  log_valid bool [N, T]; length, width float64 [N] (m, as logged); box_length, box_width
  float64 [N] (m, times `box_scale`, used for collisions and off-road); agent_type int8 [N];
  goal float64 [N, 2] (m); mass_kg float64 [N]; is_sdc bool [N]; controlled bool [N] (driven by
  the policy or the expert rather than replayed).
Dynamic agent state (reset by the environment): x, y, heading, vx, vy, speed, prev_dx, prev_dy
  float64 [N] (see `sim.core.dynamics`); present bool [N] (in the scene this step).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from sim import portable_math as pm
from sim.core.arrays import RoadGrid
from sim.data.scenario import AgentType, RoadType, Scenario
from sim.errors import SpicedError
from sim.geometry import build_grid, decimate_polyline

ControlChoice = Literal["all", "sdc", "vehicles", "none"]
OBSERVED_ROAD_TYPES = (RoadType.LANE, RoadType.ROAD_LINE, RoadType.ROAD_EDGE)
MAX_GRID_CELLS = 4_000_000
# Mass from the box footprint scaled so a 4.5 m x 1.8 m car weighs 1500 kg (DESIGN section 4).
CAR_MASS_PER_M2 = 1500.0 / (4.5 * 1.8)
PEDESTRIAN_MASS_KG = 75.0
CYCLIST_MASS_KG = 90.0


@dataclass(frozen=True)
class WorldSettings:
    """How scenarios become a batched world."""

    init_step: int = field(default=0, metadata={"description": "log step the episode starts at"})
    control: ControlChoice = field(
        default="all", metadata={"description": "who is controlled (policy or expert): every "
                                 "eligible agent, the SDC only, eligible vehicles, or nobody"})
    max_controlled_per_world: int = field(
        default=32, metadata={"description": "cap on controlled agents per world"})
    controlled_types: tuple[int, ...] = field(
        default=(1, 2, 3), metadata={"description": "agent types eligible for control (`all`)"})
    goal_radius_m: float = field(
        default=2.0, metadata={"description": "agents starting this close to their goal are not "
                               "controlled (they would be done at once)"})
    box_scale: float = field(
        default=1.0, metadata={"description": "scale of collision / off-road boxes (GPUDrive 0.7)"})
    cell_m: float = field(default=5.0, metadata={"description": "road grid cell size, m"})
    road_tolerance_m: float = field(
        default=0.1, metadata={"description": "observed polylines simplified to this tolerance, m"})
    road_max_segment_m: float = field(
        default=10.0, metadata={"description": "longest observed road segment, m"})

    def __post_init__(self) -> None:
        if self.control not in get_args(ControlChoice):
            raise SpicedError(f"control must be one of {', '.join(get_args(ControlChoice))}")
        if self.init_step < 0 or self.max_controlled_per_world < 0:
            raise SpicedError("world settings: init_step and max_controlled_per_world must be >= 0")
        if not (self.box_scale > 0 and self.cell_m > 0 and self.road_max_segment_m > 0):
            raise SpicedError("world settings: box_scale, cell_m, road_max_segment_m must be > 0")


@dataclass
class RoadData:
    """Road segments and grids of one scenario (local indices)."""

    origin_x: float
    origin_y: float
    nx: int
    ny: int
    edge_seg: np.ndarray       # float64 [Se, 4] x0, y0, x1, y1
    edge_start: np.ndarray     # int64 [nx*ny + 1]
    edge_items: np.ndarray     # int32 local edge segment indices
    obs_seg: np.ndarray        # float64 [So, 4]
    obs_type: np.ndarray       # int8 [So] RoadType (0 lane, 1 line, 2 edge)
    obs_start: np.ndarray
    obs_items: np.ndarray


def _polyline_segments(s: Scenario, r: int) -> np.ndarray:
    p = s.polyline(r)[:, :2].astype(np.float64)
    if len(p) < 2:
        return np.zeros((0, 4))
    return np.concatenate([p[:-1], p[1:]], axis=1)


def _observed_segments(s: Scenario, settings: WorldSettings) -> tuple[np.ndarray, np.ndarray]:
    segs, types = [np.zeros((0, 4))], [np.zeros(0, np.int8)]
    for r in np.flatnonzero(np.isin(s.road_type, OBSERVED_ROAD_TYPES)):
        p = s.polyline(r)[:, :2].astype(np.float64)
        if len(p) < 2:
            continue
        keep = np.zeros(len(p), np.bool_)
        decimate_polyline(p[:, 0].copy(), p[:, 1].copy(), settings.road_tolerance_m,
                          settings.road_max_segment_m, keep)
        q = p[keep]
        segs.append(np.concatenate([q[:-1], q[1:]], axis=1))
        types.append(np.full(len(q) - 1, s.road_type[r], np.int8))
    return np.concatenate(segs), np.concatenate(types)


def road_data(s: Scenario, settings: WorldSettings) -> RoadData:
    """Segments and grids of one scenario; the grid covers its roads and logged positions."""
    edges = [_polyline_segments(s, r) for r in np.flatnonzero(s.road_type == RoadType.ROAD_EDGE)]
    edge_seg = np.concatenate([np.zeros((0, 4)), *edges])
    obs_seg, obs_type = _observed_segments(s, settings)
    xs = np.concatenate([s.road_points[:, 0], s.x[s.valid]]).astype(np.float64)
    ys = np.concatenate([s.road_points[:, 1], s.y[s.valid]]).astype(np.float64)
    cell = settings.cell_m
    origin_x, origin_y = xs.min() - cell, ys.min() - cell
    nx = int(math.ceil((xs.max() + cell - origin_x) / cell)) + 1
    ny = int(math.ceil((ys.max() + cell - origin_y) / cell)) + 1
    if nx * ny > MAX_GRID_CELLS:
        raise SpicedError(f"scenario {s.scenario_id!r} spans {nx * cell:.0f} m x {ny * cell:.0f} m,"
                          " too large for the road grid")
    edge_start, edge_items = build_grid(edge_seg, origin_x, origin_y, cell, nx, ny, False)
    obs_start, obs_items = build_grid(obs_seg, origin_x, origin_y, cell, nx, ny, True)
    return RoadData(origin_x, origin_y, nx, ny, edge_seg, edge_start, edge_items, obs_seg,
                    obs_type, obs_start, obs_items)


def controlled_candidates(s: Scenario, settings: WorldSettings) -> np.ndarray:
    """Indices of the agents of `s` that would be controlled (SDC first, capped)."""
    t0 = settings.init_step
    if settings.control == "none" or t0 >= s.num_steps:
        return np.zeros(0, np.int64)
    valid0 = s.valid[:, t0]
    if settings.control == "sdc":
        ok = s.sdc_index >= 0 and valid0[s.sdc_index]
        return np.array([s.sdc_index] if ok else [], np.int64)
    far = np.hypot(s.x[:, t0] - s.goal[:, 0], s.y[:, t0] - s.goal[:, 1]) > settings.goal_radius_m
    types = (AgentType.VEHICLE,) if settings.control == "vehicles" else settings.controlled_types
    eligible = valid0 & far & np.isin(s.agent_type, types)
    order = np.flatnonzero(eligible)
    if s.sdc_index >= 0 and eligible[s.sdc_index]:
        order = np.concatenate([[s.sdc_index], order[order != s.sdc_index]])
    return order[: settings.max_controlled_per_world].astype(np.int64)


def choose_scenarios(counts: Sequence[int], target: int, rng: np.random.Generator,
                     weights: np.ndarray | None = None) -> tuple[list[int], list[int]]:
    """Pool indices drawn (shuffled, cycling if needed) until `target` controlled agents.

    counts[k] is the controlled-agent count of pool scenario k. Returns the chosen indices and
    how many agents each contributes (the last one capped so the total is exactly `target`).
    With `weights` [len(counts)] (a training curriculum's scene probabilities) the indices are
    drawn independently, scenario k with probability proportional to weights[k] among the
    scenarios that have an agent, instead of by shuffled cycles.
    """
    counts = np.asarray(counts, np.int64)
    if target < 1:
        raise SpicedError("target number of controlled agents must be >= 1")
    if counts.sum() == 0:
        raise SpicedError("no scenario in the pool has an agent to control")
    if weights is not None:
        return _weighted_choice(counts, target, rng, weights)
    chosen: list[int] = []
    takes: list[int] = []
    while sum(takes) < target:
        _take_in_order(rng.permutation(len(counts)), counts, target, chosen, takes)
    return chosen, takes


def _take_in_order(order, counts: np.ndarray, target: int, chosen: list[int],
                   takes: list[int]) -> None:
    """Append scenarios of `order` that have agents, and the agents each gives, until `takes`
    sums to `target` (the last one capped) or the order ends."""
    total = sum(takes)
    for k in order:
        if counts[k] == 0:
            continue
        take = int(min(counts[k], target - total))
        chosen.append(int(k))
        takes.append(take)
        total += take
        if total == target:
            break


def _weighted_choice(counts: np.ndarray, target: int, rng: np.random.Generator,
                     weights: np.ndarray) -> tuple[list[int], list[int]]:
    weights = np.asarray(weights, np.float64)
    if weights.shape != counts.shape or not np.isfinite(weights).all() or (weights < 0).any():
        raise SpicedError(f"scene weights must be {len(counts)} finite numbers >= 0, got "
                          f"shape {weights.shape}")
    p = np.where(counts > 0, weights, 0.0)
    if p.sum() <= 0:
        raise SpicedError("scene weights give no scenario with an agent a chance")
    # Every scenario drawn has at least one agent, so `target` draws always reach the target.
    picks = rng.choice(len(counts), size=target, p=p / p.sum())
    chosen: list[int] = []
    takes: list[int] = []
    _take_in_order(picks, counts, target, chosen, takes)
    return chosen, takes


def agent_mass_kg(agent_type: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Mass per agent: footprint-scaled for vehicles, fixed for pedestrians and cyclists."""
    mass = CAR_MASS_PER_M2 * length * width
    mass = np.where(agent_type == AgentType.PEDESTRIAN, PEDESTRIAN_MASS_KG, mass)
    mass = np.where(agent_type == AgentType.CYCLIST, CYCLIST_MASS_KG, mass)
    return np.maximum(mass, 1.0)


@dataclass
class World:
    """Flat arrays of a batch of scenarios; see the module docstring for shapes and units."""

    scenario_ids: list[str]
    agent_start: np.ndarray
    world_of: np.ndarray
    local_index: np.ndarray
    log_x: np.ndarray
    log_y: np.ndarray
    log_heading: np.ndarray
    log_vx: np.ndarray
    log_vy: np.ndarray
    log_valid: np.ndarray
    length: np.ndarray
    width: np.ndarray
    box_length: np.ndarray
    box_width: np.ndarray
    agent_type: np.ndarray
    goal: np.ndarray
    mass_kg: np.ndarray
    is_sdc: np.ndarray
    controlled: np.ndarray
    grid_origin: np.ndarray
    grid_nx: np.ndarray
    grid_ny: np.ndarray
    cell_base: np.ndarray
    edge_seg: np.ndarray
    edge_seg_start: np.ndarray
    edge_start: np.ndarray
    edge_items: np.ndarray
    edge_pack: np.ndarray
    obs_seg: np.ndarray
    obs_seg_start: np.ndarray
    obs_type: np.ndarray
    obs_mid: np.ndarray
    obs_len: np.ndarray
    obs_heading: np.ndarray
    obs_start: np.ndarray
    obs_items: np.ndarray
    cell_m: float
    x: np.ndarray = field(init=False)
    y: np.ndarray = field(init=False)
    heading: np.ndarray = field(init=False)
    vx: np.ndarray = field(init=False)
    vy: np.ndarray = field(init=False)
    speed: np.ndarray = field(init=False)
    prev_dx: np.ndarray = field(init=False)
    prev_dy: np.ndarray = field(init=False)
    present: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        n = self.num_agents
        for name in ("x", "y", "heading", "vx", "vy", "speed", "prev_dx", "prev_dy"):
            setattr(self, name, np.zeros(n, np.float64))
        self.present = np.zeros(n, np.bool_)

    def edge_grid(self):
        """The road-edge segments' grid as a `sim.core.arrays.RoadGrid` (off-road tests)."""
        return RoadGrid(self.grid_origin, self.grid_nx, self.grid_ny, self.cell_base, self.cell_m,
                        self.edge_start, self.edge_pack)

    @property
    def num_agents(self) -> int:
        return int(self.world_of.shape[0])

    @property
    def num_worlds(self) -> int:
        return len(self.scenario_ids)

    @property
    def num_steps(self) -> int:
        return int(self.log_x.shape[1])

    def set_from_log(self, t: int, agents: np.ndarray | None = None, dt_s: float = 0.1) -> None:
        """Put agents (all if None) on their logged state at step t; present where valid.

        The previously executed displacement (for the speed constraint) is the logged one into
        step t where both ends are valid, else the logged speed over one step.
        """
        idx = np.arange(self.num_agents) if agents is None else agents
        self.x[idx], self.y[idx] = self.log_x[idx, t], self.log_y[idx, t]
        self.heading[idx] = self.log_heading[idx, t]
        self.vx[idx], self.vy[idx] = self.log_vx[idx, t], self.log_vy[idx, t]
        c, s = pm.cos(self.heading[idx]), pm.sin(self.heading[idx])
        self.speed[idx] = c * self.vx[idx] + s * self.vy[idx]
        self.prev_dx[idx] = self.speed[idx] * dt_s if t == 0 else self._log_dx(idx, t, dt_s)
        self.prev_dy[idx] = 0.0
        self.present[idx] = self.log_valid[idx, t]

    def _log_dx(self, idx: np.ndarray, t: int, dt_s: float) -> np.ndarray:
        ex = self.log_x[idx, t] - self.log_x[idx, t - 1]
        ey = self.log_y[idx, t] - self.log_y[idx, t - 1]
        h = self.log_heading[idx, t - 1]
        dx = pm.cos(h) * ex + pm.sin(h) * ey
        ok = self.log_valid[idx, t] & self.log_valid[idx, t - 1]
        return np.where(ok, dx, self.speed[idx] * dt_s)


def build_world(scenarios: Sequence[Scenario], settings: WorldSettings,
                takes: Sequence[int] | None = None,
                road_cache: dict[str, RoadData] | None = None) -> World:
    """Batch scenarios into one `World`.

    takes[k] caps the controlled agents of scenario k (as chosen by `choose_scenarios`); road data
    is reused from `road_cache` (keyed by scenario id) and added to it when given.
    """
    if not scenarios:
        raise SpicedError("no scenarios to build a world from")
    t_max = max(s.num_steps for s in scenarios)
    if settings.init_step >= t_max - 1:
        raise SpicedError(f"init_step {settings.init_step} leaves no step in logs of {t_max}")
    roads = []
    for s in scenarios:
        rd = road_cache.get(s.scenario_id) if road_cache is not None else None
        if rd is None:
            rd = road_data(s, settings)
            if road_cache is not None:
                road_cache[s.scenario_id] = rd
        roads.append(rd)
    agents = _agent_arrays(scenarios, settings, takes, t_max)
    return World(scenario_ids=[s.scenario_id for s in scenarios], **agents,
                 **_road_arrays(roads), cell_m=settings.cell_m)


def _pad(v: np.ndarray, t_max: int, fill) -> np.ndarray:
    if v.shape[1] == t_max:
        return v
    out = np.full((v.shape[0], t_max), fill, v.dtype)
    out[:, : v.shape[1]] = v
    return out


def _agent_arrays(scenarios, settings, takes, t_max) -> dict:
    counts = np.array([s.num_agents for s in scenarios])
    start = np.zeros(len(scenarios) + 1, np.int64)
    np.cumsum(counts, out=start[1:])

    def cat(name: str, fill=0) -> np.ndarray:
        return np.concatenate([_pad(getattr(s, name), t_max, fill) for s in scenarios])

    controlled = np.zeros(start[-1], np.bool_)
    is_sdc = np.zeros(start[-1], np.bool_)
    for k, s in enumerate(scenarios):
        chosen = controlled_candidates(s, settings)
        if takes is not None:
            chosen = chosen[: takes[k]]
        controlled[start[k] + chosen] = True
        if s.sdc_index >= 0:
            is_sdc[start[k] + s.sdc_index] = True
    length = np.concatenate([s.length for s in scenarios]).astype(np.float64)
    width = np.concatenate([s.width for s in scenarios]).astype(np.float64)
    agent_type = np.concatenate([s.agent_type for s in scenarios])
    return {
        "agent_start": start,
        "world_of": np.repeat(np.arange(len(scenarios), dtype=np.int32), counts),
        "local_index": np.concatenate([np.arange(c) for c in counts]).astype(np.int32),
        "log_x": cat("x"), "log_y": cat("y"), "log_heading": cat("heading"),
        "log_vx": cat("vx"), "log_vy": cat("vy"), "log_valid": cat("valid", False),
        "length": length, "width": width,
        "box_length": length * settings.box_scale, "box_width": width * settings.box_scale,
        "agent_type": agent_type,
        "goal": np.concatenate([s.goal for s in scenarios]).astype(np.float64),
        "mass_kg": agent_mass_kg(agent_type, length, width),
        "is_sdc": is_sdc, "controlled": controlled,
    }


def _concat_csr(starts: list[np.ndarray], items: list[np.ndarray], seg_base: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """One CSR table of the worlds' grids (cells numbered globally, items offset per world)."""
    item_base = np.concatenate([[0], np.cumsum([len(v) for v in items])[:-1]])
    all_items = np.concatenate([v + b for v, b in zip(items, seg_base, strict=True)])
    all_start = np.concatenate([*(v[:-1] + b for v, b in zip(starts, item_base, strict=True)),
                                [len(all_items)]])
    return all_start.astype(np.int64), all_items.astype(np.int32)


def _road_arrays(roads: list[RoadData]) -> dict:
    cells = np.array([rd.nx * rd.ny for rd in roads], np.int64)
    cell_base = np.zeros(len(roads), np.int64)
    cell_base[1:] = np.cumsum(cells)[:-1]
    out = {"grid_origin": np.array([[rd.origin_x, rd.origin_y] for rd in roads], np.float64),
           "grid_nx": np.array([rd.nx for rd in roads], np.int64),
           "grid_ny": np.array([rd.ny for rd in roads], np.int64), "cell_base": cell_base}
    for kind in ("edge", "obs"):
        seg = [getattr(rd, f"{kind}_seg") for rd in roads]
        seg_base = np.concatenate([[0], np.cumsum([len(v) for v in seg])[:-1]]).astype(np.int64)
        out[f"{kind}_seg"] = np.concatenate(seg)
        out[f"{kind}_seg_start"] = np.append(seg_base, len(out[f"{kind}_seg"]))
        out[f"{kind}_start"], out[f"{kind}_items"] = _concat_csr(
            [getattr(rd, f"{kind}_start") for rd in roads],
            [getattr(rd, f"{kind}_items") for rd in roads], seg_base)
    # Edge segments copied in table order: an off-road test reads each cell's run contiguously.
    out["edge_pack"] = out["edge_seg"][out["edge_items"]]
    seg = out["obs_seg"]
    out["obs_type"] = np.concatenate([rd.obs_type for rd in roads])
    out["obs_mid"] = 0.5 * (seg[:, :2] + seg[:, 2:])
    out["obs_len"] = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    out["obs_heading"] = pm.arctan2(seg[:, 3] - seg[:, 1], seg[:, 2] - seg[:, 0])
    return out
