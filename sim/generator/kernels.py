"""Numba kernel of the driver population's step loop (see `sim.generator.driving` for the rules).

One call runs every step of one scene, its inputs in the named tuples below. Arrays are flat:
A agents, P paths, S segments, N path samples, K lane-change options per agent; path_signal
[P, steps] is the light facing each path (0 go, 1 yellow, 2 red). The kernel allocates nothing;
the facade (`driving.simulate`) allocates the work arrays. Its numpy twin is `simulate_numpy` in
`tests/generator_oracle.py`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

NO_ARRIVAL = np.iinfo(np.int64).max


class TrafficRules(NamedTuple):
    """Scalar settings of one traffic run (units as in `sim.generator.driving`)."""

    steps: int
    dt: float
    max_brake: float
    clearance: float
    safe_brake: float
    commit_horizon_s: float
    stop_speed: float
    yellow_brake: float
    junction: bool
    signal: bool
    lane_drop_path: int
    lane_drop_last_s: float


class PathTable(NamedTuple):
    """The layout's paths as arrays (see `sim.generator.layout.Layout`), and the light facing each
    path per step (path_signal int8 [P, steps]: 0 go, 1 yellow, 2 red)."""

    path_signal: np.ndarray
    path_segments: np.ndarray
    path_seg_start: np.ndarray
    seg_offset: np.ndarray
    first: np.ndarray
    spacing: np.ndarray
    last: np.ndarray
    length: np.ndarray
    env2: np.ndarray
    sample_x: np.ndarray
    sample_y: np.ndarray
    direction: np.ndarray
    conn_start: np.ndarray
    conn_end: np.ndarray
    stop_controlled: np.ndarray
    rank: np.ndarray
    conflict: np.ndarray
    shadow: np.ndarray
    first_seg: np.ndarray


class DriverParams(NamedTuple):
    """Per-driver constants [A] (hl: half length, m) and lane-change tables [A, K]."""

    hl: np.ndarray
    width: np.ndarray
    agent_length: np.ndarray
    speed_factor: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    b_comf: np.ndarray
    headway: np.ndarray
    s0: np.ndarray
    stop_steps: np.ndarray
    gap_time: np.ndarray
    lc_s: np.ndarray
    lc_path: np.ndarray
    lc_target_y: np.ndarray
    lc_count: np.ndarray


class TrafficState(NamedTuple):
    """Per-driver state [A], updated by the run."""

    path: np.ndarray
    s: np.ndarray
    v: np.ndarray
    active: np.ndarray
    has_junction: np.ndarray
    passed: np.ndarray
    holding: np.ndarray
    stop_count: np.ndarray
    arrival: np.ndarray
    lc_next: np.ndarray


class Routes(NamedTuple):
    """Routes through several junctions (junction grids): per driver the paths [A, H] it moves
    on to at the next junctions (-1: none), and how many of them it has taken [A]."""

    next_path: np.ndarray
    hop: np.ndarray


class TrafficWork(NamedTuple):
    """Per-driver work arrays [A] (pos [A, A]), overwritten by the run."""

    xs: np.ndarray
    ys: np.ndarray
    gap_lead: np.ndarray
    v_lead: np.ndarray
    pos: np.ndarray
    gap_stop: np.ndarray
    need: np.ndarray
    dist: np.ndarray
    eligible: np.ndarray
    denied: np.ndarray
    order: np.ndarray


@njit(cache=True)
def _interp(values, first, spacing, last, length, p, s):
    """Linear interpolation of per-sample values at arc length s on path p."""
    f = min(max(s, 0.0), length[p]) / spacing[p]
    i = min(np.int64(f), last[p])
    w = f - i
    k = first[p] + i
    return values[k] * (1.0 - w) + values[k + 1] * w


@njit(cache=True)
def _interaction(v, v_lead, gap, s0, headway, a_max, b_comf):
    """IDM's (s*/gap)^2 term; 0 when nothing is ahead (gap infinite)."""
    if not np.isfinite(gap):
        return 0.0
    s_star = s0 + max(0.0, v * headway + v * (v - v_lead) / (2 * np.sqrt(a_max * b_comf)))
    r = s_star / max(gap, 0.05)
    return r * r


