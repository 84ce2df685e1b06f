"""A stand-in ego for real scenes whose source flags no SDC (old GPUDrive / Nocturne JSON).

Human-replay, IDM, demonstrations and realism all drive or score "the SDC"; without one a scene
gives nothing. `data import` therefore marks, in a scene with no SDC flag, a stand-in ego by
this rule (WOMD scenes and JSON scenes that flag one keep their own):

  candidates  vehicles valid at the first step and at the current step (10) whose logged track
              travels at least `MIN_TRAVEL_M` (10 m, straight line from first to last valid
              position), so the policy has a route to drive and a goal away from its start
  preferred   among them, those valid at every step (a whole log to compare against); only
              when none is, every candidate
  chosen      the preferred candidate nearest, at the current step, to the scene's centre (the
              middle of the bounding box of every agent valid at that step), where the traffic
              is; ties go to the lowest agent index

A scene without any candidate keeps `sdc_index = -1`. The choice is recorded
(`Scenario.sdc_stand_in`, the store's `sdc_source` column: logged / stand-in / none) so tables
can say how many scenes rest on a stand-in.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sim.data.scenario import AgentType, Scenario

MIN_TRAVEL_M = 10.0


def stand_in_ego(s: Scenario) -> int:
    """The agent index the rule (module docstring) picks, or -1 when no vehicle qualifies."""
    c = s.current_time_index
    rows = np.arange(s.num_agents)
    first = np.argmax(s.valid, axis=1)
    last = s.num_steps - 1 - np.argmax(s.valid[:, ::-1], axis=1)
    travel = np.hypot(s.x[rows, last] - s.x[rows, first], s.y[rows, last] - s.y[rows, first])
    candidate = ((s.agent_type == AgentType.VEHICLE) & s.valid[:, 0] & s.valid[:, c]
                 & (travel >= MIN_TRAVEL_M))
    if not candidate.any():
        return -1
    whole = candidate & s.valid.all(axis=1)
    preferred = whole if whole.any() else candidate
    now = s.valid[:, c]
    cx = 0.5 * (s.x[now, c].min() + s.x[now, c].max())
    cy = 0.5 * (s.y[now, c].min() + s.y[now, c].max())
    distance = np.hypot(s.x[:, c].astype(np.float64) - cx, s.y[:, c].astype(np.float64) - cy)
    distance[~preferred] = np.inf
    return int(np.argmin(distance))


def with_stand_in_ego(s: Scenario) -> Scenario:
    """`s` itself when it flags an SDC or no vehicle qualifies; otherwise a copy whose SDC is
    the stand-in ego (`sdc_stand_in` True)."""
    if s.sdc_index >= 0:
        return s
    ego = stand_in_ego(s)
    if ego < 0:
        return s
    return dataclasses.replace(s, sdc_index=ego, sdc_stand_in=True)


def fully_valid_vehicles(s: Scenario) -> np.ndarray:
    """Indices of the vehicles valid at every step: with the stand-in ego, the agents realism
    evaluates in a stand-in scene (it has no tracks_to_predict of its own)."""
    return np.flatnonzero((s.agent_type == AgentType.VEHICLE) & s.valid.all(axis=1))
