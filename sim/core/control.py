"""Non-learned actors: log replay, the expert (inverse dynamics), IDM along the logged path.

All kernels update the world's state arrays in place for a set of agents (global indices).
  log replay: the agent is put on its logged state at step t, present where the log is valid.
  expert:     closed-loop inverse dynamics from the simulated state at t to the logged state at
              t + 1, so discretisation error does not accumulate; where the log at t + 1 is
              missing the agent repeats its last executed displacement.
  IDM:        the agent follows its own logged path (valid logged positions from the start
              step on) with IDM longitudinal control; the leader is the nearest present agent
              whose box centre lies within half the two widths of a path point up to
              `lookahead_m` ahead. An agent whose log starts later enters at its first logged
              state, at its logged speed. An agent logged to the last step stops at the end of
              its path (a standing wall there); one whose log ends earlier (it left the
              sensors' view) drives on and leaves the scene at the end of its path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from sim.core.dynamics import bin_value, delta_local_inverse, snap_to_bin
from sim.geometry import wrap_angle


@dataclass(frozen=True)
class IdmSettings:
    """Intelligent Driver Model parameters (DESIGN section 4 ranges)."""

    min_gap_m: float = field(default=2.0, metadata={"description": "jam distance s0, m"})
    headway_s: float = field(default=1.5, metadata={"description": "time headway T, s"})
    max_accel_mps2: float = field(default=1.5, metadata={"description": "max acceleration a"})
    comfort_decel_mps2: float = field(default=2.5,
                                      metadata={"description": "comfortable braking b"})
    max_decel_mps2: float = field(default=9.0,
                                  metadata={"description": "hardest braking allowed, m/s^2"})
    exponent: float = field(default=4.0, metadata={"description": "free-road exponent delta"})
    lookahead_m: float = field(default=50.0, metadata={"description": "leader search range, m"})
    lateral_margin_m: float = field(
        default=0.5, metadata={"description": "extra lateral slack of the leader test, m"})

    def params(self) -> IdmParams:
        """The settings as the kernel's named tuple."""
        return IdmParams(self.min_gap_m, self.headway_s, self.max_accel_mps2,
                         self.comfort_decel_mps2, self.exponent, self.max_decel_mps2,
                         self.lookahead_m, self.lateral_margin_m)


class IdmParams(NamedTuple):
    """IDM parameters as `step_idm` reads them (see `IdmSettings`)."""

    s0: float           # jam distance, m
    headway: float      # time headway, s
    a_max: float        # max acceleration, m/s^2
    b: float            # comfortable braking, m/s^2
    delta: float        # free-road exponent
    b_max: float        # hardest braking, m/s^2
    lookahead_m: float  # leader search range, m
    margin_m: float     # lateral slack of the leader test, m


class IdmPaths(NamedTuple):
    """Logged paths of the IDM agents (see `logged_paths`, whose dict has these keys)."""

    x: np.ndarray          # float64 [K, T], m
    y: np.ndarray          # float64 [K, T], m
    heading: np.ndarray    # float64 [K, T], rad
    s: np.ndarray          # float64 [K, T], cumulative arc length, m
    n: np.ndarray          # int64 [K], points per path
    v_desired: np.ndarray  # float64 [K], m/s
    spawn: np.ndarray      # int64 [K], first valid log step
    v_spawn: np.ndarray    # float64 [K], m/s
    wall: np.ndarray       # bool [K]


class LogStep(NamedTuple):
    """One logged step of agents [K] (element k for agents[k]; see `log_step`)."""

    x: np.ndarray        # float64 [K], m
    y: np.ndarray        # float64 [K], m
    heading: np.ndarray  # float64 [K], rad
    vx: np.ndarray       # float64 [K], m/s
    vy: np.ndarray       # float64 [K], m/s
    speed: np.ndarray    # float64 [K], signed speed along the heading, m/s
    valid: np.ndarray    # bool [K]


class LogTracks(NamedTuple):
    """The logged poses of every agent over the whole scene (`World.log_*`)."""

    x: np.ndarray        # float [N, T], m
    y: np.ndarray        # float [N, T], m
    heading: np.ndarray  # float [N, T], rad
    valid: np.ndarray    # bool [N, T]


