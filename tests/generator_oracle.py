"""An independent plausibility oracle for generated scenes (shapely geometry, numpy differences).

It shares no code with `sim.generator`: boxes are rebuilt here from the stored tracks, overlaps and
curb crossings are decided by shapely, accelerations come from second differences of the stored
float32 positions. `violations(scene)` returns human-readable findings (empty when plausible).
"""

from __future__ import annotations

import numpy as np
import shapely

from sim.scenario import AgentType, RoadType, Scenario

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
    from sim.scenario import SignalState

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
