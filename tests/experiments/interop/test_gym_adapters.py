"""Gymnasium / PettingZoo adapters: the libraries' own checkers, and the vector env
stepped beside the native training env it wraps."""

from __future__ import annotations

import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers.vector import RecordEpisodeStatistics
from pettingzoo.test import parallel_api_test

from experiments.interop.gym_scene import SceneParallelEnv, SdcEnv
from experiments.interop.gym_vector import SpicedVectorEnv, stand_still_action
from experiments.training.envs import TrainingEnv
from sim.core.env import SimSettings
from sim.core.events import EventSettings
from sim.errors import SpicedError
from tests.sim_fixtures import traffic_scene

# Short episodes and removal on collision: slots go dead, and worlds restart, within a few steps.
SETTINGS = SimSettings(episode_steps=12,
                       events=EventSettings(collision_behaviour="remove",
                                            offroad_behaviour="remove"))


@pytest.fixture(scope="module")
def scenes():
    return [traffic_scene(n_agents=6, seed=k, scenario_id=f"traffic-{k}") for k in range(4)]


def test_parallel_env_passes_pettingzoo_api_test(scenes):
    env = SceneParallelEnv(scenes[0], SETTINGS)
    assert env.possible_agents == [f"agent_{i}" for i in scenes[0].agent_id]
    with warnings.catch_warnings():
        # The test's complaints (a dead agent given a reward, an agent missing) are warnings.
        warnings.simplefilter("error")
        parallel_api_test(env, num_cycles=100)


def test_parallel_env_agents_leave_when_done(scenes):
    env = SceneParallelEnv(scenes[1], SETTINGS)
    obs, _ = env.reset(seed=3)
    seen_done, steps = set(), 0
    while env.agents:
        # Hard left at full throttle: agents leave the road or hit each other.
        actions = {a: np.array([50, 25, 126]) for a in env.agents}
        obs, rewards, term, trunc, infos = env.step(actions)
        assert set(obs) == set(rewards) == set(term) == set(actions)
        for agent in obs:
            if term[agent] or trunc[agent]:
                seen_done.add(agent)
                assert agent not in env.agents
        steps += 1
    assert seen_done == set(env.possible_agents)
    assert steps <= SETTINGS.episode_steps


@pytest.mark.parametrize("co_players", ["log", "idm"])
def test_single_agent_env_passes_gymnasium_check_env(scenes, co_players):
    env = SdcEnv(scenes, co_players, SETTINGS)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # No render modes: the render check needs an env made by gymnasium.make.
        check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=1)
    assert obs.shape == (1124,) and info["scenario_id"] in {s.scenario_id for s in scenes}


def test_vector_env_spaces_and_autoreset_mode(scenes):
    env = SpicedVectorEnv(scenes, 10, SETTINGS, phases=2)
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert env.single_observation_space.shape == (1124,)
    assert env.single_observation_space.dtype == np.float32
    assert isinstance(env.single_action_space, gym.spaces.MultiDiscrete)
    assert env.single_action_space.nvec.tolist() == list(SETTINGS.resolved_grid().bins)
    assert env.action_space.shape == (10, 3)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space and info["live"].all()
    with pytest.raises(SpicedError, match="shape"):
        env.step(np.zeros((9, 3), np.int64))


def test_vector_env_reset_takes_a_seed_list_as_gymnasium_does(scenes):
    env = SpicedVectorEnv(scenes, 8, SETTINGS)
    first, _ = env.reset(seed=list(range(8)))
    again, _ = env.reset(seed=list(range(8)))
    other, _ = env.reset(seed=[1] * 8)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    for bad in ([0, 1], [0.5] * 8, [-1] * 8, "0"):
        with pytest.raises(SpicedError, match="seed"):
            env.reset(seed=bad)


@pytest.mark.parametrize("phases", [1, 2])
def test_vector_env_keeps_gymnasiums_episode_statistics(scenes, phases):
    """Gymnasium's own RecordEpisodeStatistics counts every step of every row toward an episode
    (SAME_STEP): no episode is longer than the limit, and its return is the sum of the row's
    rewards since the last one ended. Every row is live at every step, reset included."""
    num_envs = 16
    env = RecordEpisodeStatistics(SpicedVectorEnv(scenes, num_envs, SETTINGS, phases=phases))
    _, infos = env.reset(seed=1)
    assert infos["live"].all()
    env.action_space.seed(0)
    running, length, lengths, terminated_rows = np.zeros(num_envs), np.zeros(num_envs, int), [], 0
    for _ in range(5 * SETTINGS.episode_steps):
        _, reward, term, trunc, infos = env.step(env.action_space.sample())
        assert infos["live"].all()
        running += reward
        length += 1
        ended = term | trunc
        if ended.any():
            episode = infos["episode"]
            np.testing.assert_array_equal(infos["_episode"], ended)
            np.testing.assert_allclose(episode["r"][ended], running[ended], atol=1e-6)
            np.testing.assert_array_equal(episode["l"][ended], length[ended])
            lengths += episode["l"][ended].tolist()
            # The last observation, for terminated rows too (an agent at its goal or removed).
            assert infos["final_obs"][ended].any(axis=1).all()
            terminated_rows += int(term.sum())
            running[ended], length[ended] = 0.0, 0
    assert lengths and max(lengths) <= SETTINGS.episode_steps
    assert terminated_rows > 0 and min(lengths) < SETTINGS.episode_steps


