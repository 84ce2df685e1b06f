"""Per-step events (collision, off-road, goal, at-fault, delta-v), sparse reward and done rules.

Events of agent i at one step, for the tracked agents only (others are left untouched):
  collision       bool    its box overlaps the box of another present agent of its world
  offroad         bool    an edge of its box crosses a road-edge segment (`offroad_check[i]`)
  goal_reached    bool    its centre is within `goal_radius_m` of its goal
  at_fault_collision bool in some collision, the partner j is in front of i (offset . heading_i
                          > 0, offset = p_j - p_i) and i moves toward it (v_i . offset > 0):
                          the NAVSIM rule
  delta_v_mps     float64 the largest delta-v i takes over its collisions this step:
                          m_j / (m_i + m_j) (1 + e) max(0, (v_i - v_j) . n), n = unit vector
                          from i to j, so it is the closing speed that counts (zero when moving
                          apart); 0 without collision
  at_fault_delta_v_mps float64 the same, over the collisions where i is at fault
  partner         int64   the first agent i collides with (global index), -1 if none

The four flags keep their names (`EVENT_NAMES`) from these arrays through the simulator's step
info, the trainer's step info and the recorded rollout to the per-episode metrics of the same
names (sim.core.metrics) in the evaluation records and the reports' columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple, get_args

import numpy as np
from numba import njit, prange

from sim.core.arrays import agent_state, present_scratch, world_index
from sim.errors import SpicedError
from sim.geometry import box_corner_points, boxes_overlap, corners_edge_crosses_segment

EventName = Literal["collision", "offroad", "goal_reached", "at_fault_collision"]
EVENT_NAMES: tuple[EventName, ...] = get_args(EventName)
EventBehaviour = Literal["continue", "stop", "remove"]
RESTITUTION = 0.1


@dataclass(frozen=True)
class EventSettings:
    """Reward weights and what happens to an agent after an event."""

    goal_weight: float = field(default=1.0, metadata={"description": "reward for the goal"})
    collision_weight: float = field(
        default=-1.0, metadata={"description": "reward once per collision event (a run of "
                                "steps in contact)"})
    offroad_weight: float = field(
        default=-1.0, metadata={"description": "reward once per off-road event (a run of "
                                "steps crossing a road edge)"})
    goal_radius_m: float = field(default=2.0, metadata={"description": "goal reached within, m"})
    goal_done: bool = field(
        default=True, metadata={"description": "reaching the goal ends the agent's episode; "
                                "False: it drives on (rewarded at each step at the goal), as "
                                "replays of whole logs need"})
    goal_remove: bool = field(
        default=True, metadata={"description": "remove agents from the scene at their goal"})
    collision_behaviour: EventBehaviour = field(
        default="continue", metadata={"description": "after a collision: go on, stop (done, "
                                      "frozen in place) or remove (done, out of the scene); "
                                      "PufferDrive's ignore / stop / remove"})
    offroad_behaviour: EventBehaviour = field(
        default="continue", metadata={"description": "after going off-road, as above"})
    offroad_types: tuple[int, ...] = field(
        default=(1, 3), metadata={"description": "agent types checked for off-road (pedestrians "
                                  "walk beyond road edges)"})
    restitution: float = field(default=RESTITUTION,
                               metadata={"description": "coefficient e of the delta-v formula"})

    def __post_init__(self) -> None:
        if self.goal_radius_m <= 0:
            raise SpicedError("goal_radius_m must be > 0")
        for name in ("collision_behaviour", "offroad_behaviour"):
            if getattr(self, name) not in ("continue", "stop", "remove"):
                raise SpicedError(f"{name} must be continue, stop or remove")


BEHAVIOUR_CODE = {"continue": 0, "stop": 1, "remove": 2}


@njit(cache=True)
def pair_delta_v(m_i, m_j, vxi, vyi, vxj, vyj, nx, ny, restitution):
    """Delta-v (m/s) of agent i hit by j; n = (nx, ny) the unit vector from i to j."""
    closing = (vxi - vxj) * nx + (vyi - vyj) * ny
    return m_j / (m_i + m_j) * (1.0 + restitution) * max(0.0, closing)


@njit(cache=True)
def _present_of_world(w, agent_start, present, x, y, radius, present_x, present_y, present_r,
                      present_idx, present_end):
    # The present agents of world w, compacted in index order from agent_start[w] on, so the
    # collision search reads only them, contiguously.
    n = agent_start[w]
    for j in range(agent_start[w], agent_start[w + 1]):
        if present[j]:
            present_x[n], present_y[n], present_r[n], present_idx[n] = x[j], y[j], radius[j], j
            n += 1
    present_end[w] = n


@njit(cache=True)
def _collisions_of(i, lo, hi, present_x, present_y, present_r, present_idx, x, y, heading, vx, vy,
                   box_length, box_width, radius, mass, restitution):
    # present_*[lo:hi]: the present agents of i's world (see `_present_of_world`).
    collided, at_fault, partner = False, False, -1
    dv_max, dv_fault = 0.0, 0.0
    xi, yi, ri = x[i], y[i], radius[i]
    for q in range(lo, hi):
        ox, oy = present_x[q] - xi, present_y[q] - yi
        reach = ri + present_r[q]
        if ox * ox + oy * oy > reach * reach:
            continue
        j = present_idx[q]
        if j == i:
            continue
        if not boxes_overlap(x[i], y[i], heading[i], box_length[i], box_width[i],
                             x[j], y[j], heading[j], box_length[j], box_width[j]):
            continue
        if not collided:
            partner = j
        collided = True
        dist = math.sqrt(ox * ox + oy * oy)
        nx, ny = (ox / dist, oy / dist) if dist > 0 else (0.0, 0.0)
        dv = pair_delta_v(mass[i], mass[j], vx[i], vy[i], vx[j], vy[j], nx, ny, restitution)
        dv_max = max(dv_max, dv)
        front = ox * math.cos(heading[i]) + oy * math.sin(heading[i]) > 0
        toward = vx[i] * ox + vy[i] * oy > 0
        if front and toward:
            at_fault = True
            dv_fault = max(dv_fault, dv)
    return collided, at_fault, partner, dv_max, dv_fault


@njit(cache=True)
def _offroad_of(i, w, x, y, heading, box_length, box_width, grid_origin, grid_nx,
                grid_ny, cell_base, cell_m, edge_start, edge_pack):
    nx, ny = grid_nx[w], grid_ny[w]
    ox, oy = grid_origin[w, 0], grid_origin[w, 1]
    # The box's corners, once for all its candidate segments, and its axis-aligned bounding box
    # (half extents along x and y).
    c, s = math.cos(heading[i]), math.sin(heading[i])
    corners = box_corner_points(x[i], y[i], c, s, box_length[i], box_width[i])
    ac, as_ = abs(c), abs(s)
    hl, hw = 0.5 * box_length[i], 0.5 * box_width[i]
    ex, ey = ac * hl + as_ * hw, as_ * hl + ac * hw
    ix0 = min(max(int(math.floor((x[i] - ex - ox) / cell_m)), 0), nx - 1)
    ix1 = min(max(int(math.floor((x[i] + ex - ox) / cell_m)), 0), nx - 1)
    iy0 = min(max(int(math.floor((y[i] - ey - oy) / cell_m)), 0), ny - 1)
    iy1 = min(max(int(math.floor((y[i] + ey - oy) / cell_m)), 0), ny - 1)
    for iy in range(iy0, iy1 + 1):
        for ix in range(ix0, ix1 + 1):
            cell = cell_base[w] + iy * nx + ix
            for k in range(edge_start[cell], edge_start[cell + 1]):
                # Cheap exact rejection: segment and box bounding boxes apart.
                if (max(edge_pack[k, 0], edge_pack[k, 2]) < x[i] - ex
                        or min(edge_pack[k, 0], edge_pack[k, 2]) > x[i] + ex
                        or max(edge_pack[k, 1], edge_pack[k, 3]) < y[i] - ey
                        or min(edge_pack[k, 1], edge_pack[k, 3]) > y[i] + ey):
                    continue
                if corners_edge_crosses_segment(corners, edge_pack[k, 0], edge_pack[k, 1],
                                                edge_pack[k, 2], edge_pack[k, 3]):
                    return True
    return False


class EventBodies(NamedTuple):
    """What the event tests need of each agent's body."""

    box_length: np.ndarray     # float64 [N], m (scaled box)
    box_width: np.ndarray      # float64 [N], m
    radius: np.ndarray         # float64 [N], half the box diagonal: a cheap first rejection
    mass: np.ndarray           # float64 [N], kg
    offroad_check: np.ndarray  # bool [N]: agents whose off-road is tested


