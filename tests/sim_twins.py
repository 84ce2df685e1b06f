"""Slow, obvious numpy twins of the simulator's numba kernels, for equivalence tests.

Each twin computes the same thing as its kernel by a different, plainer route (corner
projections instead of half-extents, dicts of lists instead of CSR, per-row Python loops).
"""

from __future__ import annotations

import numpy as np


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


# ----------------------------------------------------------------------------- geometry


def corners_np(x, y, heading, length, width) -> np.ndarray:
    """Corners [4, 2] counter-clockwise from front-left."""
    local = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]) * [length, width]
    rot = np.array([[np.cos(heading), -np.sin(heading)], [np.sin(heading), np.cos(heading)]])
    return local @ rot.T + [x, y]


def boxes_overlap_np(b1, b2) -> bool:
    """SAT by projecting all 8 corners on the 4 edge normals."""
    c1, c2 = corners_np(*b1), corners_np(*b2)
    for corners in (c1, c2):
        for k in range(2):
            edge = corners[(k + 1) % 4] - corners[k]
            axis = np.array([-edge[1], edge[0]])
            p1, p2 = c1 @ axis, c2 @ axis
            if p1.max() < p2.min() or p2.max() < p1.min():
                return False
    return True


def segments_intersect_np(p, q) -> bool:
    """Segment intersection by solving p0 + t (p1 - p0) = q0 + u (q1 - q0), collinear by overlap."""
    p0, p1, q0, q1 = np.array(p[:2]), np.array(p[2:]), np.array(q[:2]), np.array(q[2:])
    r, s = p1 - p0, q1 - q0
    denom = r[0] * s[1] - r[1] * s[0]
    qp = q0 - p0
    if denom == 0:
        if qp[0] * r[1] - qp[1] * r[0] != 0:
            return False
        rr = r @ r
        if rr == 0:
            return bool(np.allclose(p0, q0)) if (s @ s) == 0 else segments_intersect_np(q, p)
        t0, t1 = sorted([(qp @ r) / rr, ((q1 - p0) @ r) / rr])
        return t1 >= 0 and t0 <= 1
    t = (qp[0] * s[1] - qp[1] * s[0]) / denom
    u = (qp[0] * r[1] - qp[1] * r[0]) / denom
    return 0 <= t <= 1 and 0 <= u <= 1


def box_edge_crosses_segment_np(box, seg) -> bool:
    c = corners_np(*box)
    return any(segments_intersect_np([*c[k], *c[(k + 1) % 4]], seg) for k in range(4))


def grid_np(seg, origin_x, origin_y, cell_m, nx, ny, by_midpoint) -> dict[int, list[int]]:
    """cell -> segment indices, by testing every cell against every segment's cell range."""
    out: dict[int, list[int]] = {c: [] for c in range(nx * ny)}

    def cell(x, y):
        ix = int(np.clip(np.floor((x - origin_x) / cell_m), 0, nx - 1))
        iy = int(np.clip(np.floor((y - origin_y) / cell_m), 0, ny - 1))
        return ix, iy

    for k, (x0, y0, x1, y1) in enumerate(seg):
        if by_midpoint:
            lo = hi = cell((x0 + x1) / 2, (y0 + y1) / 2)
        else:
            lo, hi = cell(min(x0, x1), min(y0, y1)), cell(max(x0, x1), max(y0, y1))
        for iy in range(ny):
            for ix in range(nx):
                if lo[0] <= ix <= hi[0] and lo[1] <= iy <= hi[1]:
                    out[iy * nx + ix].append(k)
    return out


def decimate_np(px, py, tolerance_m, max_length_m) -> np.ndarray:
    """Greedy chord simplification, written with vectorised distance checks."""
    n = len(px)
    keep = np.zeros(n, bool)
    keep[[0, n - 1]] = True
    pts = np.stack([px, py], 1).astype(np.float64)
    anchor = 0
    while anchor < n - 1:
        best = anchor + 1
        for j in range(anchor + 2, n):
            chord = pts[j] - pts[anchor]
            length = np.hypot(*chord)
            if length > max_length_m:
                break
            mid = pts[anchor + 1:j] - pts[anchor]
            if length == 0:
                dist = np.hypot(mid[:, 0], mid[:, 1])
            else:
                dist = np.abs(chord[0] * mid[:, 1] - chord[1] * mid[:, 0]) / length
            if (dist > tolerance_m).any():
                break
            best = j
        keep[best] = True
        anchor = best
    return keep


# ----------------------------------------------------------------------------- dynamics


