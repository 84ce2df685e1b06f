"""Test helpers for the generator: an independent plausibility oracle, and the numpy twin of
its numba traffic kernel.

The oracle (`violations` and the checks it calls) shares no code with `sim.generator`: boxes are
rebuilt here from the stored tracks, overlaps and curb crossings are decided by shapely,
accelerations and speeds come from differences of the stored float32 positions. Its only input
from the generator besides the scenario is each lane's declared speed limit (the scenario format
has no field for it). It returns human-readable findings (empty when plausible).

The twin (`simulate_numpy`, at the end) is the same driver rules as `sim.generator.kernels`
written with whole-array numpy operations, one step at a time; it necessarily runs on the
generator's layouts and driver parameters, and the equivalence test compares the histories.
"""

from __future__ import annotations

import numpy as np
import shapely

from sim.data.scenario import AgentType, RoadType, Scenario, SignalState
from sim.generator.driving import (
    COMMIT_HORIZON_S,
    DT_S,
    LATERAL_CLEARANCE_M,
    MAX_BRAKE_MPS2,
    SAFE_BRAKE_MPS2,
    STOP_SPEED_MPS,
    YELLOW_BRAKE_MPS2,
    Drivers,
    speed_envelope,
)
from sim.generator.layout import Layout

MAX_ACCEL_MPS2 = 4.0
SPEED_TOLERANCE = 1.1
PEDESTRIAN_LIMIT_MPS = 2.0
LANE_SEARCH_M = 2.5


def boxes(s: Scenario, rows: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Shapely polygons of agent boxes at (rows[k], steps[k])."""
    x = s.x[rows, steps].astype(float)
    y = s.y[rows, steps].astype(float)
    h = s.heading[rows, steps].astype(float)
    hl, hw = s.length[rows].astype(float) / 2, s.width[rows].astype(float) / 2
    c, sn = np.cos(h), np.sin(h)
    corners = []
    for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        corners.append(np.stack([x + a * hl * c - b * hw * sn, y + a * hl * sn + b * hw * c], -1))
    return shapely.polygons(np.stack(corners, 1))


def overlaps(s: Scenario) -> list[str]:
    A, T = s.valid.shape
    i, j = np.triu_indices(A, 1)
    reach = np.hypot(s.length, s.width).astype(float) / 2
    dist = np.hypot(s.x[i] - s.x[j], s.y[i] - s.y[j])
    close = (dist <= (reach[i] + reach[j])[:, None] + 0.1) & s.valid[i] & s.valid[j]
    k, t = np.nonzero(close)
    if k.size == 0:
        return []
    hit = shapely.intersects(boxes(s, i[k], t), boxes(s, j[k], t))
    return [f"agents {i[k][n]} and {j[k][n]} overlap at step {t[n]}" for n in np.flatnonzero(hit)]


def curb_crossings(s: Scenario) -> list[str]:
    edges = [shapely.LineString(p[:, :2]) for p in s.roads_of_type(RoadType.ROAD_EDGE)]
    if not edges:
        return ["no road edges"]
    curb = shapely.MultiLineString(edges)
    shapely.prepare(curb)
    a, t = np.nonzero(s.valid)
    hit = shapely.intersects(boxes(s, a, t), curb)
    return [f"agent {a[n]} (type {s.agent_type[a[n]]}) touches a road edge at step {t[n]}"
            for n in np.flatnonzero(hit)]


def accelerations(s: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Longitudinal and lateral acceleration [A, T-2] (m/s^2, from second differences, in the
    logged heading's frame) and where they are defined."""
    x, y = s.x.astype(float), s.y.astype(float)
    ax = (x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]) / s.dt_s**2
    ay = (y[:, 2:] - 2 * y[:, 1:-1] + y[:, :-2]) / s.dt_s**2
    h = s.heading[:, 1:-1].astype(float)
    lon = ax * np.cos(h) + ay * np.sin(h)
    lat = -ax * np.sin(h) + ay * np.cos(h)
    ok = s.valid[:, 2:] & s.valid[:, 1:-1] & s.valid[:, :-2]
    return lon, lat, ok