@njit(cache=True, parallel=True)
def compute_events(tracked, worlds, state, bodies, goal, goal_radius_m, restitution, edges, out,
                   scratch):
    """Events of agents `tracked` [K] (global indices) into the per-agent arrays of `out` [N].

    worlds `WorldIndex`, state `AgentState`, bodies `EventBodies`, goal float64 [N, 2],
    edges `RoadGrid` of the edge segments (pack: `World.edge_pack`, x0, y0, x1, y1), out
    `Events`, scratch `PresentScratch` (overwritten, see `_present_of_world`).
    Absent tracked agents get no events.
    """
    agent_start, world_of = worlds.agent_start, worlds.world_of
    x, y, heading, vx, vy = state.x, state.y, state.heading, state.vx, state.vy
    present = state.present
    box_length, box_width, radius = bodies.box_length, bodies.box_width, bodies.radius
    mass, offroad_check = bodies.mass, bodies.offroad_check
    grid_origin, grid_nx, grid_ny = edges.origin, edges.nx, edges.ny
    cell_base, cell_m, edge_start, edge_pack = edges.cell_base, edges.cell_m, edges.cell_start, \
        edges.pack
    collision, offroad, goal_reached = out.collision, out.offroad, out.goal_reached
    at_fault = out.at_fault_collision
    delta_v, at_fault_delta_v, partner = out.delta_v_mps, out.at_fault_delta_v_mps, out.partner
    present_x, present_y, present_r = scratch.px, scratch.py, scratch.pr
    present_idx, present_end = scratch.idx, scratch.end
    for w in prange(agent_start.shape[0] - 1):
        _present_of_world(w, agent_start, present, x, y, radius, present_x, present_y, present_r,
                          present_idx, present_end)
    for k in prange(tracked.shape[0]):
        i = tracked[k]
        if not present[i]:
            collision[i] = offroad[i] = goal_reached[i] = at_fault[i] = False
            delta_v[i] = at_fault_delta_v[i] = 0.0
            partner[i] = -1
            continue
        w = world_of[i]
        c, f, p, dv, dvf = _collisions_of(i, agent_start[w], present_end[w], present_x,
                                          present_y, present_r, present_idx, x, y, heading, vx,
                                          vy, box_length, box_width, radius, mass, restitution)
        collision[i], at_fault[i], partner[i], delta_v[i], at_fault_delta_v[i] = c, f, p, dv, dvf
        offroad[i] = offroad_check[i] and _offroad_of(
            i, w, x, y, heading, box_length, box_width, grid_origin, grid_nx, grid_ny,
            cell_base, cell_m, edge_start, edge_pack)
        gx, gy = x[i] - goal[i, 0], y[i] - goal[i, 1]
        goal_reached[i] = gx * gx + gy * gy <= goal_radius_m * goal_radius_m


