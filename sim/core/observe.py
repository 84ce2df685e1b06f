"""Ego-frame observations (DESIGN section 4) written into a preallocated float32 buffer.

One row of 11 + 7 * 31 + 7 * 128 = 1124 values per observed agent, zero-padded:
  ego (11):        kl coef, collision weight, off-road weight, goal weight, goal dx * 0.005,
                   goal dy * 0.005, signed speed / 100, width / 15, length / 30, collision flag,
                   type / 3
  partners (31x7): the other present agents of its world within 50 m, nearest first:
                   dx * 0.02, dy * 0.02, width / 15, length / 30, cos and sin of the relative
                   heading, signed speed / 100
  roads (128x7):   observed road segments (lanes, lines, edges) whose midpoint lies in the
                   21 x 21 grid cells around the agent's cell, taken ring by ring of cells
                   (nearest ring first; in a ring: bottom row, top row, left column, right
                   column, each in grid order): midpoint dx * 0.02, dy * 0.02, length / 100,
                   width / 100, cos and sin of the relative heading, type (0 lane, 1 line,
                   2 edge)
Positions are in the agent's frame (x forward, y left). Rows of agents that are not observed
(removed, absent, done) are all zeros. `ObservationLayout` names every slice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from sim import portable_math as pm
from sim.core.arrays import RoadGrid, agent_state, present_scratch, world_index

EGO_FIELDS = ("kl_coef", "collision_weight", "offroad_weight", "goal_weight", "goal_dx",
              "goal_dy", "speed", "width", "length", "collided", "agent_type")
PARTNER_FIELDS = ("dx", "dy", "width", "length", "cos_heading", "sin_heading", "speed")
ROAD_FIELDS = ("mid_dx", "mid_dy", "length", "width", "cos_heading", "sin_heading", "type")
MAX_PARTNERS = 31
MAX_ROADS = 128
PARTNER_RADIUS_M = 50.0
ROAD_GRID_CELLS = 21
# Polyline segments have no width; every observed segment gets this nominal line width.
ROAD_SEGMENT_WIDTH_M = 0.1
# A cell index no agent is ever in: marks a road window as not yet built.
_NO_CELL = np.iinfo(np.int64).min


def prefer_threading_layer() -> None:
    """Prefer numba's TBB threading layer, else workqueue, unless the user chose one
    (NUMBA_THREADING_LAYER).

    On this small shared CPU the OpenMP layer's spinning threads stall when another process
    holds a core (`spiced bench sim`: 25k agent-steps/s on OpenMP against 122k on workqueue,
    both cores busy elsewhere). TBB steals the work of a thread that lost its core and runs
    part of each kernel on the calling thread: 430-540k against 230-310k on workqueue on a
    quiet machine, and no worse with a competing process. Only effective before numba's
    thread pool starts.
    """
    import os

    import numba

    # Also when the user asked for tbb: without it that choice fails to load.
    _preload_tbb()
    if "NUMBA_THREADING_LAYER" in os.environ:
        return
    numba.config.THREADING_LAYER = "default"
    numba.config.THREADING_LAYER_PRIORITY = ["tbb", "workqueue", "omp"]


def _preload_tbb() -> None:
    # pip's `tbb` puts libtbb.so.12 in the environment's lib/, where the dynamic linker does
    # not look; loaded here first, it satisfies numba's TBB pool. Without it numba falls back.
    import ctypes
    import os
    import sys

    for path in ("libtbb.so.12", os.path.join(sys.prefix, "lib", "libtbb.so.12")):
        try:
            ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            return
        except OSError:
            continue


# At import, before any parallel kernel of the process can start numba's thread pool.
prefer_threading_layer()


@dataclass(frozen=True)
class ObservationLayout:
    """Where each part of an observation row lives, so policies never hard-code offsets."""

    partners: int = MAX_PARTNERS
    roads: int = MAX_ROADS

    @property
    def ego_dim(self) -> int:
        return len(EGO_FIELDS)

    @property
    def partner_dim(self) -> int:
        return len(PARTNER_FIELDS)

    @property
    def road_dim(self) -> int:
        return len(ROAD_FIELDS)

    @property
    def ego(self) -> slice:
        return slice(0, self.ego_dim)

    @property
    def partner_slice(self) -> slice:
        return slice(self.ego_dim, self.ego_dim + self.partners * self.partner_dim)

    @property
    def road_slice(self) -> slice:
        return slice(self.partner_slice.stop, self.partner_slice.stop + self.roads * self.road_dim)

    @property
    def dim(self) -> int:
        return self.road_slice.stop

    def ego_index(self, name: str) -> int:
        return EGO_FIELDS.index(name)

    def partner_view(self, obs: np.ndarray) -> np.ndarray:
        """[..., partners, 7] view of a [..., dim] observation array."""
        return obs[..., self.partner_slice].reshape(*obs.shape[:-1], self.partners,
                                                    self.partner_dim)

    def road_view(self, obs: np.ndarray) -> np.ndarray:
        """[..., roads, 7] view of a [..., dim] observation array."""
        return obs[..., self.road_slice].reshape(*obs.shape[:-1], self.roads, self.road_dim)

    def describe(self) -> dict:
        return {"dim": self.dim, "ego": [self.ego.start, self.ego.stop, list(EGO_FIELDS)],
                "partners": [self.partner_slice.start, self.partner_slice.stop, self.partners,
                             list(PARTNER_FIELDS)],
                "roads": [self.road_slice.start, self.road_slice.stop, self.roads,
                          list(ROAD_FIELDS)]}


LAYOUT = ObservationLayout()
OBS_DIM = LAYOUT.dim


@njit(cache=True, error_model="numpy", fastmath=True)
def _insert_partner(j, d2, idx, dist, count):
    # Keep the MAX_PARTNERS nearest in ascending order; ties keep the lower index first.
    # When full, the last one drops out: it is the slot the shift starts from.
    n = idx.shape[0]
    if count == n and d2 >= dist[n - 1]:
        return count
    pos = count if count < n else n - 1
    while pos > 0 and dist[pos - 1] > d2:
        idx[pos], dist[pos] = idx[pos - 1], dist[pos - 1]
        pos -= 1
    idx[pos], dist[pos] = j, d2
    return min(count + 1, n)


@njit(cache=True, error_model="numpy", fastmath=True)
def _ego_block(i, row, x, y, heading, speed, length, width, agent_type, goal, kl_coef,
               w_collision, w_offroad, w_goal, collision):
    c, s = math.cos(heading[i]), math.sin(heading[i])
    gx, gy = goal[i, 0] - x[i], goal[i, 1] - y[i]
    row[0], row[1], row[2], row[3] = kl_coef[i], w_collision[i], w_offroad[i], w_goal[i]
    row[4] = (c * gx + s * gy) * 0.005
    row[5] = (-s * gx + c * gy) * 0.005
    row[6] = speed[i] / 100.0
    row[7] = width[i] / 15.0
    row[8] = length[i] / 30.0
    row[9] = 1.0 if collision[i] else 0.0
    row[10] = agent_type[i] / 3.0


@njit(cache=True, error_model="numpy", fastmath=True)
def _partner_block(i, row, lo, hi, present_x, present_y, present_idx, x, y, cos_h, sin_h, speed,
                   length, width, idx, dist):
    # present_*[lo:hi]: position and index of the present agents of i's world, in index order.
    count = 0
    r2 = PARTNER_RADIUS_M * PARTNER_RADIUS_M
    xi, yi = x[i], y[i]
    for q in range(lo, hi):
        d2 = (present_x[q] - xi) ** 2 + (present_y[q] - yi) ** 2
        if d2 < r2:
            j = present_idx[q]
            if j != i:
                count = _insert_partner(j, d2, idx, dist, count)
    c, s = cos_h[i], sin_h[i]
    base = len(EGO_FIELDS)
    for k in range(count):
        j = idx[k]
        # Loads before stores, as in `_take_run`.
        ex, ey = x[j] - xi, y[j] - yi
        cos_j, sin_j = cos_h[j], sin_h[j]
        width_j, length_j, speed_j = width[j], length[j], speed[j]
        o = base + 7 * k
        row[o] = (c * ex + s * ey) * 0.02
        row[o + 1] = (-s * ex + c * ey) * 0.02
        row[o + 2] = width_j / 15.0
        row[o + 3] = length_j / 30.0
        # cos and sin of heading_j - heading_i by the angle-difference identities.
        row[o + 4] = cos_j * c + sin_j * s
        row[o + 5] = sin_j * c - cos_j * s
        row[o + 6] = speed_j / 100.0
    row[base + 7 * count:base + 7 * MAX_PARTNERS] = 0.0


@njit(cache=True, error_model="numpy", fastmath=True)
def _take_items(lo, hi, count, window):
    # Append the table positions lo..hi-1 (one run of cells) after the `count` already taken.
    stop = min(hi, lo + MAX_ROADS - count)
    for m in range(lo, stop):
        window[count] = m
        count += 1
    return count


@njit(cache=True, error_model="numpy", fastmath=True)
def _window_segments(w, cix, ciy, grid_nx, grid_ny, cell_base, cell_start, window):
    # Table positions of the first MAX_ROADS segments of the 21 x 21 cells around cell
    # (cix, ciy) into window; -> their count. Square rings of cells, nearest ring first; in a
    # ring the bottom and top rows are one run of the row-major table each, the left and right
    # columns a run per cell.
    nx, ny, cb = grid_nx[w], grid_ny[w], cell_base[w]
    count = 0
    for r in range(ROAD_GRID_CELLS // 2 + 1):
        x0, x1 = max(cix - r, 0), min(cix + r, nx - 1)
        for iy in (ciy - r, ciy + r):
            if 0 <= iy < ny and x0 <= x1 and count < MAX_ROADS:
                count = _take_items(cell_start[cb + iy * nx + x0],
                                    cell_start[cb + iy * nx + x1 + 1], count, window)
            if r == 0:
                break
        y0, y1 = max(ciy - r + 1, 0), min(ciy + r - 1, ny - 1)
        for ix in (cix - r, cix + r):
            if r == 0 or not 0 <= ix < nx:
                continue
            for iy in range(y0, y1 + 1):
                if count >= MAX_ROADS:
                    break
                cell = cb + iy * nx + ix
                count = _take_items(cell_start[cell], cell_start[cell + 1], count, window)
    return count


@njit(cache=True, error_model="numpy", fastmath=True)
def _road_block(i, w, row, x, y, cos_h, sin_h, grid_origin, grid_nx, grid_ny, cell_base, cell_m,
                cell_start, pack, window, window_key):
    # The segments seen from a cell are the same for every agent in it: the list is rebuilt
    # only when the agent enters another cell (window_key: the cell it was built for, and its
    # length). The ring walk is many short, unpredictable loops; the rows below are one.
    xi, yi = x[i], y[i]
    cix = int(math.floor((xi - grid_origin[w, 0]) / cell_m))
    ciy = int(math.floor((yi - grid_origin[w, 1]) / cell_m))
    if window_key[0] != cix or window_key[1] != ciy:
        window_key[2] = _window_segments(w, cix, ciy, grid_nx, grid_ny, cell_base, cell_start,
                                         window)
        window_key[0], window_key[1] = cix, ciy
    count = window_key[2]
    c, s = cos_h[i], sin_h[i]
    base = len(EGO_FIELDS) + 7 * MAX_PARTNERS
    o = base
    for q in range(count):
        m = window[q]
        # Every load before the first store: a store into `row` may alias `pack` for all the
        # compiler knows, and would force reloads.
        ex, ey = pack[m, 0] - xi, pack[m, 1] - yi
        length, cos_g, sin_g, kind = pack[m, 2], pack[m, 3], pack[m, 4], pack[m, 5]
        row[o] = (c * ex + s * ey) * 0.02
        row[o + 1] = (-s * ex + c * ey) * 0.02
        row[o + 2] = length
        row[o + 3] = ROAD_SEGMENT_WIDTH_M / 100.0
        row[o + 4] = cos_g * c + sin_g * s
        row[o + 5] = sin_g * c - cos_g * s
        row[o + 6] = kind
        o += 7
    row[o:base + 7 * MAX_ROADS] = 0.0


@njit(cache=True, error_model="numpy", fastmath=True)
def _present_of_world(w, agent_start, present, x, y, heading, cos_h, sin_h, present_x, present_y,
                      present_idx, present_end):
    # The present agents of world w, compacted in index order from agent_start[w] on, so the
    # partner search reads only them, contiguously; their heading's cos and sin.
    n = agent_start[w]
    for j in range(agent_start[w], agent_start[w + 1]):
        if present[j]:
            cos_h[j], sin_h[j] = math.cos(heading[j]), math.sin(heading[j])
            present_x[n], present_y[n], present_idx[n] = x[j], y[j], j
            n += 1
    present_end[w] = n


class ObservedBodies(NamedTuple):
    """What an observation shows of each agent besides its state."""

    length: np.ndarray      # float64 [N], m (as logged)
    width: np.ndarray       # float64 [N], m
    agent_type: np.ndarray  # int8 [N]
    goal: np.ndarray        # float64 [N, 2], m


class EgoWeights(NamedTuple):
    """The reward settings each agent sees in its ego block, float64 [N]."""

    kl_coef: np.ndarray
    w_collision: np.ndarray
    w_offroad: np.ndarray
    w_goal: np.ndarray


class ObserveScratch(NamedTuple):
    """Per-observer buffers of `observe`.

    window int64 [K, 128] and window_key int64 [K, 3]: per observed agent, the table positions
    of the segments it sees from cell (window_key[k, 0], window_key[k, 1]), window_key[k, 2]
    of them; kept between calls for the same world, rebuilt where the agent's cell differs
    (start with keys no cell has, see `Observer`). Overwritten: idx int64 [K, 31], dist
    float64 [K, 31] (partner search); cos_h, sin_h float64 [N] (set for present agents only:
    nobody else is read).
    """

    window: np.ndarray
    window_key: np.ndarray
    idx: np.ndarray
    dist: np.ndarray
    cos_h: np.ndarray
    sin_h: np.ndarray


@njit(cache=True, parallel=True, error_model="numpy", fastmath=True)
def observe(agents, observed, out, worlds, state, bodies, collision, weights, roads, scratch,
            present_scratch):
    """Observation rows out[k] of agents[k] (global indices); zeros where not observed[k].

    worlds `WorldIndex`, state `AgentState`, bodies `ObservedBodies`, collision bool [N],
    weights `EgoWeights`; roads `RoadGrid` of the observed segments, whose pack float64 [M, 6]
    holds the segments of its items in table order (midpoint x, y, length / 100, cos and sin
    of the heading, type), so a run of cells reads contiguous memory (see `pack_segments`).
    scratch `ObserveScratch` (window and window_key are kept between calls, the rest is
    overwritten); present_scratch `PresentScratch` (overwritten; its radius is unused), the
    present agents of each world (see `_present_of_world`).
    """
    agent_start, world_of = worlds.agent_start, worlds.world_of
    x, y, heading, speed, present = state.x, state.y, state.heading, state.speed, state.present
    length, width, agent_type, goal = bodies.length, bodies.width, bodies.agent_type, bodies.goal
    kl_coef, w_collision = weights.kl_coef, weights.w_collision
    w_offroad, w_goal = weights.w_offroad, weights.w_goal
    grid_origin, grid_nx, grid_ny, cell_base = roads.origin, roads.nx, roads.ny, roads.cell_base
    cell_m, cell_start, pack = roads.cell_m, roads.cell_start, roads.pack
    window, window_key = scratch.window, scratch.window_key
    scratch_idx, scratch_dist, cos_h, sin_h = scratch.idx, scratch.dist, scratch.cos_h, \
        scratch.sin_h
    present_x, present_y = present_scratch.px, present_scratch.py
    present_idx, present_end = present_scratch.idx, present_scratch.end
    for w in prange(agent_start.shape[0] - 1):
        _present_of_world(w, agent_start, present, x, y, heading, cos_h, sin_h, present_x,
                          present_y, present_idx, present_end)
    for k in prange(agents.shape[0]):
        row = out[k]
        if not observed[k]:
            row[:] = 0.0
            continue
        i = agents[k]
        w = world_of[i]
        _ego_block(i, row, x, y, heading, speed, length, width, agent_type, goal, kl_coef,
                   w_collision, w_offroad, w_goal, collision)
        _partner_block(i, row, agent_start[w], present_end[w], present_x, present_y,
                       present_idx, x, y, cos_h, sin_h, speed, length, width, scratch_idx[k],
                       scratch_dist[k])
        _road_block(i, w, row, x, y, cos_h, sin_h, grid_origin, grid_nx, grid_ny, cell_base,
                    cell_m, cell_start, pack, window[k], window_key[k])


def pack_segments(world, items: np.ndarray) -> np.ndarray:
    """float64 [M, 6] of the observed segments items[m] in table order: midpoint x, y,
    length / 100, cos and sin of the heading, type."""
    pack = np.empty((len(items), 6), np.float64)
    pack[:, :2] = world.obs_mid[items]
    pack[:, 2] = world.obs_len[items] / 100.0
    heading = world.obs_heading[items]
    pack[:, 3], pack[:, 4] = pm.cos(heading), pm.sin(heading)
    pack[:, 5] = world.obs_type[items]
    return pack


class Observer:
    """Preallocated buffers and the call into `observe` for a fixed set of observed agents."""

    def __init__(self, agents: np.ndarray):
        self.agents = np.ascontiguousarray(agents, np.int64)
        k = len(self.agents)
        self.buffer = np.zeros((k, OBS_DIM), np.float32)
        self._idx = np.zeros((k, MAX_PARTNERS), np.int64)
        self._dist = np.zeros((k, MAX_PARTNERS), np.float64)
        self._scratch: ObserveScratch | None = None
        self._present = present_scratch(0, 0)
        self._pack: tuple | None = None
        self._window = np.zeros((k, MAX_ROADS), np.int64)
        self._window_key = np.full((k, 3), _NO_CELL, np.int64)

    def __call__(self, world, observed: np.ndarray, collision: np.ndarray, kl_coef: np.ndarray,
                 w_collision: np.ndarray, w_offroad: np.ndarray, w_goal: np.ndarray
                 ) -> np.ndarray:
        """Fill and return the buffer [K, 1124] (reused between calls)."""
        n = world.num_agents
        if self._scratch is None or self._scratch.cos_h.shape[0] != n:
            self._scratch = ObserveScratch(self._window, self._window_key, self._idx,
                                           self._dist, np.zeros(n), np.zeros(n))
        if self._present.px.shape[0] != n or self._present.end.shape[0] != world.num_worlds:
            self._present = present_scratch(n, world.num_worlds)
        # The roads of a world never change: pack them once per world.
        if self._pack is None or self._pack[0] is not world.obs_items:
            self._pack = (world.obs_items, pack_segments(world, world.obs_items))
            self._window_key[:] = _NO_CELL
        roads = RoadGrid(world.grid_origin, world.grid_nx, world.grid_ny, world.cell_base,
                         world.cell_m, world.obs_start, self._pack[1])
        observe(self.agents, observed, self.buffer, world_index(world), agent_state(world),
                ObservedBodies(world.length, world.width, world.agent_type, world.goal),
                collision, EgoWeights(kl_coef, w_collision, w_offroad, w_goal), roads,
                self._scratch, self._present)
        return self.buffer
