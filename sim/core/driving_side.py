"""Which side of the road agents drive on while passing oncoming traffic: the convention measure.

Definitions (used on rollouts and on logs alike):
- The centre line of a scene is its yellow road lines (`RoadLineSubtype` 4-8: the lines that
  separate opposing traffic). An agent's **lateral offset** at a step is the signed distance
  from the nearest point of the centre line to the agent's centre, positive when that point is
  on the agent's left (seen along its heading): an agent at -1.8 m drives right of the centre
  line.
- Another agent is **oncoming** when it is present, heads against the agent (their headings
  differ by more than 120 degrees), is ahead of it (in front of its centre along its heading)
  within ONCOMING_RANGE_M, and less than SAME_ROAD_M to its side (on the same road).
- A step counts when the agent is present at it and at the next step, moves at least
  MOVING_M, and has an oncoming agent. Its distance is the step's displacement. It is **right**
  when the lateral offset is below -CENTRE_BAND_M, **left** above +CENTRE_BAND_M; within the
  band (straddling the centre line) it is neither.
- An episode's **right-side share** is its right distance over its right + left distance,
  pooled over the agents measured; undefined (NaN) when no counted step left the band.
A right-hand scene's log gives a share near 1, its mirror (y -> -y) near 0.
"""

from __future__ import annotations

import numpy as np

from sim.data.scenario import AgentType, RoadLineSubtype, RoadType, Scenario
from sim.errors import SpicedError

ONCOMING_RANGE_M = 40.0
SAME_ROAD_M = 8.0
OPPOSED_COS = -0.5  # headings more than 120 degrees apart
MOVING_M = 0.05  # per 0.1 s step: 0.5 m/s
CENTRE_BAND_M = 0.3
YELLOW_LINES = (RoadLineSubtype.BROKEN_SINGLE_YELLOW, RoadLineSubtype.BROKEN_DOUBLE_YELLOW,
                RoadLineSubtype.SOLID_SINGLE_YELLOW, RoadLineSubtype.SOLID_DOUBLE_YELLOW,
                RoadLineSubtype.PASSING_DOUBLE_YELLOW)


def centre_segments(scenario: Scenario) -> np.ndarray:
    """The centre line's segments [K, 4] (x0, y0, x1, y1), m; a scene without one is refused."""
    rows = [r for r in np.flatnonzero(scenario.road_type == RoadType.ROAD_LINE)
            if scenario.road_subtype[r] in YELLOW_LINES]
    parts = []
    for r in rows:
        pts = scenario.polyline(r)[:, :2].astype(np.float64)
        if len(pts) >= 2:
            parts.append(np.concatenate([pts[:-1], pts[1:]], axis=1))
    if not parts:
        raise SpicedError(f"scenario {scenario.scenario_id} has no yellow centre line to "
                          "measure a driving side against")
    return np.concatenate(parts)


def lateral_offsets(x: np.ndarray, y: np.ndarray, heading: np.ndarray,
                    segments: np.ndarray) -> np.ndarray:
    """Signed lateral offset [M] (m; + = the agent is left of the centre line, seen along its
    heading) of agents at points [M] with headings [M], against the nearest of `segments`."""
    px, py = np.asarray(x, np.float64)[:, None], np.asarray(y, np.float64)[:, None]
    ax, ay, bx, by = (segments[None, :, k] for k in range(4))
    dx, dy = bx - ax, by - ay
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / np.maximum(dx * dx + dy * dy, 1e-12), 0, 1)
    qx, qy = ax + t * dx, ay + t * dy
    nearest = np.argmin((px - qx) ** 2 + (py - qy) ** 2, axis=1)
    rows = np.arange(len(nearest))
    ox, oy = px[:, 0] - qx[rows, nearest], py[:, 0] - qy[rows, nearest]
    h = np.asarray(heading, np.float64)
    return np.cos(h) * oy - np.sin(h) * ox


def oncoming(x: np.ndarray, y: np.ndarray, heading: np.ndarray,
             present: np.ndarray) -> np.ndarray:
    """bool [S, n]: agent i has an oncoming agent at step t (one world's agents)."""
    x, y, h = (np.asarray(v, np.float64) for v in (x, y, heading))
    ux, uy = np.cos(h), np.sin(h)
    rx, ry = x[:, None, :] - x[:, :, None], y[:, None, :] - y[:, :, None]  # [S, i, j]: j - i
    ahead = rx * ux[:, :, None] + ry * uy[:, :, None]
    side = np.abs(ux[:, :, None] * ry - uy[:, :, None] * rx)
    opposed = (ux[:, :, None] * ux[:, None, :] + uy[:, :, None] * uy[:, None, :]) < OPPOSED_COS
    near = (ahead > 0) & (ahead < ONCOMING_RANGE_M) & (side < SAME_ROAD_M)
    both = present[:, :, None] & present[:, None, :]
    return (opposed & near & both).any(axis=2)


def side_distances(x: np.ndarray, y: np.ndarray, heading: np.ndarray, present: np.ndarray,
                   segments: np.ndarray, measured: np.ndarray) -> tuple[float, float]:
    """(right, left) distance, m, driven with an oncoming agent by the `measured` agents
    (bool [n]) of one world whose states are [S+1, n]."""
    step = np.hypot(np.diff(x, axis=0), np.diff(y, axis=0)).astype(np.float64)
    counted = (present[:-1] & present[1:] & (step >= MOVING_M)
               & oncoming(x, y, heading, present)[:-1] & measured[None, :])
    t, a = np.nonzero(counted)
    if t.size == 0:
        return 0.0, 0.0
    lateral = lateral_offsets(x[t, a], y[t, a], heading[t, a], segments)
    dist = step[t, a]
    return float(dist[lateral < -CENTRE_BAND_M].sum()), float(dist[lateral > CENTRE_BAND_M].sum())


def right_share(right_m: float, left_m: float) -> float:
    """right / (right + left); NaN when both are 0."""
    total = right_m + left_m
    return right_m / total if total > 0 else float("nan")


def log_right_share(scenario: Scenario) -> float:
    """The right-side share of a scenario's own log, over its vehicles."""
    present = scenario.valid.T
    x, y, h = scenario.x.T, scenario.y.T, scenario.heading.T
    measured = scenario.agent_type == AgentType.VEHICLE
    return right_share(*side_distances(x, y, h, present, centre_segments(scenario), measured))