@njit(cache=True)
def _seg_coord(path_segments, path_seg_start, p, s):
    k = 0
    if s >= path_seg_start[p, 1]:
        k += 1
    if s >= path_seg_start[p, 2]:
        k += 1
    return path_segments[p, k], s - path_seg_start[p, k]


@njit(cache=True)
def _leaders_on_segments(path, s, v, hl, active, path_segments, path_seg_start, seg_offset,
                         shadow, conn_start, gap_lead, v_lead, pos):
    A = s.shape[0]
    for i in range(A):
        gap_lead[i] = np.inf
        v_lead[i] = v[0]
        best = np.inf
        for j in range(A):
            pos[i, j] = np.nan
            if j == i or not active[j]:
                continue
            seg_r, u_r = _seg_coord(path_segments, path_seg_start, path[j], s[j] - hl[j])
            q = seg_offset[path[i], seg_r] + u_r
            seg_c, u_c = _seg_coord(path_segments, path_seg_start, path[j], s[j])
            if np.isnan(q):
                q = seg_offset[path[i], seg_c] + u_c - hl[j]
            # A driver just turning off one's own approach lane is still in the way.
            sh = shadow[path[i], path[j]]
            if np.isnan(q) and sh > 0 and seg_c == path_segments[path[j], 1] and u_c <= sh:
                q = conn_start[path[i]] + u_c - hl[j]
            if q > s[i]:
                pos[i, j] = q
                g = q - (s[i] + hl[i])
                if g < best:
                    best = g
                    v_lead[i] = v[j]
        gap_lead[i] = best


@njit(cache=True)
def _leaders_geometric(path, xs, ys, v, hl, width, active, direction, clearance, gap_lead,
                       v_lead):
    A = xs.shape[0]
    for i in range(A):
        best = np.inf
        v_lead[i] = v[0]
        di = direction[path[i]]
        for j in range(A):
            if j == i or not active[j] or direction[path[j]] != di:
                continue
            dx = (xs[j] - xs[i]) * di
            if dx > 0 and abs(ys[j] - ys[i]) < width[i] / 2 + width[j] / 2 + clearance:
                g = dx - (hl[i] + hl[j])
                if g < best:
                    best = g
                    v_lead[i] = v[j]
        gap_lead[i] = best


@njit(cache=True)
def _may_enter(i, path, s, v, length, active, holding, need, dist, pos, conflict, first_seg,
               conn_end, rank, gap_time):
    A = s.shape[0]
    p = path[i]
    for j in range(A):
        if holding[j] and active[j] and conflict[p, path[j]]:
            return False
    for j in range(A):
        if first_seg[path[j]] == first_seg[p] and need[j] and s[j] > s[i]:
            return False
    room = conn_end[p] + length[i] + 3.0
    for j in range(A):
        if not np.isnan(pos[i, j]) and pos[i, j] < room and v[j] < 1.0:
            return False
    r = rank[p]
    if r > 0:
        for j in range(A):
            if need[j] and rank[path[j]] < r and conflict[p, path[j]]:
                eta = dist[j] / max(v[j], 0.1)
                if dist[j] < 3.0 or eta < gap_time[i]:
                    return False
    return True