def delta_local_forward_np(x, y, psi, action, prev_dx, dt_s=0.1, max_accel_mps2=8.0,
                           max_slip_rad=0.7):
    """Vectorised delta-local step; returns (x, y, psi, vx, vy, dx_exec, dy_exec)."""
    dx, dy, dpsi = (np.asarray(action)[..., k] for k in range(3))
    dv = max_accel_mps2 * dt_s  # the speed change allowed in one step
    speed = np.clip(dx / dt_s, prev_dx / dt_s - dv, prev_dx / dt_s + dv)
    dx = speed * dt_s
    dy = np.clip(dy, -np.abs(dx) * np.tan(max_slip_rad), np.abs(dx) * np.tan(max_slip_rad))
    rot = np.array([[np.cos(psi), -np.sin(psi)], [np.sin(psi), np.cos(psi)]])
    world = np.einsum("ij...,j...->i...", rot, np.array([dx, dy]))
    return (x + world[0], y + world[1], wrap(psi + dpsi), world[0] / dt_s, world[1] / dt_s,
            dx, dy)


def delta_local_inverse_np(x0, y0, psi0, x1, y1, psi1):
    rot_t = np.array([[np.cos(psi0), np.sin(psi0)], [-np.sin(psi0), np.cos(psi0)]])
    local = np.einsum("ij...,j...->i...", rot_t, np.array([x1 - x0, y1 - y0]))
    return local[0], local[1], wrap(psi1 - psi0)


def bicycle_forward_np(x, y, psi, speed, accel, curvature, dt_s=0.1, max_speed_mps=40.0):
    new_speed = np.clip(speed + accel * dt_s, -max_speed_mps, max_speed_mps)
    distance = (speed + new_speed) / 2 * dt_s  # constant acceleration: mean speed times time
    nx, ny = x + np.cos(psi) * distance, y + np.sin(psi) * distance
    return nx, ny, wrap(psi + curvature * distance), (nx - x) / dt_s, (ny - y) / dt_s, new_speed


def snap_np(v, low, high, n):
    centres = np.linspace(low, high, n)
    return int(np.argmin(np.abs(centres - np.clip(v, low, high))))


# ----------------------------------------------------------------------------- events


def events_np(w, tracked, goal_radius_m, offroad_check, restitution=0.1) -> dict:
    """Events by brute force: every pair of boxes, every road-edge segment of the world."""
    n = w.num_agents
    out = {"collision": np.zeros(n, bool), "offroad": np.zeros(n, bool),
           "goal_reached": np.zeros(n, bool), "at_fault_collision": np.zeros(n, bool),
           "delta_v_mps": np.zeros(n), "at_fault_delta_v_mps": np.zeros(n),
           "partner": np.full(n, -1)}
    for i in tracked:
        if not w.present[i]:
            continue
        k = w.world_of[i]
        box_i = (w.x[i], w.y[i], w.heading[i], w.box_length[i], w.box_width[i])
        for j in range(w.agent_start[k], w.agent_start[k + 1]):
            box_j = (w.x[j], w.y[j], w.heading[j], w.box_length[j], w.box_width[j])
            if j == i or not w.present[j] or not boxes_overlap_np(box_i, box_j):
                continue
            if out["partner"][i] < 0:
                out["partner"][i] = j
            out["collision"][i] = True
            offset = np.array([w.x[j] - w.x[i], w.y[j] - w.y[i]])
            normal = offset / np.linalg.norm(offset)
            v_i, v_j = np.array([w.vx[i], w.vy[i]]), np.array([w.vx[j], w.vy[j]])
            m_i, m_j = w.mass_kg[i], w.mass_kg[j]
            dv = m_j / (m_i + m_j) * (1 + restitution) * max(0.0, (v_i - v_j) @ normal)
            out["delta_v_mps"][i] = max(out["delta_v_mps"][i], dv)
            heading = np.array([np.cos(w.heading[i]), np.sin(w.heading[i])])
            if offset @ heading > 0 and v_i @ offset > 0:
                out["at_fault_collision"][i] = True
                out["at_fault_delta_v_mps"][i] = max(out["at_fault_delta_v_mps"][i], dv)
        if offroad_check[i]:
            segs = w.edge_seg[w.edge_seg_start[k]:w.edge_seg_start[k + 1]]
            out["offroad"][i] = any(box_edge_crosses_segment_np(box_i, s) for s in segs)
        out["goal_reached"][i] = np.hypot(w.x[i] - w.goal[i, 0],
                                          w.y[i] - w.goal[i, 1]) <= goal_radius_m
    return out


# ----------------------------------------------------------------------------- observations


def _ring_key(dx, dy):
    # Square ring of the cell offset, then side: bottom row, top row, left and right columns.
    r = max(abs(dx), abs(dy))
    if r == 0:
        return 0, 0, 0
    if dy == -r:
        return r, 0, dx
    if dy == r:
        return r, 1, dx
    return (r, 2, dy) if dx == -r else (r, 3, dy)


