"""VecEnv: mode masks, API and buffers, determinism, done rules, co-players, expert replay."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim.core.arrays import agent_state, last_displacement
from sim.core.control import (
    expert_delta_local,
    idm_accel,
    log_rows,
    log_step,
    log_tracks,
    replay_log,
)
from sim.core.dynamics import DELTA_LOCAL_GRID, ActionGrid, DynamicsSettings
from sim.core.dynamics import DynamicsSettings as Dyn
from sim.core.env import ROLE_EXPERT, ROLE_IDM, ROLE_LOG, ROLE_POLICY, SimSettings, VecEnv
from sim.core.events import EVENT_NAMES, EventSettings
from sim.core.metrics import episode_metrics, pooled
from sim.core.world import WorldSettings
from sim.data.gpudrive_json import read_json_file
from sim.data.scenario import AgentType
from sim.data.store import write_store
from sim.data.womd import read_womd_file
from sim.demos.replay import replay_report
from sim.errors import SpicedError
from tests.cli_helpers import assert_clean_error, spiced
from tests.paths import SHARED_DATA
from tests.sim_fixtures import make_scenario, straight_road, straight_track, traffic_scene
from tests.sim_twins import expert_np, idm_accel_np, idm_step_np, replay_log_np

DATA = SHARED_DATA


def _pool(n=4):
    return [traffic_scene(6 + 2 * k, seed=k, scenario_id=f"s{k}") for k in range(n)]


def _run(env, actions_fn, seed=0):
    obs = env.reset(seed)
    history = [obs.copy()]
    rewards = []
    while True:
        obs, reward, term, trunc, info = env.step(actions_fn(env))
        history.append(obs.copy())
        rewards.append(reward.copy())
        if info["episode_done"]:
            return np.stack(history), np.stack(rewards), info


def _straight_actions(env):
    # Keep the current forward displacement: bin of prev_dx, no lateral move, no turn.
    k = env.num_policy_agents
    a = np.empty((k, 3), np.int64)
    dx = env.world.prev_dx[env.policy_agents]
    a[:, 0] = np.clip(np.round((dx + 3.5) / 0.14), 0, 50)
    a[:, 1], a[:, 2] = 25, 63
    return a


def test_mode_masks():
    pool = _pool()
    expect = {
        "self-play": lambda w: (w.controlled, ROLE_POLICY),
        "human-replay": lambda w: (w.is_sdc, ROLE_POLICY),
        "idm": lambda w: (w.is_sdc, ROLE_POLICY),
        "log-replay": lambda w: (np.zeros(w.num_agents, bool), ROLE_POLICY),
    }
    for mode, fn in expect.items():
        env = VecEnv(pool, SimSettings(mode=mode))
        env.reset(0)
        mask, role = fn(env.world)
        assert ((env.role == role) == mask).all(), mode
        assert env.num_policy_agents == mask.sum()
        others = env.role[~mask]
        assert (others == (ROLE_IDM if mode == "idm" else ROLE_LOG)).all(), mode
    env = VecEnv(pool, SimSettings(mode="self-play"))
    env.reset(0)
    assert env.num_policy_agents == sum(6 + 2 * k for k in range(4))
    env = VecEnv(pool, SimSettings(mode="expert", expert_agents="vehicles"))
    env.reset(0)
    assert (env.role == ROLE_EXPERT).sum() == env.world.num_agents and env.num_policy_agents == 0


def test_target_agents_are_met_exactly_and_reset_resamples():
    env = VecEnv(_pool(), SimSettings(target_agents=25))
    obs = env.reset(0)
    assert obs.shape == (25, 1124) and obs.dtype == np.float32
    ids0 = env.world.scenario_ids
    seen = {tuple(ids0)}
    for seed in range(1, 6):
        env.reset(seed)
        assert env.num_policy_agents == 25
        seen.add(tuple(env.world.scenario_ids))
    assert len(seen) > 1
    env.reset(0)
    assert env.world.scenario_ids == ids0


def test_api_shapes_buffers_and_errors():
    env = VecEnv(_pool(2), SimSettings())
    with pytest.raises(SpicedError, match="reset"):
        env.step(np.zeros((1, 3), np.int64))
    obs = env.reset(0)
    k = env.num_policy_agents
    with pytest.raises(SpicedError, match="shape"):
        env.step(np.zeros((k, 2), np.int64))
    with pytest.raises(SpicedError, match="integer"):
        env.step(np.zeros((k, 3)))
    obs2, reward, term, trunc, info = env.step(_straight_actions(env))
    assert obs2 is obs  # the buffer is reused
    assert reward.shape == term.shape == trunc.shape == (k,)
    assert set(info) >= {*EVENT_NAMES, "delta_v_mps"}


def test_deterministic_given_seed():
    settings = SimSettings(target_agents=20)

    def rng_actions(env):
        return np.random.default_rng(env.t).integers(0, [51, 51, 127], (env.num_policy_agents, 3))

    a = _run(VecEnv(_pool(), settings), rng_actions, seed=3)
    b = _run(VecEnv(_pool(), settings), rng_actions, seed=3)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_log_replay_follows_the_log_and_reports_events():
    env = VecEnv(_pool(2), SimSettings(mode="log-replay", record=True))
    _run(env, lambda e: None)
    r = env.rollout()
    assert r.steps == 90
    np.testing.assert_allclose(r.x[r.log_valid], r.log_x[r.log_valid])
    np.testing.assert_array_equal(r.present, r.log_valid)
    m = episode_metrics(r)
    assert (m["collision"][0][m["collision"][1]] == 0).all()
    assert np.isclose(pooled(m, np.ones(len(r.controlled), bool))["ade"], 0.0)


def test_truncation_at_the_episode_end():
    env = VecEnv(_pool(1), SimSettings(episode_steps=5, events=EventSettings(goal_remove=False)))
    env.reset(0)
    for _ in range(4):
        _, _, term, trunc, info = env.step(_straight_actions(env))
        assert not trunc.any() and not info["episode_done"]
    _, _, term, trunc, info = env.step(_straight_actions(env))
    assert info["episode_done"] and (trunc | env.done[env.policy_agents]).all()
    with pytest.raises(SpicedError, match="over"):
        env.step(_straight_actions(env))


def test_goal_reaching_agent_is_removed_rewarded_once_and_zeroed():
    # One car 3 m from its goal at 10 m/s: it gets there in the first steps.
    track = straight_track(0.0, -2.0, 0.0, 10.0, steps=91)
    s = make_scenario([track], straight_road(), goals=np.array([[3.0, -2.0]]))
    env = VecEnv([s], SimSettings())
    env.reset(0)
    total, terminated = 0.0, 0
    while True:
        obs, reward, term, trunc, info = env.step(_straight_actions(env))
        total += reward.sum()
        terminated += term.sum()
        if info["episode_done"]:
            break
    assert total == 1.0 and terminated == 1 and env.t <= 3
    assert (obs == 0).all() and not env.world.present[0]


def test_collision_behaviour_stop_freezes_the_agent():
    # Car 0 is 5 m behind car 1 and 4 m/s faster: the policy keeps the speed and hits it.
    tracks = [straight_track(0.0, -2.0, 0.0, 10.0), straight_track(5.0, -2.0, 0.0, 6.0)]
    s = make_scenario(tracks, straight_road())
    env = VecEnv([s], SimSettings(mode="human-replay",
                                  events=EventSettings(collision_behaviour="stop")))
    env.reset(0)
    hit = None
    for _ in range(30):
        _, reward, term, _, info = env.step(_straight_actions(env))
        if term[0]:
            hit = env.t
            assert reward[0] == -1.0 and info["collision"][0] and info["at_fault_collision"][0]
            break
    assert hit is not None
    frozen = env.world.x[0]
    env.step(_straight_actions(env))
    assert env.world.x[0] == frozen and env.world.present[0]


def test_collision_penalty_is_paid_once_per_contact_under_continue():
    # As above, but the agent drives on through the car ahead: it stays in contact for several
    # steps and pays the penalty once per run of contact steps, not per step.
    tracks = [straight_track(0.0, -2.0, 0.0, 10.0), straight_track(5.0, -2.0, 0.0, 6.0)]
    s = make_scenario(tracks, straight_road())
    env = VecEnv([s], SimSettings(mode="human-replay"))
    env.reset(0)
    contact, paid = [], 0.0
    for _ in range(40):
        _, reward, term, _, info = env.step(_straight_actions(env))
        contact.append(bool(info["collision"][0]))
        paid += reward[0]
        if info["episode_done"]:
            break
    contact = np.array(contact)
    runs = int((contact & ~np.concatenate([[False], contact[:-1]])).sum())
    assert contact.sum() > runs >= 1
    assert paid == -runs


def test_expert_replay_tracks_the_log():
    tracks = [straight_track(0.0, -2.0, 0.2, 8.0, accel=0.5, yaw_rate=0.1),
              straight_track(-30.0, 2.0, 0.0, 5.0, accel=-0.3, yaw_rate=-0.05)]
    s = make_scenario(tracks, straight_road(), goals=np.array([[1e3, 0.0], [1e3, 0.0]]))
    for actions, bound in [("continuous", 1e-4), ("discrete", 0.15)]:
        env = VecEnv([s], SimSettings(mode="expert", expert_agents="all", expert_actions=actions,
                                      record=True))
        _run(env, lambda e: None)
        m = episode_metrics(env.rollout())
        ade, ok = m["ade"]
        assert ok.all() and ade.max() < bound, (actions, ade)


def test_idm_follower_brakes_behind_a_stopped_car():
    # Agent 1 (IDM) drives at 10 m/s toward agent 2, parked 40 m ahead on its logged path.
    sdc = straight_track(-60.0, 2.0, 0.0, 5.0)
    follower = straight_track(0.0, -2.0, 0.0, 10.0)
    parked = straight_track(40.0, -2.0, 0.0, 0.0)
    s = make_scenario([sdc, follower, parked], straight_road(), sdc_index=0)
    env = VecEnv([s], SimSettings(mode="idm", record=True))
    _run(env, lambda e: np.zeros((1, 3), np.int64) + [25, 25, 63])
    r = env.rollout()
    gap = r.x[:, 2] - r.x[:, 1] - 4.5
    assert not r.collision[:, 1].any()
    assert 0.5 < gap[-1] < 5.0  # closing in on the jam distance of 2 m
    assert abs(env.world.speed[1]) < 0.1


def test_idm_free_road_keeps_pace():
    car = straight_track(0.0, -2.0, 0.0, 10.0)
    sdc = straight_track(-60.0, 2.0, 0.0, 5.0)
    s = make_scenario([sdc, car], straight_road(length_m=1000.0), sdc_index=0)
    env = VecEnv([s], SimSettings(mode="idm", episode_steps=30))
    env.reset(0)
    for _ in range(30):
        env.step(np.array([[25, 25, 63]]))
    assert 8.0 < env.world.speed[1] <= 10.0 + 1e-9  # IDM settles below v_desired = 10


def test_bad_settings_are_refused():
    with pytest.raises(SpicedError, match="empty"):
        VecEnv([], SimSettings())
    with pytest.raises(SpicedError, match="mode must be one of"):
        SimSettings(mode="selfplay")
    with pytest.raises(SpicedError, match="expert_agents"):
        SimSettings(expert_agents="cars")
    with pytest.raises(SpicedError, match="target_agents"):
        SimSettings(target_agents=0)
    with pytest.raises(SpicedError, match="dynamics model"):
        Dyn(model="unicycle")
    with pytest.raises(SpicedError, match="control"):
        WorldSettings(control="some")
    with pytest.raises(SpicedError, match="delta_local"):
        VecEnv(_pool(1), SimSettings(mode="expert",
                                     dynamics=DynamicsSettings(model="bicycle")))


def test_bicycle_model_runs():
    env = VecEnv(_pool(1), SimSettings(dynamics=DynamicsSettings(model="bicycle"),
                                       action_space="continuous"))
    env.reset(0)
    x0 = env.world.x[env.policy_agents].copy()
    env.step(np.zeros((env.num_policy_agents, 2)))
    assert (env.world.x[env.policy_agents] > x0).all()  # still rolling at the logged speed


def _real_scenarios():
    if not DATA.exists():
        pytest.skip(f"real data not found at {DATA}")
    out = [s for f in sorted((DATA / "womd").glob("*.tfrecord")) for s in read_womd_file(f)]
    for f in sorted((DATA / "gpudrive_json").glob("*.json")):
        s = read_json_file(f)
        if s.num_steps == 91 and s.sdc_index >= 0:
            out.append(s)
    return out


@pytest.mark.shared_data
def test_replay_targets_on_real_data():
    scenarios = _real_scenarios()
    assert len(scenarios) >= 10
    cont = replay_report(scenarios, mode="expert-continuous")
    disc = replay_report(scenarios, mode="expert-discrete")
    assert cont["agents"] == disc["agents"] == len(scenarios)  # one SDC each
    assert cont["ade"] <= 0.01 and disc["ade"] <= 0.15
    assert disc["ade"] > cont["ade"]  # the bins cost something
    for report in (cont, disc):
        assert report["route_progress"] > 0.97
        assert report["collision_rate"] <= 0.1 and report["offroad_rate"] <= 0.1


@pytest.mark.shared_data
def test_log_replay_on_real_data_has_few_vehicle_collisions():
    scenarios = _real_scenarios()[:6]
    env = VecEnv(scenarios, SimSettings(mode="log-replay", record=True))
    _run(env, lambda e: None)
    r = env.rollout()
    np.testing.assert_array_equal(r.present, r.log_valid)  # tracks come and go with the log
    assert not r.log_valid.all()
    m = pooled(episode_metrics(r), r.agent_type == AgentType.VEHICLE)
    assert m["ade"] == 0.0 and m["collision"] < 0.2


def test_cli_replay_and_bench_json(tmp_path):
    import json


    write_store(_pool(3), tmp_path / "store")
    proc = spiced("sim", "replay", tmp_path / "store", "--mode", "expert-continuous", "--json")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    m = report["metrics"]
    assert report["agents"] == 3 and m["ade"]["mean"] < 1e-3 and m["collision"]["mean"] == 0.0
    # The field names of `spiced eval`, so one reader takes replays and evaluations.
    assert set(m) == {"collision", "offroad", "at_fault_collision", "goal_reached",
                      "route_progress", "ade", "lateral_deviation", "longitudinal_deviation"}
    assert [row["scenario_id"] for row in report["per_scenario"]] == ["s0", "s1", "s2"]
    assert set(report["per_scenario"][0]) == {"scenario_id", "agents", "collision", "offroad",
                                              "ade"}
    proc = spiced("sim", "replay", tmp_path / "store", "--mode", "log")
    assert proc.returncode == 0 and "log replay of 3 scenarios" in proc.stdout, proc.stderr
    proc = spiced("bench", "sim", tmp_path / "store", "--agents", "16", "--steps", "4",
                  "--repeats", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    bench = json.loads(proc.stdout)
    assert bench["agents"] == 16 and bench["obs_dim"] == 1124 and bench["agent_steps_per_s"] > 0
    assert bench["agent_steps_per_cpu_s"] > 0 and bench["peak_rss_mib"] > 0
    assert set(bench["time_split"]) == {"dynamics", "events", "observations"}
    assert_clean_error(spiced("sim", "replay", tmp_path / "missing"), "does not exist")


# ----------------------------------------------------------------------------- control kernels


def test_log_replay_kernels_match_twins():
    env = VecEnv(_pool(2), SimSettings(mode="log-replay"))
    env.reset(0)
    w = env.world
    w.log_valid[::3, 2] = False
    agents = env.log_agents[::2]
    rows = log_rows(w, agents)
    h = rows["heading"].astype(np.float64)
    np.testing.assert_allclose(rows["speed"], np.cos(h) * rows["vx"] + np.sin(h) * rows["vy"],
                               atol=1e-9)
    step = log_step(rows, 2)
    assert all(np.array_equal(getattr(step, k), rows[k][2]) for k in step._fields)
    replay_log(agents, 0.1, step, agent_state(w), last_displacement(w))
    want = replay_log_np(w, agents, 2)
    ok = want["present"]
    assert ok.any() and not ok.all()
    np.testing.assert_array_equal(w.present[agents], ok)
    for name in ("x", "y", "heading", "vx", "vy", "speed", "prev_dx", "prev_dy"):
        np.testing.assert_allclose(getattr(w, name)[agents][ok], want[name][ok], atol=1e-9)


def test_expert_kernel_matches_twin():
    env = VecEnv(_pool(2), SimSettings(mode="expert", expert_agents="all"))
    env.reset(0)
    w = env.world
    rng = np.random.default_rng(0)
    w.x += rng.normal(0, 0.3, w.num_agents)
    w.heading += rng.normal(0, 0.05, w.num_agents)
    w.log_valid[::3, 1] = False
    agents = env.expert_agents
    grid = DELTA_LOCAL_GRID.arrays()
    low, high, bins = grid
    for discrete in (False, True):
        out = np.zeros((len(agents), 3))
        expert_delta_local(agents, 1, discrete, grid, log_tracks(w), agent_state(w),
                           last_displacement(w), out)
        target = (w.log_x[agents, 1], w.log_y[agents, 1], w.log_heading[agents, 1])
        want = expert_np(w.x[agents], w.y[agents], w.heading[agents], w.prev_dx[agents],
                         w.prev_dy[agents], target, w.log_valid[agents, 1], low, high, bins,
                         discrete)
        np.testing.assert_allclose(out, want, atol=1e-9)


def test_idm_kernels_match_twin_on_real_scenes():
    rng = np.random.default_rng(0)
    for _ in range(200):
        args = rng.uniform([0, 0, -5, 0], [30, 30, 80, 30])
        assert idm_accel(*args, 2.0, 1.5, 1.5, 2.5, 4.0, 9.0) == pytest.approx(
            idm_accel_np(*args))
    # Without an SDC every agent is an IDM co-player, so the twin sees the same positions.
    scenarios = [dataclasses.replace(s, sdc_index=-1) for s in _real_scenarios()[:3]]
    env = VecEnv(scenarios, SimSettings(mode="idm"))
    env.reset(0)
    w = env.world
    assert env.num_policy_agents == 0
    for step in range(25):
        want = idm_step_np(env)
        env.step(None)
        idm = env.idm_agents
        np.testing.assert_allclose(w.x[idm], want[0][idm], atol=1e-6, err_msg=str(step))
        np.testing.assert_allclose(w.y[idm], want[1][idm], atol=1e-6)
        np.testing.assert_allclose(w.speed[idm], want[2][idm], atol=1e-9)
        np.testing.assert_array_equal(w.present[idm], want[3][idm])


def test_idm_late_tracks_enter_and_ended_tracks_leave():
    sdc = straight_track(-60.0, 2.0, 0.0, 5.0)
    late = straight_track(0.0, -2.0, 0.0, 8.0)
    late.valid[:10] = False
    gone = straight_track(30.0, -2.0, 0.0, 8.0)
    gone.valid[20:] = False
    s = make_scenario([sdc, late, gone], straight_road(), sdc_index=0)
    env = VecEnv([s], SimSettings(mode="idm", record=True))
    _run(env, lambda e: np.array([[25, 25, 63]]))
    r = env.rollout()
    assert not r.present[:10, 1].any() and r.present[10:, 1].all()
    np.testing.assert_allclose(r.x[10, 1], r.log_x[10, 1], atol=1e-5)
    leaves = np.argmin(r.present[:, 2])
    assert 15 <= leaves <= 25 and not r.present[leaves:, 2].any()


def test_self_play_may_run_past_the_logs():
    far = [dataclasses.replace(s, goal=s.goal + [1e3, 0]) for s in _pool(1)]
    env = VecEnv(far, SimSettings(episode_steps=120, record=True))
    _run(env, _straight_actions)
    r = env.rollout()
    assert r.steps == 120 and r.log_x.shape == r.x.shape
    assert not r.log_valid[91:].any() and r.present[120, env.policy_agents].all()
    ok = episode_metrics(r)["ade"][1]
    assert ok[env.policy_agents].all()


def test_road_cache_is_bounded():
    env = VecEnv(_pool(4), SimSettings(target_agents=30, road_cache_scenarios=2))
    for seed in range(6):
        env.reset(seed)
        assert env.world.num_worlds >= 3 and len(env._road_cache) == 2


def test_custom_action_grid_and_bad_episode_length():
    grid = ActionGrid(low=(-2.0, -0.1, -0.2), high=(2.0, 0.1, 0.2), bins=(5, 3, 9))
    env = VecEnv(_pool(1), SimSettings(grid=grid, episode_steps=3))
    env.reset(0)
    k = env.num_policy_agents
    x0 = env.world.x[env.policy_agents].copy()
    heading0 = env.world.heading[env.policy_agents].copy()
    env.step(np.tile([4, 1, 8], (k, 1)))  # dx bin 4 = +2.0 m (speed change limited), turn 0.2
    np.testing.assert_allclose(env.world.heading[env.policy_agents] - heading0, 0.2, atol=1e-9)
    assert (env.world.x[env.policy_agents] > x0).all()
    with pytest.raises(SpicedError, match="episode_steps"):
        VecEnv(_pool(1), SimSettings(episode_steps=0)).reset(0)
    with pytest.raises(SpicedError, match="axes"):
        VecEnv(_pool(1), SimSettings(grid=ActionGrid(low=(0.0,), high=(1.0,), bins=(3,))))


def test_expert_leaves_when_its_log_ends():
    short = straight_track(0.0, -2.0, 0.0, 8.0)
    short.valid[30:] = False
    full = straight_track(-30.0, 2.0, 0.0, 5.0)
    goals = np.array([[1e3, 0.0], [1e3, 0.0]])
    s = make_scenario([short, full], straight_road(), goals=goals)
    env = VecEnv([s], SimSettings(mode="expert", expert_agents="all", record=True))
    _run(env, lambda e: None)
    r = env.rollout()
    assert r.present[:30, 0].all() and not r.present[30:, 0].any() and r.done_step[0] == 30
    assert r.present[:, 1].all() and env.t == 90


def test_an_episode_state_saved_under_the_earlier_event_names_loads():
    """A checkpoint's episode state names the events `collided` and `at_fault` where today's
    say `collision` and `at_fault_collision`: it loads and continues the same episode."""
    settings = SimSettings(mode="self-play", episode_steps=20)
    env = VecEnv(_pool(), settings)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        env.step(rng.integers(0, [51, 51, 127], (env.num_policy_agents, 3)))
    saved = env.episode_state()
    old_names = {"was_collision": "was_collided", "events.collision": "events.collided",
                 "events.at_fault_collision": "events.at_fault"}
    assert set(old_names) <= set(saved)
    older = {old_names.get(k, k): v for k, v in saved.items()}
    again = VecEnv(_pool(), settings)
    again.reset(seed=3)
    again.load_episode_state(older)
    loaded = again.episode_state()
    assert sorted(loaded) == sorted(saved)
    assert all(np.array_equal(loaded[k], saved[k]) for k in saved)
    with pytest.raises(SpicedError, match="does not fit"):
        again.load_episode_state({k: v for k, v in older.items() if k != "events.collided"})