def hard_accelerations(s: Scenario) -> list[str]:
    lon, lat, ok = accelerations(s)
    bad = ok & ((np.abs(lon) > MAX_ACCEL_MPS2) | (np.abs(lat) > MAX_ACCEL_MPS2))
    return [f"agent {a} accelerates {lon[a, t]:.2f} / {lat[a, t]:.2f} m/s^2 at step {t + 1}"
            for a, t in zip(*np.nonzero(bad), strict=True)]


def speeds(s: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Speed over each step [A, T-1] (displacement / dt) and where it is defined."""
    d = np.hypot(np.diff(s.x.astype(float), axis=1), np.diff(s.y.astype(float), axis=1))
    return d / s.dt_s, s.valid[:, 1:] & s.valid[:, :-1]


def speeding(s: Scenario, lane_limits: dict[int, float]) -> list[str]:
    """Vehicles and cyclists: speed <= 1.1 x the highest limit of the lanes within
    LANE_SEARCH_M of the box centre (at both ends of the step); they must always be near a
    lane. Pedestrians: <= 1.1 x PEDESTRIAN_LIMIT_MPS."""
    speed, ok = speeds(s)
    found = []
    lanes = np.flatnonzero(s.road_type == RoadType.LANE)
    tree = shapely.STRtree([shapely.LineString(s.polyline(r)[:, :2]) for r in lanes])
    limit_of = np.array([lane_limits[int(s.road_id[r])] for r in lanes])
    on_road = s.agent_type != AgentType.PEDESTRIAN
    a, t = np.nonzero(s.valid & on_road[:, None])
    pts = shapely.points(s.x[a, t].astype(float), s.y[a, t].astype(float))
    which, lane = tree.query(pts, predicate="dwithin", distance=LANE_SEARCH_M)
    best = np.full(len(a), -np.inf)
    np.maximum.at(best, which, limit_of[lane])
    limit = np.full(s.valid.shape, np.nan)
    limit[a, t] = best
    for n in np.flatnonzero(~np.isfinite(best)):
        found.append(f"agent {a[n]} is not near any lane at step {t[n]}")
    limit[s.agent_type == AgentType.PEDESTRIAN] = PEDESTRIAN_LIMIT_MPS
    step_limit = np.fmax(limit[:, 1:], limit[:, :-1])
    bad = ok & (speed > SPEED_TOLERANCE * step_limit)
    found += [f"agent {a} drives {speed[a, t]:.2f} m/s over step {t} (limit "
              f"{step_limit[a, t]:.2f})" for a, t in zip(*np.nonzero(bad), strict=True)]
    return found


def motion_consistency(s: Scenario) -> list[str]:
    """Velocities equal displacement / dt; headings point along the motion when moving."""
    found = []
    vx = np.diff(s.x.astype(float), axis=1) / s.dt_s
    vy = np.diff(s.y.astype(float), axis=1) / s.dt_s
    ok = s.valid[:, 1:] & s.valid[:, :-1]
    err = np.hypot(vx - s.vx[:, 1:], vy - s.vy[:, 1:])
    if (err[ok] > 0.01).any():
        found.append(f"velocity differs from displacement / dt by up to {err[ok].max():.3f} m/s")
    moving = ok & (np.hypot(vx, vy) > 1.0)
    motion = np.arctan2(vy, vx)
    dh = np.abs((motion - s.heading[:, 1:] + np.pi) % (2 * np.pi) - np.pi)
    if (dh[moving] > np.deg2rad(5.0)).any():
        found.append(f"heading off the direction of motion by {np.rad2deg(dh[moving].max()):.1f}"
                     " deg")
    return found


def red_light_crossings(s: Scenario) -> list[str]:
    """Vehicles whose front crosses the stop line of a lane they drive along while its light is
    red (WOMD STOP). The stop line is the line through the stop point across the lane's first
    direction; 'along the lane' means heading within 45 degrees and centre within 1.5 m of the
    lane's axis."""
    found = []
    index = {int(r): k for k, r in enumerate(s.road_id)}
    car = np.flatnonzero(s.agent_type == AgentType.VEHICLE)
    x, y, h = (getattr(s, n)[car].astype(float) for n in ("x", "y", "heading"))
    hl = s.length[car].astype(float)[:, None] / 2
    fx, fy = x + hl * np.cos(h), y + hl * np.sin(h)
    valid = s.valid[car]
    for k, lane_id in enumerate(s.tl_lane_id):
        pts = s.polyline(index[int(lane_id)])[:, :2].astype(float)
        d = pts[1] - pts[0]
        d /= np.linalg.norm(d)
        q = s.tl_stop_point[k, :2].astype(float)
        along = (fx - q[0]) * d[0] + (fy - q[1]) * d[1]
        lateral = np.abs((x - q[0]) * d[1] - (y - q[1]) * d[0])
        aligned = np.cos(h - np.arctan2(d[1], d[0])) > np.cos(np.pi / 4)
        red = s.tl_state[k] == SignalState.STOP
        cross = (along[:, :-1] < 0) & (along[:, 1:] >= 0) & red[None, 1:]
        cross &= valid[:, :-1] & valid[:, 1:] & aligned[:, :-1] & (lateral[:, :-1] < 1.5)
        found += [f"vehicle {car[a]} crosses the stop line of lane {lane_id} on red at step "
                  f"{t + 1}" for a, t in zip(*np.nonzero(cross), strict=True)]
    return found


def violations(s: Scenario, lane_limits: dict[int, float]) -> list[str]:
    return (overlaps(s) + curb_crossings(s) + hard_accelerations(s) + speeding(s, lane_limits)
            + motion_consistency(s) + red_light_crossings(s))


# ----------------------------------------------------------------------------- numpy twin of
# sim.generator.kernels.run_traffic (not part of the oracle)


def _sq(x):
    return x * x


def idm_interaction(v, v_lead, gap, d: Drivers) -> np.ndarray:
    """IDM's (s*/gap)^2 term; 0 where gap is infinite (nothing ahead)."""
    s_star = d.min_gap_m + np.maximum(
        0.0, v * d.headway_s + v * (v - v_lead) / (2 * np.sqrt(d.a_max * d.b_comf)))
    return np.where(np.isfinite(gap), _sq(s_star / np.maximum(gap, 0.05)), 0.0)


class _Sim:
    """One scene's traffic; `run` returns per-step path and arc-length histories."""

    def __init__(self, layout: Layout, d: Drivers, limits_mps: np.ndarray, steps: int,
                 path_signal: np.ndarray | None = None):
        self.L, self.d, self.steps = layout, d, steps
        self.path_signal = path_signal
        self.env2 = speed_envelope(layout, limits_mps)
        self.sample_x, self.sample_y = layout.frame_xy()
        self.path, self.s, self.v = d.path.copy(), d.s.astype(float), d.v.astype(float)
        self.A = len(self.s)
        self.hl = d.length / 2
        self.active = np.ones(self.A, bool)
        self.junction = bool(np.isfinite(layout.conn_start).any())
        conn = layout.conn_start[self.path]
        self.has_junction = np.isfinite(conn)
        self.passed = ~self.has_junction | (self.s - self.hl > layout.conn_end[self.path] + 0.5)
        self.holding = np.zeros(self.A, bool)
        self.stop_count = np.zeros(self.A, np.int64)
        self.arrival = np.full(self.A, np.iinfo(np.int64).max)
        self.not_self = ~np.eye(self.A, dtype=bool)
        self.route = np.full((self.A, 1), -1) if d.route is None else d.route
        self.hop = np.zeros(self.A, np.int64)
        self.lc_options = [self._lc_options(a) for a in range(self.A)]

    def _lc_options(self, a: int) -> list[tuple[float, int]]:
        target = self.d.lc_target[a]
        if target < 0:
            return []
        opts = self.L.lane_changes.get(int(self.d.path[a]), [])
        return sorted((s_d, lc) for s_d, lc, t in opts if t == target and s_d > self.s[a] + 1.0)

    def run(self) -> tuple[np.ndarray, np.ndarray]:
        s_hist = np.zeros((self.A, self.steps))
        p_hist = np.zeros((self.A, self.steps), np.int64)
        for t in range(self.steps):
            self.step(t)
            s_hist[:, t], p_hist[:, t] = self.s, self.path
        return s_hist, p_hist

    # ------------------------------------------------------------------ one step

    def step(self, t: int) -> None:
        L, d = self.L, self.d
        if self.junction:
            self._hand_off()
            gap_lead, v_lead, pos = self._leaders_on_segments()
            gap_stop = self._junction_control(t, pos)
        else:
            xs = L.interp(self.path, self.s, self.sample_x)
            ys = L.interp(self.path, self.s, self.sample_y)
            gap_lead, v_lead = self._leaders_geometric(xs, ys)
            self._lane_changes(t, xs, ys)
            gap_stop = self._lane_drop_stop()
        # Desired speeds on the path driven after this step's lane changes (as the kernel).
        env = np.sqrt(np.maximum(L.interp(self.path, self.s, self.env2), 0.0))
        v_des = np.minimum(d.speed_factor * env, d.v_max)
        inter = np.maximum(idm_interaction(self.v, v_lead, gap_lead, d),
                           idm_interaction(self.v, 0.0, gap_stop, d))
        r2 = _sq(self.v / np.maximum(v_des, 0.1))
        free = 1 - r2 * r2
        acc = np.clip(d.a_max * (free - inter), -MAX_BRAKE_MPS2, d.a_max)
        v_new = np.maximum(self.v + acc * DT_S, 0.0)
        # The envelope is approached by IDM; never exceed it except by braking at most
        # MAX_BRAKE_MPS2 toward it.
        v_new = np.minimum(v_new, np.maximum(v_des, self.v - MAX_BRAKE_MPS2 * DT_S))
        v_new[~self.active] = 0.0
        self.v = v_new
        self.s = self.s + v_new * DT_S
        length = L.path_length[self.path]
        self.active &= self.s < length - 0.05
        self.s = np.minimum(self.s, length)

    def _hand_off(self) -> None:
        """Junction grids: a driver that has left its junction takes the next path of its
        route, which starts on the lane it is on, and approaches the next junction afresh."""
        L = self.L
        for i in range(self.A):
            k = self.hop[i]
            if self.passed[i] and k < self.route.shape[1] and self.route[i, k] >= 0:
                q = self.route[i, k]
                self.s[i] -= L.seg_offset[self.path[i], L.path_segments[q, 0]]
                self.path[i] = q
                self.hop[i] += 1
                self.passed[i] = False
                self.stop_count[i] = 0
                self.arrival[i] = np.iinfo(np.int64).max

    # ------------------------------------------------------------------ leaders

    def _segment_coords(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        starts = self.L.path_seg_start[self.path]
        k = (s >= starts[:, 1]).astype(np.int64) + (s >= starts[:, 2])
        rows = np.arange(self.A)
        return self.L.path_segments[self.path, k], s - starts[rows, k]

    def _leaders_on_segments(self):
        """Leader of each agent among agents on the segments of its own path: gap [A] (inf if
        none), leader speed [A], and pos [A, A], agent j's rear in agent i's path coordinates."""
        seg_r, u_r = self._segment_coords(self.s - self.hl)
        seg_c, u_c = self._segment_coords(self.s)
        off = self.L.seg_offset
        pos_r = off[self.path[:, None], seg_r[None, :]] + u_r[None, :]
        pos_c = off[self.path[:, None], seg_c[None, :]] + u_c[None, :] - self.hl[None, :]
        pos = np.where(np.isnan(pos_r), pos_c, pos_r)
        L = self.L
        shadow = L.shadow[self.path[:, None], self.path[None, :]]
        turning_off = ((shadow > 0) & (seg_c == L.path_segments[self.path, 1])[None, :]
                       & (u_c[None, :] <= shadow))
        pos_s = L.conn_start[self.path][:, None] + u_c[None, :] - self.hl[None, :]
        pos = np.where(np.isnan(pos) & turning_off, pos_s, pos)
        ok = (pos > self.s[:, None]) & self.not_self & self.active[None, :]
        gap = np.where(ok, pos - (self.s + self.hl)[:, None], np.inf)
        j = np.argmin(gap, axis=1)
        rows = np.arange(self.A)
        return gap[rows, j], self.v[j], np.where(ok, pos, np.nan)

    def _leaders_geometric(self, xs: np.ndarray, ys: np.ndarray):
        """Straight road: leaders are same-direction agents ahead whose boxes overlap one's
        lateral corridor."""
        direction = self.L.path_direction[self.path]
        dx = (xs[None, :] - xs[:, None]) * direction[:, None]
        half_w = self.d.width / 2
        lateral = np.abs(ys[None, :] - ys[:, None]) < (half_w[:, None] + half_w[None, :]
                                                        + LATERAL_CLEARANCE_M)
        ok = (lateral & (dx > 0) & (direction[:, None] == direction[None, :]) & self.not_self
              & self.active[None, :])
        gap = np.where(ok, dx - (self.hl[:, None] + self.hl[None, :]), np.inf)
        j = np.argmin(gap, axis=1)
        rows = np.arange(self.A)
        return gap[rows, j], self.v[j]

    # ------------------------------------------------------------------ junctions

    def _junction_control(self, t: int, pos: np.ndarray) -> np.ndarray:
        """Update reservations; return the gap to a virtual obstacle at the stop line [A]."""
        L, d = self.L, self.d
        cs, ce = L.conn_start[self.path], L.conn_end[self.path]
        release = self.holding & (self.s - self.hl > ce + 0.5)
        self.holding[release] = False
        self.passed |= release
        dist = cs - (self.s + self.hl)
        red = np.zeros(self.A, bool)
        if L.signalised:
            red = self.path_signal[self.path, t] != 0
            can_stop = dist > self.v * self.v / (2 * YELLOW_BRAKE_MPS2) + 1.0
            self.holding[self.holding & red & can_stop] = False
        need = self.has_junction & ~self.passed & ~self.holding & self.active
        # A driver already across its stop line is committed (only after an overshoot).
        over = need & (dist < -0.5)
        self.holding |= over
        need &= ~over
        stop_c = L.stop_controlled[self.path]
        at_line = need & stop_c & (dist < 3.0) & (self.v < STOP_SPEED_MPS)
        self.stop_count[at_line] += 1
        commit = np.maximum(15.0, self.v * COMMIT_HORIZON_S)
        eligible = need & np.where(stop_c, self.stop_count >= d.stop_steps,
                                   (dist < commit) & ~red)
        self.arrival[eligible & (self.arrival == np.iinfo(np.int64).max)] = t
        denied = np.zeros(self.A, bool)
        for i in sorted(np.flatnonzero(eligible), key=lambda a: (self.arrival[a], a)):
            if self._may_enter(i, need, dist, pos):
                self.holding[i] = True
            else:
                denied[i] = True
        waiting = need & ~self.holding & (stop_c | denied | red)
        return np.where(waiting, dist - 0.5 + d.min_gap_m, np.inf)

    def _may_enter(self, i: int, need: np.ndarray, dist: np.ndarray, pos: np.ndarray) -> bool:
        L, d = self.L, self.d
        p = self.path[i]
        if (self.holding & self.active & L.conflict[p, self.path]).any():
            return False
        # First uncommitted driver of its approach lane (or queued behind committed ones).
        same_lane = L.path_segments[self.path, 0] == L.path_segments[p, 0]
        if (same_lane & need & (self.s > self.s[i])).any():
            return False
        # Room to leave the junction: nobody (nearly) standing ahead up to a car length past it.
        ahead = np.nan_to_num(pos[i], nan=np.inf) < L.conn_end[p] + d.length[i] + 3.0
        if (ahead & (self.v < 1.0)).any():
            return False
        rank = L.rank[p]
        if rank > 0:
            rival = need & (L.rank[self.path] < rank) & L.conflict[p, self.path]
            eta = dist / np.maximum(self.v, 0.1)
            if (rival & ((dist < 3.0) | (eta < d.gap_time_s[i]))).any():
                return False
        return True

    # ------------------------------------------------------------------ lane changes

    def _lane_changes(self, t: int, xs: np.ndarray, ys: np.ndarray) -> None:
        for a in range(self.A):
            opts = self.lc_options[a]
            if not opts or not self.active[a]:
                continue
            s_d, lc_path = opts[0]
            if self.s[a] > s_d:
                opts.pop(0)
                continue
            # Look for a gap every third step of the 15 m before the decision point.
            if self.s[a] >= s_d - 15.0 and (a + t) % 3 == 0 and self._safe_change(a, xs, ys):
                self.path[a] = lc_path
                opts.clear()

    def _safe_change(self, a: int, xs: np.ndarray, ys: np.ndarray) -> bool:
        L, d = self.L, self.d
        target_y = self.sample_y[L.path_first[int(d.lc_target[a])]]
        direction = L.path_direction[self.path]
        others = self.active & (direction == direction[a]) & (np.arange(self.A) != a)
        others &= np.abs(ys - target_y) < (d.width + d.width[a]) / 2 + LATERAL_CLEARANCE_M
        dx = (xs - xs[a]) * direction[a]
        gap = np.abs(dx) - (self.hl + self.hl[a])
        ahead, behind = others & (dx > 0), others & (dx <= 0)
        if ahead.any():
            j = np.flatnonzero(ahead)[np.argmin(gap[ahead])]
            if gap[j] < 3.0 or self._idm_one(a, self.v[j], gap[j]) < -SAFE_BRAKE_MPS2:
                return False
        if behind.any():
            j = np.flatnonzero(behind)[np.argmin(gap[behind])]
            if gap[j] < 3.0 or self._idm_one(j, self.v[a], gap[j]) < -SAFE_BRAKE_MPS2:
                return False
        return True

    def _idm_one(self, a: int, v_lead: float, gap: float) -> float:
        d = self.d
        s_star = d.min_gap_m[a] + max(0.0, self.v[a] * d.headway_s[a] + self.v[a] * (
            self.v[a] - v_lead) / (2 * np.sqrt(d.a_max[a] * d.b_comf[a])))
        return float(-d.a_max[a] * _sq(s_star / max(gap, 0.05)))

    def _lane_drop_stop(self) -> np.ndarray:
        """Drivers still on a lane that ends wait at its last lane-change point."""
        L = self.L
        gap = np.full(self.A, np.inf)
        if L.lane_drop_path < 0:
            return gap
        on = (self.path == L.lane_drop_path) & self.active
        if on.any():
            last = max(s for s, _, _ in L.lane_changes[L.lane_drop_path])
            gap[on] = last + 2.0 - (self.s[on] + self.hl[on])
        return gap


def simulate_numpy(layout: Layout, drivers: Drivers, limits_mps: np.ndarray, steps: int,
                   path_signal: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    return _Sim(layout, drivers, limits_mps, steps, path_signal).run()