def observe_np(w, agents, observed, collision, weights, layout) -> np.ndarray:
    """Observations by sorting: all partners by (distance, index), window segments by
    (ring, side, position along the side, segment index). weights: (kl, collision, offroad,
    goal) arrays [N]."""
    out = np.zeros((len(agents), layout.dim), np.float32)
    for k, i in enumerate(agents):
        if not observed[k]:
            continue
        row = out[k]
        c, s = np.cos(w.heading[i]), np.sin(w.heading[i])
        to_ego = np.array([[c, s], [-s, c]])
        g = to_ego @ (w.goal[i] - [w.x[i], w.y[i]])
        row[:11] = [*(wt[i] for wt in weights), g[0] * 0.005, g[1] * 0.005, w.speed[i] / 100,
                    w.width[i] / 15, w.length[i] / 30, float(collision[i]), w.agent_type[i] / 3]
        world = w.world_of[i]
        others = [j for j in range(w.agent_start[world], w.agent_start[world + 1])
                  if j != i and w.present[j]]
        d = {j: np.hypot(w.x[j] - w.x[i], w.y[j] - w.y[i]) for j in others}
        near = sorted((j for j in others if d[j] < 50.0), key=lambda j: (d[j], j))[:31]
        partners = layout.partner_view(row)
        for slot, j in enumerate(near):
            e = to_ego @ [w.x[j] - w.x[i], w.y[j] - w.y[i]]
            rel = w.heading[j] - w.heading[i]
            partners[slot] = [e[0] * 0.02, e[1] * 0.02, w.width[j] / 15, w.length[j] / 30,
                              np.cos(rel), np.sin(rel), w.speed[j] / 100]
        origin, cell = w.grid_origin[world], w.cell_m
        ego_cell = np.floor((np.array([w.x[i], w.y[i]]) - origin) / cell).astype(int)
        nx, ny = w.grid_nx[world], w.grid_ny[world]
        keyed = []
        for sgi in range(w.obs_seg_start[world], w.obs_seg_start[world + 1]):
            mid = w.obs_mid[sgi]
            seg_cell = np.clip(np.floor((mid - origin) / cell).astype(int), 0, [nx - 1, ny - 1])
            dx, dy = (int(v) for v in seg_cell - ego_cell)
            if max(abs(dx), abs(dy)) <= 10:
                keyed.append((*_ring_key(dx, dy), sgi))
        roads = layout.road_view(row)
        for slot, (*_, sgi) in enumerate(sorted(keyed)[:128]):
            e = to_ego @ (w.obs_mid[sgi] - [w.x[i], w.y[i]])
            rel = w.obs_heading[sgi] - w.heading[i]
            roads[slot] = [e[0] * 0.02, e[1] * 0.02, w.obs_len[sgi] / 100, 0.1 / 100,
                           np.cos(rel), np.sin(rel), w.obs_type[sgi]]
    return out


# ----------------------------------------------------------------------------- control


def replay_log_np(w, agents, t, dt_s=0.1) -> dict[str, np.ndarray]:
    """State of agents [K] put on their log at step t: x, y, heading, vx, vy, speed, prev_dx,
    prev_dy, present (others' values are NaN where the log is invalid)."""
    ok = w.log_valid[agents, t]
    out = {"present": ok}
    for name in ("x", "y", "heading", "vx", "vy"):
        out[name] = np.where(ok, getattr(w, f"log_{name}")[agents, t], np.nan)
    c, s = np.cos(out["heading"]), np.sin(out["heading"])
    out["speed"] = c * out["vx"] + s * out["vy"]
    out["prev_dx"], out["prev_dy"] = out["speed"] * dt_s, np.where(ok, 0.0, np.nan)
    return out


def expert_np(x, y, heading, prev_dx, prev_dy, target, ok, low, high, bins, discrete):
    """Closed-loop expert actions [K, 3]: inverse toward target (x, y, heading) rows where ok."""
    dx, dy, dpsi = delta_local_inverse_np(x, y, heading, *target)
    a = np.stack([np.where(ok, dx, prev_dx), np.where(ok, dy, prev_dy),
                  np.where(ok, dpsi, 0.0)], 1)
    a = np.clip(a, low, high)
    if discrete:
        for d in range(3):
            centres = np.linspace(low[d], high[d], bins[d])
            a[:, d] = centres[np.argmin(np.abs(a[:, d, None] - centres[None]), axis=1)]
    return a