@njit(cache=True)
def replay_log(agents, dt_s, log, state, last):
    """Put agents [K] on their logged state of one step, `log` (`LogStep`, element k for
    agents[k]), in `state` (`AgentState`) and `last` (`LastDisplacement`); absent where the log
    is invalid."""
    log_x, log_y, log_heading, log_vx, log_vy = log.x, log.y, log.heading, log.vx, log.vy
    log_speed, log_valid = log.speed, log.valid
    x, y, heading, vx, vy, speed = state.x, state.y, state.heading, state.vx, state.vy, \
        state.speed
    prev_dx, prev_dy, present = last.dx, last.dy, state.present
    for k in range(agents.shape[0]):
        i = agents[k]
        ok = log_valid[k]
        present[i] = ok
        if not ok:
            continue
        x[i], y[i], heading[i] = log_x[k], log_y[k], log_heading[k]
        vx[i], vy[i] = log_vx[k], log_vy[k]
        speed[i] = log_speed[k]
        prev_dx[i], prev_dy[i] = speed[i] * dt_s, 0.0


@njit(cache=True)
def signed_speed(heading, vx, vy, out):
    """Signed speed (m/s) along the heading of each element of [T, K] logs into out [T, K]."""
    for t in range(heading.shape[0]):
        for k in range(heading.shape[1]):
            h = np.float64(heading[t, k])
            out[t, k] = math.cos(h) * np.float64(vx[t, k]) + math.sin(h) * np.float64(vy[t, k])


def log_rows(world, agents: np.ndarray) -> dict[str, np.ndarray]:
    """The logs of agents [K] step-major ([T, K] each, keys x, y, heading, vx, vy, valid, and
    speed along the heading, computed once): a step's row is one contiguous read for
    `replay_log` (`log_step`)."""
    rows = {name: np.ascontiguousarray(getattr(world, f"log_{name}")[agents].T)
            for name in ("x", "y", "heading", "vx", "vy", "valid")}
    rows["speed"] = np.empty(rows["x"].shape, np.float64)
    signed_speed(rows["heading"], rows["vx"], rows["vy"], rows["speed"])
    return rows


def log_step(rows: dict[str, np.ndarray], index, valid: np.ndarray | None = None) -> LogStep:
    """Element `index` of the arrays of `log_rows` (a step, or a step per agent) as a `LogStep`;
    with `valid`, that instead of the log's own validity."""
    fields = (rows[name][index] for name in LogStep._fields[:-1])
    return LogStep(*fields, rows["valid"][index] if valid is None else valid)


def log_tracks(world) -> LogTracks:
    return LogTracks(world.log_x, world.log_y, world.log_heading, world.log_valid)


@njit(cache=True)
def expert_delta_local(agents, t_next, discrete, grid, log, state, last, out):
    """Delta-local expert actions out[K, 3] driving agents [K] toward their log at t_next.

    grid `ActionBins`, log `LogTracks`, state `AgentState` and last `LastDisplacement` (read
    only). Clipped to the bounds; snapped to the grid's values when `discrete`.
    """
    low, high, bins = grid.low, grid.high, grid.bins
    log_x, log_y, log_heading, log_valid = log.x, log.y, log.heading, log.valid
    x, y, heading, prev_dx, prev_dy = state.x, state.y, state.heading, last.dx, last.dy
    for k in range(agents.shape[0]):
        i = agents[k]
        if t_next < log_x.shape[1] and log_valid[i, t_next]:
            dx, dy, dpsi = delta_local_inverse(x[i], y[i], heading[i], log_x[i, t_next],
                                               log_y[i, t_next], log_heading[i, t_next])
        else:
            dx, dy, dpsi = prev_dx[i], prev_dy[i], 0.0
        a = (dx, dy, dpsi)
        for d in range(3):
            v = min(max(a[d], low[d]), high[d])
            if discrete:
                v = bin_value(snap_to_bin(v, low[d], high[d], bins[d]), low[d], high[d], bins[d])
            out[k, d] = v


