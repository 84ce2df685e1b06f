"""Per-agent episode metrics: pure functions of a finished rollout, each -> (value, valid).

A `Rollout` holds S + 1 simulated states (index 0 = the start step) and the events at each of
them, next to the log over the same steps. Every metric returns two arrays [N]: the value per
agent and whether it is defined for that agent (e.g. route progress needs a logged path that
moves). Metrics are looked up by name in `METRICS`; `episode_metrics` evaluates them all.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim import portable_math as pm


@dataclass
class Rollout:
    """One finished episode of a batched world (N agents, S steps).

    x, y, heading  float32 [S+1, N]  simulated states, m / rad
    present        bool    [S+1, N]  agent in the scene
    collision, offroad, goal_reached, at_fault_collision
                     bool [S+1, N]  events per step (see sim.core.events)
    at_fault_delta_v_mps  float32 [S+1, N]
    log_x, log_y, log_heading  float32 [S+1, N]  the log over the same steps
    log_valid      bool    [S+1, N]
    controlled     bool    [N]       driven by the policy or the expert
    done_step      int64   [N]       step at which the agent was done, -1 if never
    world_of int32 [N]; agent_type int8 [N]; is_sdc bool [N]; scenario_ids list[str] [W]
    """

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    present: np.ndarray
    collision: np.ndarray
    offroad: np.ndarray
    goal_reached: np.ndarray
    at_fault_collision: np.ndarray
    at_fault_delta_v_mps: np.ndarray
    log_x: np.ndarray
    log_y: np.ndarray
    log_heading: np.ndarray
    log_valid: np.ndarray
    controlled: np.ndarray
    done_step: np.ndarray
    world_of: np.ndarray
    agent_type: np.ndarray
    is_sdc: np.ndarray
    scenario_ids: list[str]

    @property
    def steps(self) -> int:
        return int(self.x.shape[0]) - 1


Metric = tuple[np.ndarray, np.ndarray]


def _ever(flags: np.ndarray, r: Rollout) -> Metric:
    # Events count from step 1 on: the start state is the log's, not the agent's doing.
    return flags[1:].any(axis=0).astype(np.float64), r.present[0].copy()


def collision(r: Rollout) -> Metric:
    """1 if the agent collided at any step."""
    return _ever(r.collision, r)


def at_fault_collision(r: Rollout) -> Metric:
    """1 if the agent was at fault (NAVSIM rule) in any collision."""
    return _ever(r.at_fault_collision & r.collision, r)


def offroad(r: Rollout) -> Metric:
    """1 if the agent went off-road at any step."""
    return _ever(r.offroad, r)


def goal_reached(r: Rollout) -> Metric:
    """1 if the agent reached its goal."""
    return _ever(r.goal_reached, r)


def score(r: Rollout) -> Metric:
    """1 if the agent reached its goal without any collision or off-road event."""
    g, valid = goal_reached(r)
    c, _ = collision(r)
    o, _ = offroad(r)
    return g * (1 - c) * (1 - o), valid


def _both(r: Rollout) -> np.ndarray:
    return r.present & r.log_valid


def ade(r: Rollout) -> Metric:
    """Time-aligned average displacement from the log over steps 1..S where both exist, m."""
    both = _both(r)
    both[0] = False
    d = np.hypot(r.x - r.log_x, r.y - r.log_y)
    n = both.sum(0)
    return np.where(n > 0, (d * both).sum(0) / np.maximum(n, 1), 0.0), n > 0


def _frame_errors(r: Rollout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ex, ey = r.x - r.log_x, r.y - r.log_y
    c, s = pm.cos(r.log_heading), pm.sin(r.log_heading)
    both = _both(r)
    both[0] = False
    return c * ex + s * ey, -s * ex + c * ey, both


def longitudinal_deviation(r: Rollout) -> Metric:
    """Mean |error along the logged heading| over the aligned steps, m."""
    lon, _, both = _frame_errors(r)
    n = both.sum(0)
    return np.where(n > 0, (np.abs(lon) * both).sum(0) / np.maximum(n, 1), 0.0), n > 0


def lateral_deviation(r: Rollout) -> Metric:
    """Mean |error across the logged heading| over the aligned steps, m."""
    _, lat, both = _frame_errors(r)
    n = both.sum(0)
    return np.where(n > 0, (np.abs(lat) * both).sum(0) / np.maximum(n, 1), 0.0), n > 0


MIN_PATH_M = 1.0


def route_progress(r: Rollout) -> Metric:
    """Arc length of the logged path covered: the projection of the agent's last present
    position onto its logged path (valid log points from the start), over the path length;
    in [0, 1]. An agent that reached its goal (the path's end by default) has completed its
    route: 1. Undefined for paths shorter than `MIN_PATH_M`."""
    n_agents = r.x.shape[1]
    value, valid = np.zeros(n_agents), np.zeros(n_agents, bool)
    last = r.x.shape[0] - 1 - np.argmax(r.present[::-1], axis=0)
    for i in np.flatnonzero(r.present.any(0)):
        keep = r.log_valid[:, i]
        px, py = r.log_x[keep, i].astype(np.float64), r.log_y[keep, i].astype(np.float64)
        if len(px) < 2:
            continue
        seg = np.hypot(np.diff(px), np.diff(py))
        total = seg.sum()
        if total < MIN_PATH_M:
            continue
        value[i] = _project(px, py, seg, r.x[last[i], i], r.y[last[i], i]) / total
        valid[i] = True
    value[goal_reached(r)[0] > 0] = 1.0
    return value, valid


def _project(px, py, seg, qx, qy) -> float:
    # Arc length of the nearest point of the polyline to q.
    ax, ay = px[:-1], py[:-1]
    dx, dy = np.diff(px), np.diff(py)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.clip(((qx - ax) * dx + (qy - ay) * dy) / (seg * seg), 0, 1)
    u = np.nan_to_num(u)
    d = np.hypot(ax + u * dx - qx, ay + u * dy - qy)
    k = int(np.argmin(d))
    return float(np.concatenate([[0], np.cumsum(seg)])[k] + u[k] * seg[k])


def episode_length(r: Rollout) -> Metric:
    """Steps until the agent was done (the whole episode if never), steps."""
    steps = np.where(r.done_step >= 0, r.done_step, r.steps).astype(np.float64)
    return steps, r.present[0].copy()


def at_fault_delta_v(r: Rollout) -> Metric:
    """Largest delta-v (m/s) the agent took in its at-fault collisions; valid only if any."""
    mask = (r.at_fault_collision & r.collision)[1:]
    value = np.where(mask, r.at_fault_delta_v_mps[1:], 0.0).max(axis=0) if r.steps else \
        np.zeros(r.x.shape[1])
    return value.astype(np.float64), mask.any(axis=0)


METRICS: dict[str, Callable[[Rollout], Metric]] = {
    "score": score, "goal_reached": goal_reached, "collision": collision,
    "at_fault_collision": at_fault_collision, "offroad": offroad,
    "route_progress": route_progress, "lateral_deviation": lateral_deviation,
    "longitudinal_deviation": longitudinal_deviation, "ade": ade,
    "episode_length": episode_length, "at_fault_delta_v": at_fault_delta_v,
}


def episode_metrics(r: Rollout, names: list[str] | None = None) -> dict[str, Metric]:
    """Every metric (or the named ones) of a rollout: name -> (value [N], valid [N])."""
    return {name: METRICS[name](r) for name in (names or list(METRICS))}


def pooled(values: dict[str, Metric], agents: np.ndarray) -> dict[str, float]:
    """Mean of each metric over the selected agents (bool [N]) where it is valid; NaN if none."""
    out = {}
    for name, (v, ok) in values.items():
        sel = ok & agents
        out[name] = float(v[sel].mean()) if sel.any() else float("nan")
    return out
