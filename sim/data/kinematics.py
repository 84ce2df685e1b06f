"""Logged vehicle kinematics of a scene: speed, longitudinal acceleration and time headway, as
flat samples, so that generated families can be set beside real scenes (pure numpy).

Per vehicle and step where it is valid (acceleration: two consecutive valid steps):
  speed_mps      hypot(vx, vy);
  accel_mps2     the change of speed over one step / dt_s;
  headway_s      where the vehicle moves faster than HEADWAY_MIN_SPEED_MPS and another
                 valid vehicle is ahead in its lane: the bumper-to-bumper gap to the nearest
                 such leader over its own speed. "Ahead in its lane": the leader's centre lies
                 0-HEADWAY_RANGE_M ahead along the follower's heading, within
                 HEADWAY_LATERAL_M of that line, heading within HEADWAY_HEADING_RAD of it.
Headways are sampled every HEADWAY_STRIDE steps (consecutive steps repeat the same gap).
"""

from __future__ import annotations

import numpy as np

from sim.data.scenario import AgentType, Scenario

HEADWAY_MIN_SPEED_MPS = 1.0
HEADWAY_RANGE_M = 60.0
HEADWAY_LATERAL_M = 1.8
HEADWAY_HEADING_RAD = np.deg2rad(30.0)
HEADWAY_STRIDE = 5


def scene_kinematics(s: Scenario) -> dict[str, np.ndarray]:
    """{'speed_mps', 'accel_mps2', 'headway_s'}: flat float64 samples of the scene's vehicles."""
    vehicles = np.flatnonzero(s.agent_type == AgentType.VEHICLE)
    valid = s.valid[vehicles].astype(bool)
    speed = np.hypot(s.vx[vehicles], s.vy[vehicles]).astype(np.float64)
    both = valid[:, 1:] & valid[:, :-1]
    accel = (speed[:, 1:] - speed[:, :-1])[both] / s.dt_s
    return {"speed_mps": speed[valid], "accel_mps2": accel,
            "headway_s": _headways(s, vehicles, valid, speed)}


def _headways(s: Scenario, vehicles: np.ndarray, valid: np.ndarray,
              speed: np.ndarray) -> np.ndarray:
    x, y = s.x[vehicles].astype(np.float64), s.y[vehicles].astype(np.float64)
    heading, length = s.heading[vehicles].astype(np.float64), s.length[vehicles]
    out = []
    for t in range(0, valid.shape[1], HEADWAY_STRIDE):
        here = np.flatnonzero(valid[:, t])
        for i in here[speed[here, t] > HEADWAY_MIN_SPEED_MPS]:
            others = here[here != i]
            dx, dy = x[others, t] - x[i, t], y[others, t] - y[i, t]
            c, sn = np.cos(heading[i, t]), np.sin(heading[i, t])
            ahead, side = dx * c + dy * sn, -dx * sn + dy * c
            turn = np.abs(np.angle(np.exp(1j * (heading[others, t] - heading[i, t]))))
            lead = ((ahead > 0) & (ahead < HEADWAY_RANGE_M) & (np.abs(side) < HEADWAY_LATERAL_M)
                    & (turn < HEADWAY_HEADING_RAD))
            if lead.any():
                gaps = ahead[lead] - (length[i] + length[others[lead]]) / 2
                out.append(max(float(gaps.min()), 0.0) / speed[i, t])
    return np.asarray(out, np.float64)


def family_of(s: Scenario) -> str:
    """'real' for imported scenes, else the generator family its id names (gen-FAMILY-s...)."""
    if s.source != "generated":
        return "real"
    parts = s.scenario_id.split("-")
    return parts[1] if len(parts) > 2 and parts[0] == "gen" else "generated"