@njit(cache=True)
def _finish(i, remove, done, present, vx, vy, speed):
    done[i] = True
    if remove:
        present[i] = False
    # A done agent left in the scene stands still as an obstacle.
    vx[i] = vy[i] = speed[i] = 0.0


class RewardedEvents(NamedTuple):
    """The event flags of one step that pay a reward or end an episode (`Events.rewarded`)."""

    collision: np.ndarray     # bool [N]
    offroad: np.ndarray       # bool [N]
    goal_reached: np.ndarray  # bool [N]


class PreviousEvents(NamedTuple):
    """The event flags of the previous step (False at an episode's start)."""

    collision: np.ndarray  # bool [N]
    offroad: np.ndarray    # bool [N]


class RewardWeights(NamedTuple):
    """Per-agent reward of each event (`EventSettings`' weights, one value per agent)."""

    goal: np.ndarray       # float64 [N]
    collision: np.ndarray  # float64 [N], paid once per collision event
    offroad: np.ndarray    # float64 [N], paid once per off-road event


class DoneRules(NamedTuple):
    """What ends an agent's episode (`done_rules` of `EventSettings`)."""

    goal_done: bool      # the goal ends it
    goal_remove: bool    # ... and removes the agent from the scene
    collision_code: int  # after a collision: 0 continue, 1 stop, 2 remove
    offroad_code: int    # after going off-road: as above