def idm_accel_np(v, v0, gap, v_lead, s0=2.0, headway=1.5, a_max=1.5, b=2.5, delta=4.0,
                 b_max=9.0):
    if v0 < 0.1:
        return 0.0 if v <= 0 else -b_max
    s_star = s0 + max(0.0, v * headway + v * (v - v_lead) / (2 * np.sqrt(a_max * b)))
    return float(np.clip(a_max * (1 - (v / v0) ** delta - (s_star / max(gap, 0.1)) ** 2),
                         -b_max, a_max))


def _along(ps, px, py, n, s):
    # The point at arc length s: on the last segment starting at or before s (repeated arc
    # lengths, from standing still, resolve to the later segment).
    if n < 2:
        return px[0], py[0]
    m = int(np.clip(np.searchsorted(ps, s, side="right") - 1, 0, n - 2))
    span = ps[m + 1] - ps[m]
    u = 0.0 if span <= 0 else float(np.clip((s - ps[m]) / span, 0, 1))
    return px[m] + u * (px[m + 1] - px[m]), py[m] + u * (py[m + 1] - py[m])


def idm_step_np(env, dt_s=0.1):
    """One IDM step of every IDM agent of a VecEnv, by brute force over path points."""
    w, p, s = env.world, env._paths, env.settings.idm
    t_next = env.start_step + env.t + 1
    x, y, speed, present = w.x.copy(), w.y.copy(), w.speed.copy(), w.present.copy()
    s_along = env._s_along.copy()
    accel = np.zeros(len(env.idm_agents))
    for k, i in enumerate(env.idm_agents):
        if p["spawn"][k] >= t_next or not w.present[i]:
            continue
        n = p["n"][k]
        ps, px, py = p["s"][k, :n], p["x"][k, :n], p["y"][k, :n]
        gap = ps[-1] - s_along[k] + s.min_gap_m if p["wall"][k] else 1e9
        v_lead = 0.0
        world = w.world_of[i]
        for j in range(w.agent_start[world], w.agent_start[world + 1]):
            if j == i or not w.present[j]:
                continue
            ahead = ps - s_along[k]
            near = np.hypot(px - w.x[j], py - w.y[j]) <= 0.5 * (w.width[i] + w.width[j]) + \
                s.lateral_margin_m
            cand = np.flatnonzero(near & (ahead >= 0) & (ahead <= s.lookahead_m))
            if len(cand) == 0:
                continue
            m = cand[0]
            g = ahead[m] - 0.5 * (w.length[i] + w.length[j])
            if g < gap:
                gap = g
                t = np.array([px[m + 1] - px[m], py[m + 1] - py[m]]) if m + 1 < n else np.zeros(2)
                norm = np.hypot(*t)
                v_lead = (w.vx[j] * t[0] + w.vy[j] * t[1]) / norm if norm > 0 else 0.0
        accel[k] = idm_accel_np(max(w.speed[i], 0), p["v_desired"][k], gap, v_lead)
    for k, i in enumerate(env.idm_agents):
        n = p["n"][k]
        if p["spawn"][k] > t_next:
            continue
        if p["spawn"][k] == t_next:
            s_along[k], v_new = 0.0, p["v_spawn"][k]
            present[i] = True
        elif not w.present[i]:
            continue
        else:
            v = max(w.speed[i], 0)
            v_new = max(0.0, v + accel[k] * dt_s)
            s_along[k] += 0.5 * (v + v_new) * dt_s
        ps = p["s"][k, :max(n, 1)]
        x[i], y[i] = _along(ps, p["x"][k], p["y"][k], n, s_along[k])
        speed[i] = v_new
        if not p["wall"][k] and (n < 2 or s_along[k] >= ps[-1]):
            present[i] = False
    return x, y, speed, present, s_along


def rewards_np(collision, offroad, goal, weights, goal_done, goal_remove, collision_code,
               offroad_code, done, present, was_collision=None, was_offroad=None):
    """Sparse reward and done rules, vectorised; returns (reward, done, present, frozen).
    The penalties are paid at an event's first step only (`was_*`: the previous step's flags)."""
    w_goal, w_col, w_off = weights
    was_collision = np.zeros_like(collision) if was_collision is None else was_collision
    was_offroad = np.zeros_like(offroad) if was_offroad is None else was_offroad
    active = ~done
    reward = np.where(active, w_goal * goal + w_col * (collision & ~was_collision)
                      + w_off * (offroad & ~was_offroad), 0.0)
    finish_goal = active & goal & goal_done
    finish_col = active & collision & (collision_code > 0)
    finish_off = active & offroad & (offroad_code > 0)
    new_done = done | finish_goal | finish_col | finish_off
    leave = (finish_goal & goal_remove) | (finish_col & (collision_code == 2)) | \
        (finish_off & (offroad_code == 2))
    return reward, new_done, present & ~leave, new_done & ~done
