"""Collision severity: at-fault collision events of a rollout and the paper's delta-v summary.

Delta-v is the simulator's (sim.core.events): for agent i hit by j,
    m_j / (m_i + m_j) (1 + e) max(0, (v_i - v_j) . n),  n the unit vector from i to j, e = 0.1,
so the speed that counts is the *closing* speed (zero when the two move apart). The paper prints
(v_j - v_i) . n with the same n, which is the separating speed and would make every head-on or
rear-end impact count as zero; we keep the closing speed on purpose.

An *event* is a maximal run of consecutive steps in which the agent is in an at-fault collision
(sim.core.events' NAVSIM rule). The simulator does not resolve contacts (boxes may keep overlapping
for several steps), so only the run's first step is an impact: the event's delta-v is the value
at that step, when both velocities are still the pre-contact ones.
"""

from __future__ import annotations

import numpy as np

from sim.core.metrics import Rollout

MPH_IN_MPS = 0.44704
# The paper's severity thresholds: 1, 5 and 15 mph.
THRESHOLDS_MPH = (1, 5, 15)


def at_fault_event_onsets(r: Rollout) -> tuple[np.ndarray, np.ndarray]:
    """(step, agent) indices [E] of the first step of each at-fault collision event.

    Steps count from 1: the start state (index 0) is the log's, not the agent's doing; an event
    in progress at step 1 starts there.
    """
    fault = (r.at_fault_collision & r.collision & r.present)[1:]
    before = np.concatenate([np.zeros((1, fault.shape[1]), bool), fault[:-1]])
    step, agent = np.nonzero(fault & ~before)
    return step + 1, agent


def at_fault_delta_v_events(r: Rollout) -> list[np.ndarray]:
    """Per agent [N], the delta-v (m/s, float64) of each of its at-fault collision events, in
    time order (empty arrays for agents without any)."""
    step, agent = at_fault_event_onsets(r)
    values = r.at_fault_delta_v_mps[step, agent].astype(np.float64)
    order = np.lexsort((step, agent))
    agent, values = agent[order], values[order]
    bounds = np.searchsorted(agent, np.arange(r.x.shape[1] + 1))
    return [values[bounds[i]:bounds[i + 1]] for i in range(r.x.shape[1])]


def survival_points(delta_v_mps: np.ndarray) -> tuple[list[float], list[float]]:
    """The empirical survival curve S(v) = share of events with delta-v > v, at v = 0 and at
    every distinct event value (a step function that drops at each point); empty with no
    events."""
    v = np.sort(np.asarray(delta_v_mps, np.float64))
    if v.size == 0:
        return [], []
    points = np.unique(np.concatenate([[0.0], v]))
    above = v.size - np.searchsorted(v, points, side="right")
    return points.tolist(), (above / v.size).tolist()


def severity_summary(delta_v_mps: np.ndarray) -> dict:
    """The paper's severity table over at-fault collision events: count, mean and max delta-v
    (m/s), the shares of events strictly above 1, 5 and 15 mph, and the survival points.
    Statistics of an empty set are None."""
    v = np.asarray(delta_v_mps, np.float64)
    out: dict = {"events": int(v.size),
                 "mean_mps": float(v.mean()) if v.size else None,
                 "max_mps": float(v.max()) if v.size else None}
    for mph in THRESHOLDS_MPH:
        out[f"share_above_{mph}mph"] = float((v > mph * MPH_IN_MPS).mean()) if v.size else None
    points, shares = survival_points(v)
    out["survival"] = {"delta_v_mps": points, "share_above": shares}
    return out