def done_rules(settings: EventSettings) -> DoneRules:
    return DoneRules(settings.goal_done, settings.goal_remove,
                     BEHAVIOUR_CODE[settings.collision_behaviour],
                     BEHAVIOUR_CODE[settings.offroad_behaviour])


@njit(cache=True)
def apply_rewards(agents, events, previous, weights, rules, done, state, reward):
    """Reward of agents [K] (global indices) into reward[K]; update done [N] and, of `state`
    (`AgentState`), present and velocities [N].

    events `RewardedEvents` of this step, previous `PreviousEvents`, weights `RewardWeights`, rules
    `DoneRules`. A collision or off-road *event* is a run of consecutive steps with the flag
    set; its penalty is paid once, at the run's first step, so an agent that stays in contact,
    or drives on across an edge, is not charged again per step. Done agents get 0 and stay
    done; a done agent left in the scene stands still.
    """
    collision, offroad, goal_reached = events.collision, events.offroad, events.goal_reached
    was_collision, was_offroad = previous.collision, previous.offroad
    w_goal, w_collision, w_offroad = weights.goal, weights.collision, weights.offroad
    goal_done, goal_remove = rules.goal_done, rules.goal_remove
    collision_code, offroad_code = rules.collision_code, rules.offroad_code
    present, vx, vy, speed = state.present, state.vx, state.vy, state.speed
    for k in range(agents.shape[0]):
        i = agents[k]
        if done[i]:
            reward[k] = 0.0
            continue
        new_collision = collision[i] and not was_collision[i]
        new_offroad = offroad[i] and not was_offroad[i]
        reward[k] = (w_goal[i] * goal_reached[i] + w_collision[i] * new_collision
                     + w_offroad[i] * new_offroad)
        if goal_reached[i] and goal_done:
            _finish(i, goal_remove, done, present, vx, vy, speed)
        if collision[i] and collision_code > 0:
            _finish(i, collision_code == 2 or not present[i], done, present, vx, vy, speed)
        if offroad[i] and offroad_code > 0:
            _finish(i, offroad_code == 2 or not present[i], done, present, vx, vy, speed)


def box_radius(length: np.ndarray, width: np.ndarray) -> np.ndarray:
    return 0.5 * np.hypot(length, width)


class Events(NamedTuple):
    """Per-agent event arrays [N] of the current step (see the module docstring); a named tuple,
    so `compute_events` writes into it directly."""

    collision: np.ndarray
    offroad: np.ndarray
    goal_reached: np.ndarray
    at_fault_collision: np.ndarray
    delta_v_mps: np.ndarray
    at_fault_delta_v_mps: np.ndarray
    partner: np.ndarray

    @classmethod
    def zeros(cls, n: int) -> Events:
        flags = [np.zeros(n, np.bool_) for _ in range(4)]
        return cls(*flags, np.zeros(n), np.zeros(n), np.full(n, -1, np.int64))

    def rewarded(self) -> RewardedEvents:
        return RewardedEvents(self.collision, self.offroad, self.goal_reached)

    def clear(self) -> None:
        for name in EVENT_NAMES:
            getattr(self, name)[:] = False
        self.delta_v_mps[:] = 0.0
        self.at_fault_delta_v_mps[:] = 0.0
        self.partner[:] = -1


def world_events(world, tracked: np.ndarray, events: Events, settings: EventSettings,
                 radius: np.ndarray, offroad_check: np.ndarray) -> None:
    """Compute this step's events of agents `tracked` of a `sim.core.world.World` into `events`."""
    compute_events(tracked, world_index(world), agent_state(world),
                   EventBodies(world.box_length, world.box_width, radius, world.mass_kg,
                               offroad_check),
                   world.goal, settings.goal_radius_m, settings.restitution, world.edge_grid(),
                   events,
                   present_scratch(world.num_agents, world.num_worlds))
