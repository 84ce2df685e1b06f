"""The rule-based "human" driver population: IDM car following along paths, speed envelopes,
stop signs and right-of-way at junctions, gap-accepting lane changes on straight roads.

State per agent a (A agents, all numpy [A]): path index, arc length s (m), speed v (m/s).
Each step (dt 0.1 s) every agent's acceleration is the IDM acceleration toward its desired speed
against the nearest constraint ahead (a leader or a virtual standing obstacle at a stop line),
clipped to [-MAX_BRAKE_MPS2, a_max]; v' = v + a dt, s' = s + v' dt. Positions follow from the
paths afterwards, so headings are path tangents and velocities are displacements / dt.

Junctions use reservations: a driver enters its connector only while holding one, and no two
holders' connector sweeps overlap (the layout's conflict matrix). Stop-controlled drivers must
first stand at the stop line; lower-ranked paths (left turns, side roads) also need a time gap to
approaching higher-ranked traffic. Straight roads have no junction; drivers change lanes by
switching to a lane-change path that shares their lane's geometry up to a decision point, when the
new leader and follower gaps are safe (MOBIL's safety criterion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.generator import kernels
from sim.generator.layout import Layout

DT_S = 0.1
MAX_BRAKE_MPS2 = 3.5
ENVELOPE_BRAKE_MPS2 = 1.5    # braking the speed envelope assumes before curves / lower limits
LATERAL_ACCEL_MPS2 = 2.0     # comfortable lateral acceleration that sets curve speeds
SAFE_BRAKE_MPS2 = 1.5        # a lane change may not force anyone to brake harder than this
STOP_SPEED_MPS = 0.3
COMMIT_HORIZON_S = 8.0       # priority drivers ask for a reservation this far ahead (time)
LATERAL_CLEARANCE_M = 0.8    # straight roads: same corridor if boxes are closer than this
YELLOW_BRAKE_MPS2 = 2.5      # at yellow, drivers who can stop with this braking do stop


@dataclass
class Drivers:
    """Per-agent parameters and initial state, all [A]."""

    path: np.ndarray          # int path index
    s: np.ndarray             # m, initial arc length
    v: np.ndarray             # m/s, initial speed
    length: np.ndarray        # m
    width: np.ndarray         # m
    speed_factor: np.ndarray  # desired speed / envelope speed
    v_max: np.ndarray         # m/s, own top speed (cyclists, pedestrians; inf for vehicles)
    a_max: np.ndarray         # m/s^2 IDM maximum acceleration
    b_comf: np.ndarray        # m/s^2 IDM comfortable deceleration
    headway_s: np.ndarray     # IDM time headway
    min_gap_m: np.ndarray     # IDM minimum gap
    stop_steps: np.ndarray    # int, steps standing at a stop line before asking to go
    gap_time_s: np.ndarray    # accepted time gap to priority traffic
    lc_target: np.ndarray     # int lane path to change to, -1 for none
    # int [A, H] paths taken at the next junctions (junction grids), -1 for none; None: none
    route: np.ndarray | None = None


def speed_envelope(layout: Layout, limits_mps: np.ndarray) -> np.ndarray:
    """Squared speed envelope [N] over the layout's samples: lane limit and curve speed, lowered
    ahead of every slower stretch so that following it never brakes harder than
    `ENVELOPE_BRAKE_MPS2`. limits_mps [3] by limit class."""
    key = tuple(float(v) for v in limits_mps)
    if key in layout.envelopes:
        return layout.envelopes[key]
    lim = np.minimum(limits_mps[layout.sample_class[:, 0]], limits_mps[layout.sample_class[:, 1]])
    kappa = np.abs(layout.sample_xyhk[:, 3])
    cap2 = np.minimum(lim**2, LATERAL_ACCEL_MPS2 / np.maximum(kappa, 1e-9))
    q = cap2 + 2 * ENVELOPE_BRAKE_MPS2 * layout.sample_global_s
    # Reverse running minimum; the gap between concatenated paths keeps it inside each path.
    env2 = np.minimum.accumulate(q[::-1])[::-1] - 2 * ENVELOPE_BRAKE_MPS2 * layout.sample_global_s
    env2.setflags(write=False)
    layout.envelopes[key] = env2
    return env2


def simulate(layout: Layout, drivers: Drivers, limits_mps: np.ndarray, steps: int,
             path_signal: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run the traffic; returns arc length s [A, steps] (m) and path index [A, steps].
    path_signal [P, steps]: the light facing each path (0 go, 1 yellow, 2 red) on signalised
    layouts."""
    L, d = layout, drivers
    A = len(d.s)
    count = np.diff(np.append(L.path_first, len(L.sample_global_s)))
    path = d.path.astype(np.int64).copy()
    s = d.s.astype(np.float64).copy()
    hl = d.length / 2
    conn = L.conn_start[path]
    has_junction = np.isfinite(conn)
    lc_s, lc_path, lc_count, lc_target_y = _lane_change_table(L, d)
    drop_last = (max(s_d for s_d, _, _ in L.lane_changes[L.lane_drop_path])
                 if L.lane_drop_path >= 0 else np.inf)
    f8, b1 = (lambda: np.zeros(A)), (lambda: np.zeros(A, np.bool_))
    s_hist, p_hist = np.zeros((A, steps)), np.zeros((A, steps), np.int64)
    if path_signal is None:
        path_signal = np.zeros((L.num_paths, steps), np.int8)
    rules = kernels.TrafficRules(
        steps, DT_S, MAX_BRAKE_MPS2, LATERAL_CLEARANCE_M, SAFE_BRAKE_MPS2, COMMIT_HORIZON_S,
        STOP_SPEED_MPS, YELLOW_BRAKE_MPS2, bool(np.isfinite(L.conn_start).any()),
        bool(L.signalised), int(L.lane_drop_path), float(drop_last))
    paths = kernels.PathTable(
        path_signal, L.path_segments, L.path_seg_start, L.seg_offset, L.path_first,
        L.path_length / (count - 1), count - 2, L.path_length, speed_envelope(L, limits_mps),
        *L.frame_xy(), L.path_direction, L.conn_start, L.conn_end, L.stop_controlled, L.rank,
        L.conflict, L.shadow, L.path_segments[:, 0].copy())
    drivers = kernels.DriverParams(
        hl, d.width, d.length, d.speed_factor, d.v_max, d.a_max, d.b_comf, d.headway_s,
        d.min_gap_m, d.stop_steps.astype(np.int64), d.gap_time_s, lc_s, lc_path, lc_target_y,
        lc_count)
    state = kernels.TrafficState(
        path, s, d.v.astype(np.float64).copy(), np.ones(A, np.bool_), has_junction,
        ~has_junction | (s - hl > L.conn_end[path] + 0.5), b1(), np.zeros(A, np.int64),
        np.full(A, kernels.NO_ARRIVAL, np.int64), np.zeros(A, np.int64))
    work = kernels.TrafficWork(f8(), f8(), f8(), f8(), np.zeros((A, A)), f8(), b1(), f8(), b1(),
                               b1(), np.zeros(A, np.int64))
    route = np.full((A, 1), -1, np.int64) if d.route is None else d.route.astype(np.int64)
    routes = kernels.Routes(route, np.zeros(A, np.int64))
    kernels.run_traffic(rules, paths, drivers, state, work, s_hist, p_hist, routes)
    return s_hist, p_hist


def _lane_change_table(L: Layout, d: Drivers):
    """Per agent, the lane-change options toward its target lane that lie ahead: decision arc
    lengths lc_s [A, K] (sorted), lane-change paths [A, K], counts [A], target lane y [A]."""
    A = len(d.s)
    rows = []
    for a in range(A):
        target = d.lc_target[a]
        opts = L.lane_changes.get(int(d.path[a]), []) if target >= 0 else []
        rows.append(sorted((s_d, lc) for s_d, lc, t in opts if t == target and s_d > d.s[a] + 1))
    K = max([len(r) for r in rows] + [1])
    lc_s, lc_path = np.zeros((A, K)), np.zeros((A, K), np.int64)
    target_y = np.zeros(A)
    for a, r in enumerate(rows):
        for k, (s_d, lc) in enumerate(r):
            lc_s[a, k], lc_path[a, k] = s_d, lc
        if r:
            target_y[a] = L.frame_xy()[1][L.path_first[int(d.lc_target[a])]]
    return lc_s, lc_path, np.array([len(r) for r in rows], np.int64), target_y
