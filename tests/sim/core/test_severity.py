"""Collision severity: at-fault events and the paper's summary against hand-worked events."""

from __future__ import annotations

import numpy as np
import pytest

from sim.core.metrics import Rollout
from sim.core.severity import MPH_IN_MPS, at_fault_delta_v_events, severity_summary, survival_points


def _rollout(steps: int, agents: int) -> Rollout:
    shape = (steps + 1, agents)
    z = np.zeros(shape, np.float32)
    f = np.zeros(shape, bool)
    return Rollout(x=z.copy(), y=z.copy(), heading=z.copy(), present=np.ones(shape, bool),
                   collision=f.copy(), offroad=f.copy(), goal_reached=f.copy(),
                   at_fault_collision=f.copy(),
                   at_fault_delta_v_mps=z.copy(), log_x=z.copy(), log_y=z.copy(),
                   log_heading=z.copy(), log_valid=np.ones(shape, bool),
                   controlled=np.ones(agents, bool), done_step=np.full(agents, -1),
                   world_of=np.zeros(agents, np.int32), agent_type=np.ones(agents, np.int8),
                   is_sdc=np.zeros(agents, bool), scenario_ids=["s"])


def _fault(r: Rollout, agent: int, steps: range, delta_v: list[float]) -> None:
    for t, v in zip(steps, delta_v, strict=True):
        r.collision[t, agent] = r.at_fault_collision[t, agent] = True
        r.at_fault_delta_v_mps[t, agent] = v


def test_events_are_runs_counted_at_their_first_step():
    r = _rollout(10, 3)
    _fault(r, 0, range(2, 5), [2.0, 5.0, 1.0])    # one event, 2.0 at impact
    _fault(r, 0, range(7, 8), [0.25])             # a second event
    r.collision[3, 1] = True                       # collision but not at fault: no event
    r.at_fault_delta_v_mps[3, 1] = 9.0
    _fault(r, 1, range(0, 1), [100.0])            # the start state is the log's: ignored
    _fault(r, 2, range(1, 2), [8.0])              # an event starting at step 1
    _fault(r, 2, range(9, 11), [4.0, 6.0])
    events = at_fault_delta_v_events(r)
    assert [v.tolist() for v in events] == [[2.0, 0.25], [], [8.0, 4.0]]


def test_severity_summary_by_hand():
    # Events 2.0, 0.3, 8.0, 4.0 m/s; 1 mph = 0.447 m/s, 5 mph = 2.235, 15 mph = 6.706.
    s = severity_summary(np.array([2.0, 0.3, 8.0, 4.0]))
    assert s["events"] == 4
    assert s["mean_mps"] == pytest.approx(3.575) and s["max_mps"] == 8.0
    assert (s["share_above_1mph"], s["share_above_5mph"], s["share_above_15mph"]) == \
        (0.75, 0.5, 0.25)
    assert s["survival"] == {"delta_v_mps": [0.0, 0.3, 2.0, 4.0, 8.0],
                             "share_above": [1.0, 0.75, 0.5, 0.25, 0.0]}


def test_thresholds_are_strict_and_empty_sets_have_no_statistics():
    s = severity_summary(np.array([MPH_IN_MPS, 5 * MPH_IN_MPS + 1e-9]))
    assert s["share_above_1mph"] == 0.5 and s["share_above_5mph"] == 0.5
    empty = severity_summary(np.zeros(0))
    assert empty["events"] == 0 and empty["mean_mps"] is None
    assert empty["share_above_15mph"] is None and survival_points(np.zeros(0)) == ([], [])
    # Repeated values make one drop of the curve.
    assert survival_points(np.array([1.0, 1.0, 2.0])) == ([0.0, 1.0, 2.0], [1.0, 1 / 3, 0.0])