@njit(cache=True)
def _junction_control(t, rules, paths, drivers, state, work):
    commit_horizon_s, stop_speed = rules.commit_horizon_s, rules.stop_speed
    signal, yellow_brake = rules.signal, rules.yellow_brake
    path_signal, conn_start, conn_end = paths.path_signal, paths.conn_start, paths.conn_end
    stop_controlled, rank, conflict = paths.stop_controlled, paths.rank, paths.conflict
    first_seg = paths.first_seg
    hl, length, s0 = drivers.hl, drivers.agent_length, drivers.s0
    stop_steps, gap_time = drivers.stop_steps, drivers.gap_time
    path, s, v, active, has_junction = state.path, state.s, state.v, state.active, \
        state.has_junction
    passed, holding, stop_count, arrival = state.passed, state.holding, state.stop_count, \
        state.arrival
    pos, gap_stop, need, dist = work.pos, work.gap_stop, work.need, work.dist
    eligible, denied, order = work.eligible, work.denied, work.order
    A = s.shape[0]
    for i in range(A):
        p = path[i]
        if holding[i] and s[i] - hl[i] > conn_end[p] + 0.5:
            holding[i] = False
            passed[i] = True
        # Yellow or red: give the reservation back if the stop line can still be held.
        if signal and holding[i] and path_signal[p, t] != 0 and \
                conn_start[p] - (s[i] + hl[i]) > v[i] * v[i] / (2 * yellow_brake) + 1.0:
            holding[i] = False
    n_eligible = 0
    for i in range(A):
        p = path[i]
        need[i] = has_junction[i] and not passed[i] and not holding[i] and active[i]
        dist[i] = conn_start[p] - (s[i] + hl[i])
        if need[i] and dist[i] < -0.5:
            holding[i] = True
            need[i] = False
        stop_c = stop_controlled[p]
        if need[i] and stop_c and dist[i] < 3.0 and v[i] < stop_speed:
            stop_count[i] += 1
        commit = max(15.0, v[i] * commit_horizon_s)
        red = signal and path_signal[p, t] != 0
        if stop_c:
            eligible[i] = need[i] and stop_count[i] >= stop_steps[i]
        else:
            eligible[i] = need[i] and dist[i] < commit and not red
        if eligible[i]:
            if arrival[i] == NO_ARRIVAL:
                arrival[i] = t
            order[n_eligible] = i
            n_eligible += 1
        denied[i] = False
    # Insertion sort of the eligible drivers by (arrival, index).
    for m in range(1, n_eligible):
        a = order[m]
        k = m - 1
        while k >= 0 and arrival[order[k]] > arrival[a]:
            order[k + 1] = order[k]
            k -= 1
        order[k + 1] = a
    for m in range(n_eligible):
        i = order[m]
        if _may_enter(i, path, s, v, length, active, holding, need, dist, pos, conflict,
                      first_seg, conn_end, rank, gap_time):
            holding[i] = True
        else:
            denied[i] = True
    for i in range(A):
        red = signal and path_signal[path[i], t] != 0
        waiting = need[i] and not holding[i] and (stop_controlled[path[i]] or denied[i] or red)
        # The obstacle sits min_gap past the line so that IDM stops the front 0.5 m before it.
        gap_stop[i] = dist[i] - 0.5 + s0[i] if waiting else np.inf


@njit(cache=True)
def _hand_off(routes, path, s, passed, stop_count, arrival, path_segments, seg_offset):
    """A driver whose rear has left its junction moves on to the next path of its route, which
    starts on the lane it is on: its arc length becomes the new path's (that lane's offset in
    the old path taken off), and it approaches the next junction afresh."""
    next_path, hop = routes
    for i in range(path.shape[0]):
        k = hop[i]
        if passed[i] and k < next_path.shape[1] and next_path[i, k] >= 0:
            q = next_path[i, k]
            s[i] -= seg_offset[path[i], path_segments[q, 0]]
            path[i] = q
            hop[i] = k + 1
            passed[i] = False
            stop_count[i] = 0
            arrival[i] = NO_ARRIVAL


@njit(cache=True)
def _idm_one(a, v, v_lead, gap, s0, headway, a_max, b_comf):
    s_star = s0[a] + max(0.0, v[a] * headway[a] + v[a] * (v[a] - v_lead) /
                         (2 * np.sqrt(a_max[a] * b_comf[a])))
    r = s_star / max(gap, 0.05)
    return -a_max[a] * (r * r)


@njit(cache=True)
def _safe_change(a, target_y, path, xs, ys, v, hl, width, active, direction, clearance,
                 safe_brake, s0, headway, a_max, b_comf):
    A = xs.shape[0]
    da = direction[path[a]]
    best_ahead, j_ahead = np.inf, -1
    best_behind, j_behind = np.inf, -1
    for j in range(A):
        if j == a or not active[j] or direction[path[j]] != da:
            continue
        if not abs(ys[j] - target_y) < (width[j] + width[a]) / 2 + clearance:
            continue
        dx = (xs[j] - xs[a]) * da
        g = abs(dx) - (hl[j] + hl[a])
        if dx > 0:
            if g < best_ahead:
                best_ahead, j_ahead = g, j
        elif g < best_behind:
            best_behind, j_behind = g, j
    if j_ahead >= 0:
        if best_ahead < 3.0 or _idm_one(a, v, v[j_ahead], best_ahead, s0, headway, a_max,
                                        b_comf) < -safe_brake:
            return False
    if j_behind >= 0:
        if best_behind < 3.0 or _idm_one(j_behind, v, v[a], best_behind, s0, headway, a_max,
                                         b_comf) < -safe_brake:
            return False
    return True