@pytest.mark.parametrize(("copy", "shared"), [(True, False), (False, False), (True, True)])
def test_vector_env_steps_as_the_training_env_it_wraps(scenes, copy, shared):
    """Same seed, same actions: the adapter's rows are the native env's, with SAME_STEP's
    final_obs for ended episodes and the live mask of the native `done` flags."""
    num_envs, seed = 10, 5
    env = SpicedVectorEnv(scenes, num_envs, SETTINGS, phases=2, copy=copy, shared_worlds=shared)
    native = TrainingEnv(scenes, SETTINGS, num_envs, 2, world_agents=None if shared else 1)
    obs, infos = env.reset(seed=seed)
    native_obs = native.reset(int(np.random.default_rng([seed]).integers(2**31)))
    np.testing.assert_array_equal(obs[infos["live"]], native_obs[~native.done])
    np.testing.assert_array_equal(infos["live"], ~native.done)
    env.action_space.seed(0)
    counts = {"terminated": 0, "truncated": 0, "restarts": 0} | ({"dead_rows": 0} if shared
                                                                  else {})
    for _ in range(40):
        actions = env.action_space.sample()
        obs, reward, term, trunc, infos = env.step(actions)
        n_obs, n_reward, n_term, n_trunc, out = native.step(actions)
        live = ~native.done
        np.testing.assert_array_equal(obs[live], n_obs[live])  # rows without an agent: zeros
        np.testing.assert_array_equal(reward, n_reward)
        np.testing.assert_array_equal(term, n_term)
        np.testing.assert_array_equal(trunc, n_trunc)
        np.testing.assert_array_equal(infos["live"], live)
        ended = term | trunc
        if ended.any():
            np.testing.assert_array_equal(infos["_final_obs"], ended)
            np.testing.assert_array_equal(infos["final_obs"][ended], out["final_obs"][ended])
            assert infos["final_obs"][ended].any(axis=1).all()
        else:
            assert "final_obs" not in infos
        dead = ~infos["live"]
        assert not obs[dead].any() and not reward[dead & ~term].any()
        assert shared or not dead.any()
        counts["terminated"] += int(term.sum())
        counts["truncated"] += int(trunc.sum())
        counts["restarts"] += int(infos["episode_start"].sum())
        if shared:
            counts["dead_rows"] += int(dead.sum())
    # The run exercised every case it checks.
    assert all(v > 0 for v in counts.values()), counts


def test_vector_env_shared_slot_is_dead_until_a_world_starts_in_it(scenes):
    env = SpicedVectorEnv(scenes, 6, SETTINGS, phases=1, shared_worlds=True)
    _, infos = env.reset(seed=2)
    live_before = infos["live"]
    revived = 0
    for _ in range(30):
        _, _, term, trunc, infos = env.step(np.tile([50, 25, 126], (6, 1)))
        live = infos["live"]
        # A slot comes back to life only when a world (re)starts in it, and dies only when its
        # agent's episode ends.
        assert not (live & ~live_before & ~infos["episode_start"]).any()
        assert not (~live & live_before & ~(term | trunc)).any()
        revived += int((live & ~live_before).sum())
        live_before = live
    assert revived > 0


def test_vector_env_copy_false_hands_out_the_native_buffer(scenes):
    env = SpicedVectorEnv(scenes, 4, dataclasses.replace(SETTINGS), copy=False)
    obs, _ = env.reset(seed=0)
    assert obs is env.training.step(np.zeros((4, 3), np.int64))[0]


def test_vector_env_step_results_are_not_overwritten_by_the_next_step(scenes):
    """With copy=True (the default) nothing handed out aliases a buffer the next step reuses."""
    env = SpicedVectorEnv(scenes, 6, SETTINGS)
    env.reset(seed=1)
    env.action_space.seed(1)
    for _ in range(15):
        result = env.step(env.action_space.sample())
        kept = [np.array(x, copy=True) for x in result[:4]]
        kept_infos = {k: np.array(v, copy=True) for k, v in result[4].items()}
        env.step(env.action_space.sample())
        for before, now in zip(kept, result[:4], strict=True):
            np.testing.assert_array_equal(before, now)
        for k, v in result[4].items():
            np.testing.assert_array_equal(kept_infos[k], v)


def _drive_off(env: SdcEnv, seed: int):
    """Hard left at full speed from reset(seed) until the episode ends; -> (steps, infos)."""
    env.reset(seed=seed)
    infos, done = [], False
    while not done:
        _, _, terminated, truncated, info = env.step(np.array([50, 25, 126]))
        infos.append(info)
        done = terminated or truncated
    return infos, terminated