def logged_paths(world, agents: np.ndarray, start_step: int) -> dict[str, np.ndarray]:
    """Per-agent logged paths from `start_step` on: arrays [K, T] padded with the last point.

    Keys: x, y, heading, s (cumulative arc length, m), n (points per path, int64 [K]),
    v_desired (the fastest logged speed, m/s [K]), spawn (the first valid log step, absolute,
    int64 [K]; a large number if never valid), v_spawn (the logged speed there, m/s [K]),
    wall (bool [K]: logged to the last step, so the path's end is where it stops).
    """
    t0 = start_step
    vx, vy = world.log_vx[agents, t0:], world.log_vy[agents, t0:]
    px = world.log_x[agents, t0:].astype(np.float64)
    py = world.log_y[agents, t0:].astype(np.float64)
    ph = world.log_heading[agents, t0:].astype(np.float64)
    valid = world.log_valid[agents, t0:]
    k, t = px.shape
    out = {name: np.zeros((k, t)) for name in ("x", "y", "heading", "s")}
    n = valid.sum(1).astype(np.int64)
    # Stable sort moves the valid points first, keeping their time order.
    order = np.argsort(~valid, axis=1, kind="stable")
    rows = np.arange(k)[:, None]
    last = np.maximum(n - 1, 0)[:, None]
    take = np.where(np.arange(t)[None, :] < n[:, None], order, order[rows, last])
    out["x"], out["y"], out["heading"] = px[rows, take], py[rows, take], ph[rows, take]
    steps = np.hypot(np.diff(out["x"], axis=1), np.diff(out["y"], axis=1))
    out["s"][:, 1:] = np.cumsum(steps, axis=1)
    out["n"] = n
    speed = np.where(valid, np.hypot(vx, vy), 0.0)
    out["v_desired"] = speed.max(axis=1).astype(np.float64) if t else np.zeros(k)
    first = np.argmax(valid, axis=1)
    out["spawn"] = np.where(n > 0, t0 + first, np.iinfo(np.int64).max // 2).astype(np.int64)
    out["v_spawn"] = speed[np.arange(k), first].astype(np.float64) if t else np.zeros(k)
    out["wall"] = valid[:, -1].copy() if t else np.zeros(k, np.bool_)
    return out


@njit(cache=True)
def _locate(s_path, n, s):
    # Index m with s_path[m] <= s < s_path[m + 1] (clamped to the path).
    lo, hi = 0, n - 1
    if s <= s_path[0]:
        return 0
    if s >= s_path[hi]:
        return max(hi - 1, 0)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if s_path[mid] <= s:
            lo = mid
        else:
            hi = mid
    return lo


@njit(cache=True)
def _pose_at(k, s, path_x, path_y, path_h, path_s, path_n):
    n = path_n[k]
    if n < 2:
        return path_x[k, 0], path_y[k, 0], path_h[k, 0]
    m = _locate(path_s[k], n, s)
    span = path_s[k, m + 1] - path_s[k, m]
    u = 0.0 if span <= 0 else min(max((s - path_s[k, m]) / span, 0.0), 1.0)
    dh = wrap_angle(path_h[k, m + 1] - path_h[k, m])
    return (path_x[k, m] + u * (path_x[k, m + 1] - path_x[k, m]),
            path_y[k, m] + u * (path_y[k, m + 1] - path_y[k, m]), path_h[k, m] + u * dh)


@njit(cache=True)
def _leader(k, i, lo, hi, s_i, path_x, path_y, path_s, path_n, wall, x, y, vx, vy, length,
            width, present, lookahead_m, margin_m, s0):
    # Returns (gap to the leader's rear, the leader's speed along the path). A wall at the
    # end of the path sits s0 beyond it, so the agent can stop where its log ended.
    n = path_n[k]
    gap = path_s[k, n - 1] - s_i + s0 if (n > 0 and wall[k]) else 1e9
    v_lead = 0.0
    start = _locate(path_s[k], n, s_i) if n > 1 else 0
    # Bounding box of the path points searched; partners farther than `reach` from it are out.
    bx0, by0, bx1, by1 = 1e18, 1e18, -1e18, -1e18
    for m in range(start, n):
        ahead = path_s[k, m] - s_i
        if ahead > lookahead_m:
            break
        if ahead >= 0:
            bx0, bx1 = min(bx0, path_x[k, m]), max(bx1, path_x[k, m])
            by0, by1 = min(by0, path_y[k, m]), max(by1, path_y[k, m])
    for j in range(lo, hi):
        if j == i or not present[j]:
            continue
        reach = 0.5 * (width[i] + width[j]) + margin_m
        if x[j] < bx0 - reach or x[j] > bx1 + reach or y[j] < by0 - reach or y[j] > by1 + reach:
            continue
        for m in range(start, n):
            ahead = path_s[k, m] - s_i
            if ahead > lookahead_m:
                break
            if ahead < 0:
                continue
            if (path_x[k, m] - x[j]) ** 2 + (path_y[k, m] - y[j]) ** 2 <= reach * reach:
                g = ahead - 0.5 * (length[i] + length[j])
                if g < gap:
                    gap = g
                    tx, ty = 0.0, 0.0
                    if m + 1 < n:
                        tx, ty = path_x[k, m + 1] - path_x[k, m], path_y[k, m + 1] - path_y[k, m]
                    norm = math.sqrt(tx * tx + ty * ty)
                    v_lead = (vx[j] * tx + vy[j] * ty) / norm if norm > 0 else 0.0
                break
    return gap, v_lead


@njit(cache=True)
def idm_accel(v, v_desired, gap, v_lead, s0, headway, a_max, b, delta, b_max):
    """IDM acceleration, m/s^2, clipped to [-b_max, a_max]."""
    if v_desired < 0.1:
        return 0.0 if v <= 0 else -b_max
    s_star = s0 + max(0.0, v * headway + v * (v - v_lead) / (2.0 * math.sqrt(a_max * b)))
    free = 1.0 - (v / v_desired) ** delta
    interaction = (s_star / max(gap, 0.1)) ** 2
    return min(max(a_max * (free - interaction), -b_max), a_max)


@njit(cache=True, parallel=True)
def step_idm(agents, t_next, paths, s_along, worlds, state, length, width, dt_s, params,
             accel_out):
    """Advance IDM agents [K] (row k of the path arrays) to log step t_next along their path.

    paths `IdmPaths`; s_along float64 [K] (m along the path, updated); worlds `WorldIndex`;
    state `AgentState` (updated); length, width float64 [N]; params `IdmParams`; accel_out
    float64 [K] (this step's accelerations).
    Leaders are searched in the current positions of all agents, then all IDM agents move.
    Agents whose log starts at t_next enter at their first logged state; later ones stay out;
    agents without a wall leave the scene at the end of their path.
    """
    path_x, path_y, path_h, path_s, path_n = paths.x, paths.y, paths.heading, paths.s, paths.n
    v_desired, spawn, v_spawn, wall = paths.v_desired, paths.spawn, paths.v_spawn, paths.wall
    agent_start, world_of = worlds.agent_start, worlds.world_of
    x, y, heading, vx, vy = state.x, state.y, state.heading, state.vx, state.vy
    speed, present = state.speed, state.present
    s0, headway, a_max, b = params.s0, params.headway, params.a_max, params.b
    delta, b_max, lookahead_m, margin_m = params.delta, params.b_max, params.lookahead_m, \
        params.margin_m
    for k in prange(agents.shape[0]):
        i = agents[k]
        if spawn[k] >= t_next or not present[i]:
            continue
        w = world_of[i]
        gap, v_lead = _leader(k, i, agent_start[w], agent_start[w + 1], s_along[k], path_x,
                              path_y, path_s, path_n, wall, x, y, vx, vy, length, width, present,
                              lookahead_m, margin_m, s0)
        accel_out[k] = idm_accel(max(speed[i], 0.0), v_desired[k], gap, v_lead, s0, headway,
                                 a_max, b, delta, b_max)
    for k in prange(agents.shape[0]):
        i = agents[k]
        if spawn[k] > t_next:
            continue
        if spawn[k] == t_next:
            s_along[k], v_new = 0.0, v_spawn[k]
            present[i] = True
        elif not present[i]:
            continue
        else:
            v = max(speed[i], 0.0)
            v_new = max(0.0, v + accel_out[k] * dt_s)
            s_along[k] += 0.5 * (v + v_new) * dt_s
        px, py, ph = _pose_at(k, s_along[k], path_x, path_y, path_h, path_s, path_n)
        x[i], y[i], heading[i] = px, py, ph
        speed[i] = v_new
        vx[i], vy[i] = v_new * math.cos(ph), v_new * math.sin(ph)
        n = path_n[k]
        if not wall[k] and (n < 2 or s_along[k] >= path_s[k, n - 1]):
            present[i] = False
