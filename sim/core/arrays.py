"""Named containers of the arrays the simulator's kernels take (numba-compatible named tuples).

A kernel call names what it passes (`observe(..., state=world.state(), ...)`), so two arrays
of the same dtype cannot be swapped without it showing. Named tuples rather than structrefs:
measured on this CPU (numba 0.68, a kernel reading 30 arrays), a call costs 6.6 us with
positional arrays, 22 us with one named tuple of them and 5.4 us with a structref, but a
structref's constructor is compiled in every process (2.4-3.7 s, numba does not cache it) and
its fields cannot be read inside `prange`; the named tuple's 15 us is noise next to a step of
the batched simulator (about 2 ms for 1024 agents). Kernels unpack the fields into locals.
The containers are built where the call is made, so they never hold stale arrays.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class WorldIndex(NamedTuple):
    """Which agents belong to which world."""

    agent_start: np.ndarray  # int64 [W+1]: world w owns agents agent_start[w]:agent_start[w+1]
    world_of: np.ndarray     # int32 [N]


class AgentState(NamedTuple):
    """Dynamic state of every agent (written by the kernels that move agents)."""

    x: np.ndarray        # float64 [N], m
    y: np.ndarray        # float64 [N], m
    heading: np.ndarray  # float64 [N], rad
    vx: np.ndarray       # float64 [N], m/s
    vy: np.ndarray       # float64 [N], m/s
    speed: np.ndarray    # float64 [N], signed forward speed, m/s
    present: np.ndarray  # bool [N], in the scene this step


class LastDisplacement(NamedTuple):
    """The executed delta-local displacement of each agent's last step (the speed constraint's
    reference; the kernels that move agents write it). Apart from `AgentState` because only
    they need it: every field of a named tuple costs time at each kernel call."""

    dx: np.ndarray  # float64 [N], forward, m
    dy: np.ndarray  # float64 [N], lateral, m


class RoadGrid(NamedTuple):
    """A uniform grid per world over one set of road segments, as a CSR table of cells."""

    origin: np.ndarray      # float64 [W, 2], m
    nx: np.ndarray          # int64 [W]
    ny: np.ndarray          # int64 [W]
    cell_base: np.ndarray   # int64 [W]: global number of each world's cell (0, 0)
    cell_m: float           # cell size, m
    cell_start: np.ndarray  # int64 [cells+1]: the items of cell c are pack[cell_start[c]:...]
    pack: np.ndarray        # float64 [M, F]: the segments in table order


class PresentScratch(NamedTuple):
    """Scratch of the present agents of each world, compacted (overwritten by each call)."""

    px: np.ndarray    # float64 [N]
    py: np.ndarray    # float64 [N]
    pr: np.ndarray    # float64 [N]: radius (events) or unused
    idx: np.ndarray   # int64 [N]
    end: np.ndarray   # int64 [W]


def world_index(world) -> WorldIndex:
    return WorldIndex(world.agent_start, world.world_of)


def agent_state(world) -> AgentState:
    return AgentState(world.x, world.y, world.heading, world.vx, world.vy, world.speed,
                      world.present)


def last_displacement(world) -> LastDisplacement:
    return LastDisplacement(world.prev_dx, world.prev_dy)


def present_scratch(n: int, worlds: int) -> PresentScratch:
    return PresentScratch(np.empty(n), np.empty(n), np.empty(n), np.empty(n, np.int64),
                          np.empty(worlds, np.int64))
