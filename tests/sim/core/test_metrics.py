"""Episode metrics on hand-built rollouts with hand-worked values."""

from __future__ import annotations

import numpy as np
import pytest

from sim.core.metrics import METRICS, Rollout, episode_metrics, pooled


def _rollout(steps=4, n=3):
    s1 = steps + 1
    t = np.arange(s1, dtype=np.float32)
    log_x = np.stack([t * 2.5, t * 2.5, np.zeros(s1)], 1).astype(np.float32)  # 10 m paths

    def z(dtype=np.float32):
        return np.zeros((s1, n), dtype)

    r = Rollout(x=log_x.copy(), y=z(), heading=z(), present=np.ones((s1, n), bool),
                collision=z(bool), offroad=z(bool), goal_reached=z(bool),
                at_fault_collision=z(bool),
                at_fault_delta_v_mps=z(), log_x=log_x, log_y=z(), log_heading=z(),
                log_valid=np.ones((s1, n), bool), controlled=np.ones(n, bool),
                done_step=np.full(n, -1), world_of=np.zeros(n, np.int32),
                agent_type=np.ones(n, np.int8), is_sdc=np.array([True, False, False]),
                scenario_ids=["w0"])
    return r


def test_perfect_replay():
    m = episode_metrics(_rollout())
    assert set(m) == set(METRICS)
    for name in ("ade", "lateral_deviation", "longitudinal_deviation", "collision", "offroad"):
        np.testing.assert_allclose(m[name][0], 0.0)
    np.testing.assert_allclose(m["route_progress"][0][:2], 1.0)
    assert m["route_progress"][1].tolist() == [True, True, False]  # agent 2 never moves
    np.testing.assert_allclose(m["episode_length"][0], 4)


def test_displacement_errors_hand_worked():
    r = _rollout()
    # Agent 0: 1 m ahead and 2 m to the left of its log from step 1 on; the log heads +x.
    r.x[1:, 0] += 1.0
    r.y[1:, 0] += 2.0
    # Agent 1: heading +y in the log, so a +x error is lateral (to the right).
    r.log_heading[:, 1] = np.pi / 2
    r.x[1:, 1] += 3.0
    m = episode_metrics(r)
    assert m["ade"][0][0] == pytest.approx(np.sqrt(5))
    assert m["longitudinal_deviation"][0][0] == pytest.approx(1.0)
    assert m["lateral_deviation"][0][0] == pytest.approx(2.0)
    assert m["lateral_deviation"][0][1] == pytest.approx(3.0, abs=1e-5)
    assert m["longitudinal_deviation"][0][1] == pytest.approx(0.0, abs=1e-5)


def test_ade_uses_only_aligned_steps():
    r = _rollout()
    r.x[1:3, 0] += 1.0
    r.x[3:, 0] += 100.0
    r.present[3:, 0] = False  # removed: its later states do not count
    assert episode_metrics(r)["ade"][0][0] == pytest.approx(1.0)


def test_route_progress_is_the_projection_on_the_logged_path():
    r = _rollout()
    r.x[2:, 0] = 5.0  # stops half-way along its 10 m path...
    r.y[2:, 0] = 1.0  # ... 1 m beside it
    r.present[4, 1] = False
    r.x[3, 1] = 7.5
    value, valid = episode_metrics(r)["route_progress"]
    assert value[0] == pytest.approx(0.5) and value[1] == pytest.approx(0.75)
    r.goal_reached[3, 0] = True
    assert episode_metrics(r)["route_progress"][0][0] == 1.0


def test_events_score_and_start_step():
    r = _rollout()
    r.collision[0, 0] = True  # at the start step: the log's doing, not counted
    r.goal_reached[2, 0] = True
    r.collision[3, 1] = True
    r.at_fault_collision[3, 1] = True
    r.at_fault_delta_v_mps[3, 1] = 4.0
    r.goal_reached[4, 1] = True
    r.offroad[2, 2] = True
    r.done_step[:] = [2, -1, -1]
    m = episode_metrics(r)
    assert m["collision"][0].tolist() == [0, 1, 0]
    assert m["at_fault_collision"][0].tolist() == [0, 1, 0]
    assert m["offroad"][0].tolist() == [0, 0, 1]
    assert m["goal_reached"][0].tolist() == [1, 1, 0]
    assert m["score"][0].tolist() == [1, 0, 0]
    assert m["episode_length"][0].tolist() == [2, 4, 4]
    assert m["at_fault_delta_v"][0][1] == 4.0
    assert m["at_fault_delta_v"][1].tolist() == [False, True, False]


def test_agents_absent_at_the_start_are_not_valid():
    r = _rollout()
    r.present[0, 2] = False
    m = episode_metrics(r)
    assert not m["collision"][1][2] and not m["score"][1][2]
    p = pooled(m, np.array([True, True, True]))
    assert p["collision"] == 0.0
    assert np.isnan(pooled(m, np.zeros(3, bool))["ade"])