@njit(cache=True)
def run_traffic(rules, paths, drivers, state, work, s_hist, p_hist, routes):
    """Run `rules.steps` steps of the traffic; s_hist, p_hist [A, steps] get each driver's arc
    length and path. rules `TrafficRules`, paths `PathTable`, drivers `DriverParams`, state
    `TrafficState`, work `TrafficWork` and routes `Routes` (updated)."""
    (steps, dt, max_brake, clearance, safe_brake, commit_horizon_s, stop_speed, yellow_brake,
     junction, signal, lane_drop_path, lane_drop_last_s) = rules
    (path_signal, path_segments, path_seg_start, seg_offset, first, spacing, last, length,
     env2, sample_x, sample_y, direction, conn_start, conn_end, stop_controlled, rank,
     conflict, shadow, first_seg) = paths
    (hl, width, agent_length, speed_factor, v_max, a_max, b_comf, headway, s0, stop_steps,
     gap_time, lc_s, lc_path, lc_target_y, lc_count) = drivers
    (path, s, v, active, has_junction, passed, holding, stop_count, arrival, lc_next) = state
    (xs, ys, gap_lead, v_lead, pos, gap_stop, need, dist, eligible, denied, order) = work
    A = s.shape[0]
    for t in range(steps):
        if junction:
            _hand_off(routes, path, s, passed, stop_count, arrival, path_segments, seg_offset)
            _leaders_on_segments(path, s, v, hl, active, path_segments, path_seg_start,
                                 seg_offset, shadow, conn_start, gap_lead, v_lead, pos)
            _junction_control(t, rules, paths, drivers, state, work)
        else:
            for i in range(A):
                xs[i] = _interp(sample_x, first, spacing, last, length, path[i], s[i])
                ys[i] = _interp(sample_y, first, spacing, last, length, path[i], s[i])
            _leaders_geometric(path, xs, ys, v, hl, width, active, direction, clearance,
                               gap_lead, v_lead)
            for a in range(A):
                k = lc_next[a]
                if k >= lc_count[a] or not active[a]:
                    continue
                if s[a] > lc_s[a, k]:
                    lc_next[a] = k + 1
                    continue
                if s[a] >= lc_s[a, k] - 15.0 and (a + t) % 3 == 0 and _safe_change(
                        a, lc_target_y[a], path, xs, ys, v, hl, width, active, direction,
                        clearance, safe_brake, s0, headway, a_max, b_comf):
                    path[a] = lc_path[a, k]
                    lc_next[a] = lc_count[a]
            for i in range(A):
                gap_stop[i] = np.inf
                if lane_drop_path >= 0 and path[i] == lane_drop_path and active[i]:
                    gap_stop[i] = lane_drop_last_s + 2.0 - (s[i] + hl[i])
        for i in range(A):
            env = np.sqrt(max(_interp(env2, first, spacing, last, length, path[i], s[i]), 0.0))
            v_des = min(speed_factor[i] * env, v_max[i])
            inter = max(_interaction(v[i], v_lead[i], gap_lead[i], s0[i], headway[i], a_max[i],
                                     b_comf[i]),
                        _interaction(v[i], 0.0, gap_stop[i], s0[i], headway[i], a_max[i],
                                     b_comf[i]))
            r = v[i] / max(v_des, 0.1)
            r2 = r * r
            acc = min(max(a_max[i] * ((1 - r2 * r2) - inter), -max_brake), a_max[i])
            v_new = max(v[i] + acc * dt, 0.0)
            v_new = min(v_new, max(v_des, v[i] - max_brake * dt))
            if not active[i]:
                v_new = 0.0
            v[i] = v_new
            s[i] = s[i] + v_new * dt
            end = length[path[i]]
            active[i] = active[i] and s[i] < end - 0.05
            s[i] = min(s[i], end)
            s_hist[i, t] = s[i]
            p_hist[i, t] = path[i]