def test_sdc_env_ends_the_episode_at_an_event_by_default(scenes):
    # The settings' own behaviour (continue) is replaced by the env's default, remove.
    continuing = SimSettings(episode_steps=40)
    default, kept_on = SdcEnv(scenes, "log", continuing), SdcEnv(scenes, "log", continuing,
                                                                  collision="continue",
                                                                  offroad="continue")
    stopped = SdcEnv(scenes, "log", continuing, collision="stop", offroad="stop")
    for seed in range(3):
        infos, terminated = _drive_off(default, seed)
        event = infos[-1]["offroad"] or infos[-1]["collision"]
        assert terminated and event and not infos[-1]["goal_reached"]
        assert not any(i["offroad"] or i["collision"] for i in infos[:-1])
        assert _drive_off(stopped, seed)[1]
        # Under continue the SDC drives on past its first event, to the time limit.
        infos, terminated = _drive_off(kept_on, seed)
        assert len(infos) == continuing.episode_steps and not terminated
    with pytest.raises(SpicedError, match="offroad must be one of"):
        SdcEnv(scenes, offroad="ignore")


def test_sdc_env_passes_stable_baselines3_check_env(scenes):
    sb3_checker = pytest.importorskip(
        "stable_baselines3.common.env_checker",
        reason="stable-baselines3 is not installed (optional group [sb3])")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(SdcEnv(scenes, "log", SETTINGS), warn=True)


def test_parallel_env_refuses_a_step_without_every_live_agent(scenes):
    env = SceneParallelEnv(scenes[0], SETTINGS)
    env.reset(seed=0)
    still = stand_still_action(SETTINGS.resolved_grid())
    assert still.tolist() == [25, 25, 63]
    actions = {a: still for a in env.agents}
    left_out = env.agents[2]
    del actions[left_out]
    with pytest.raises(SpicedError, match=f"no action for live agent {left_out}"):
        env.step(actions)
    # Standing still for a step: nobody moves, nobody leaves.
    obs, *_ = env.step({a: still for a in env.agents})
    assert set(obs) == set(env.agents) == set(env.possible_agents)


@pytest.mark.parametrize("action", [999, -1])
def test_every_adapter_refuses_out_of_range_actions(scenes, action):
    grid = SETTINGS.resolved_grid()
    vector = SpicedVectorEnv(scenes, 4, SETTINGS)
    vector.reset(seed=0)
    bad = np.tile(stand_still_action(grid), (4, 1))
    bad[1, 2] = action
    with pytest.raises(SpicedError, match=f"bin {action} at index \\(1, 2\\) is out of range "
                                          f"0..{grid.bins[2] - 1}"):
        vector.step(bad)
    sdc = SdcEnv(scenes, "log", SETTINGS)
    sdc.reset(seed=0)
    with pytest.raises(SpicedError, match=f"bin {action} at index \\(0,\\) is out of range"):
        sdc.step(np.array([action, 25, 63]))
    scene = SceneParallelEnv(scenes[0], SETTINGS)
    scene.reset(seed=0)
    actions = {a: stand_still_action(grid) for a in scene.agents}
    actions[scene.agents[0]] = np.array([25, action, 63])
    with pytest.raises(SpicedError, match=f"action of {scene.agents[0]}: bin {action}"):
        scene.step(actions)
    with pytest.raises(SpicedError, match="integer bin indices"):
        sdc.step(np.array([25.0, 25.0, 63.0]))


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"num_envs": 0}, "num_envs must be a whole number >= 1, got 0"),
    ({"num_envs": 2.5}, "num_envs must be a whole number >= 1, got 2.5"),
    ({"num_envs": True}, "num_envs must be a whole number >= 1, got True"),
    ({"num_envs": 4, "phases": 5}, "phases must be at most num_envs 4, got 5"),
    ({"num_envs": 4, "scenarios": "scenes/"}, "got the path 'scenes/'"),
    ({"num_envs": 4, "scenarios": None}, "non-empty list of Scenario objects, got None"),
    ({"num_envs": 4, "scenarios": []}, "non-empty list of Scenario objects, got \\[\\]"),
    ({"num_envs": 4, "scenarios": [1, 2]}, "must be Scenario objects, got int"),
])
def test_vector_env_validates_its_arguments(scenes, kwargs, message):
    kwargs = {"scenarios": scenes} | kwargs
    with pytest.raises(SpicedError, match=message):
        SpicedVectorEnv(kwargs.pop("scenarios"), kwargs.pop("num_envs"), SETTINGS, **kwargs)


@pytest.mark.parametrize("given", ["scenes/", None, []])
def test_scene_envs_validate_their_scenes(scenes, given):
    with pytest.raises(SpicedError, match="Scenario"):
        SdcEnv(given)
    with pytest.raises(SpicedError, match="SceneParallelEnv takes one Scenario"):
        SceneParallelEnv(given)
