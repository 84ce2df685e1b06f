"""Slots keep learning: `SlotEnv` restarts a world the step its last agent finishes,
with the same termination / truncation rules as a fresh `VecEnv` episode of that scenario, and
the rollout's policy forward sees only the live rows."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from experiments.pipeline.specs import PPOSpec
from experiments.training import ppo
from experiments.training.envs import TrainingEnv
from experiments.training.ppo_state import spec_differences
from sim.bench.harness import Stopwatch
from sim.core.env import SimSettings, VecEnv
from sim.core.events import EventSettings
from sim.core.slots import SlotEnv
from tests.ppo_toy_env import BINS, SLICES, ToyEnv
from tests.sim_fixtures import traffic_scene

SCENES = [traffic_scene(seed=k, scenario_id=f"slot-{k}") for k in range(3)]


def _settings(mode="self-play", length=6, behaviour="remove", goal_radius_m=2.0):
    return SimSettings(mode=mode, episode_steps=length,
                       events=EventSettings(collision_behaviour=behaviour,
                                            offroad_behaviour=behaviour,
                                            goal_radius_m=goal_radius_m))


def _actions(rng, env, n):
    return np.stack([rng.integers(0, b, n) for b in env.grid.bins], 1)


def _fresh(scenario_id: str, settings: SimSettings) -> VecEnv:
    scene = next(s for s in SCENES if s.scenario_id == scenario_id)
    return VecEnv([scene], SimSettings(**{**vars(settings), "resample": False}))


def test_world_with_no_live_agent_restarts_at_once():
    # Every agent reaches its goal at the first step: the world is done and the next one in
    # the queue takes its slots in the same step, its rows that world's first observation.
    settings = _settings(goal_radius_m=1e4)
    env = SlotEnv(SCENES, settings, slots=12, pool_factor=3)
    env.reset(0)
    world = int(env._world_of_slot()[0])
    for step in range(1, 4):
        obs, reward, term, trunc, info = env.step(np.zeros((12, 3), np.int64))
        assert term.all() and not trunc.any()
        np.testing.assert_array_equal(reward, np.ones(12))  # the goal, paid once
        assert info["started"].all() and info["live"].all()
        new_world = int(env._world_of_slot()[0])
        assert new_world != world and env.world_start[new_world] == step
        fresh = _fresh(env.world.scenario_ids[new_world], settings).reset(0)
        np.testing.assert_allclose(obs, fresh, rtol=0, atol=1e-6)
        world = new_world


@pytest.mark.parametrize("mode", ["self-play", "human-replay"])
def test_restarted_episodes_follow_the_rules_of_a_fresh_episode(mode):
    # Each episode a slot runs, termination, truncation, rewards (penalties once per event)
    # and observations, equals a fresh simulator's episode of that scenario under the same
    # actions, also for episodes that start mid-stream (their logged agents on the world's
    # own clock in human-replay).
    settings = _settings(mode=mode, length=6)
    slots = 12 if mode == "self-play" else 1
    env = SlotEnv(SCENES, settings, slots=slots, pool_factor=2, period_episodes=3)
    obs = env.reset(3)
    started = env.slot_info()["started"].copy()
    rng = np.random.default_rng(1)
    checked = {"restarted": 0, "terminated": 0, "truncated": 0}
    episode = None
    for period in range(4):
        for _ in range(env.period_steps):
            if episode is None and started[0]:
                world = int(env._world_of_slot()[0])
                rows = np.flatnonzero(env._world_of_slot() == world)
                bare = _fresh(env.world.scenario_ids[world], settings)
                np.testing.assert_allclose(obs[rows], bare.reset(0), rtol=0, atol=1e-6)
                episode = (rows, bare, env.world_start[world] > 0)
            actions = _actions(rng, env, slots)
            obs, reward, term, trunc, info = env.step(actions)
            started = info["started"].copy()
            if episode is None:
                continue
            rows, bare, restarted = episode
            b_obs, b_reward, b_term, b_trunc, _ = bare.step(actions[rows])
            np.testing.assert_allclose(reward[rows], b_reward, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(term[rows], b_term)
            np.testing.assert_array_equal(trunc[rows], b_trunc)
            going = ~bare.done[bare.policy_agents] & ~b_trunc
            # Rows still driving, and the truncated ones' last observations (to bootstrap
            # from; their slots may already hold the next world), are the fresh episode's.
            np.testing.assert_allclose(obs[rows][going], b_obs[going], rtol=0, atol=1e-6)
            np.testing.assert_allclose(info["final_obs"][rows][b_trunc], b_obs[b_trunc],
                                       rtol=0, atol=1e-6)
            checked["truncated"] += int(b_trunc.any())
            checked["terminated"] += int(b_term.any())
            if not going.any():
                checked["restarted"] += int(restarted)
                episode = None
        obs = env.reset(10 + period)
        started, episode = env.slot_info()["started"].copy(), None
    assert checked["restarted"] >= 2 and checked["truncated"] >= 2


def test_training_env_scores_only_first_episodes_that_can_finish():
    # Worlds done at every step restart at every step: all their episodes train, but only each
    # world's first one per period, started early enough to end in the period, is scored.
    # 24 slots, a pool of 8 worlds of 12 agents, period 2 x 4 steps: worlds 0-1 start at step
    # 0, 2-3 at 1, 4-5 at 2, 6-7 at 3 (first episodes, scored: they can end by step 8), then
    # 0-1 again at step 4 (second episodes, not).
    env = TrainingEnv(SCENES, _settings(goal_radius_m=1e4, length=4), 24, phases=1)
    env.reset(0)
    group = env.groups[0]
    assert group.world.num_worlds == 8 and group.period_steps == 8
    scored_ends = []
    for _ in range(group.period_steps):
        _, _, term, _, info = env.step(np.zeros((24, 3), np.int64))
        assert term.all() and info["episode_start"].all() and info["next_active"].all()
        scored_ends.append(int((~info["unscored"]).sum()))
    assert scored_ends == [24, 24, 24, 24, 0, 0, 0, 0]


def test_pool_redraws_stay_spread_over_phases():
    # Two groups of 4 slots, period 2 x 6 steps: group 1's first period is cut at half, so
    # the groups redraw their pools half a period apart from then on.
    env = TrainingEnv(SCENES, _settings(behaviour="continue", length=6), 8, phases=2)
    env.reset(0)
    rng = np.random.default_rng(1)
    redraws = {0: [], 1: []}
    for t in range(1, 31):
        env.step(_actions(rng, env.env, 8))
        for g in (0, 1):
            if env.groups[g].t == 0:
                redraws[g].append(t)
    assert redraws == {0: [12, 24], 1: [6, 18, 30]}


def test_policy_step_live_gathers_and_scatters():
    env = ToyEnv(worlds=4, per_world=4)
    spec = PPOSpec(network="cpu", num_agents=env.num_agents, device="cpu")
    state = ppo._initial_state(env, spec, SLICES, BINS, torch.device("cpu"))
    buf = ppo.RolloutBuffer.allocate(2, env.num_agents, SLICES.obs_dim, len(BINS), "cpu")
    gen = torch.Generator().manual_seed(0)
    buf.obs[0] = torch.rand(buf.obs[0].shape, generator=gen)
    h, c = torch.rand(16, state.lstm_state[0].shape[1], generator=gen), torch.rand(
        16, state.lstm_state[1].shape[1], generator=gen)
    h0, c0 = h.clone(), c.clone()
    live = np.arange(16) % 3 != 0
    with torch.inference_mode():
        logits, values, (h_all, c_all) = state.policy.step(buf.obs[0], (h0, c0), buf.starts[0])
        ppo.policy_step_live(state.policy, buf, 0, (h, c), live, gen)
    dead = ~torch.from_numpy(live)
    assert torch.equal(h[dead], h0[dead]) and torch.equal(c[dead], c0[dead])
    torch.testing.assert_close(h[~dead], h_all[~dead])
    torch.testing.assert_close(c[~dead], c_all[~dead])
    torch.testing.assert_close(buf.values[0][~dead], values[~dead])
    expected = ppo.log_prob([head[~dead] for head in logits], buf.actions[0][~dead])
    torch.testing.assert_close(buf.logp[0][~dead], expected)
    assert (buf.values[0][dead] == 0).all() and (buf.actions[0][dead] == 0).all()


def test_rollout_forward_runs_on_live_rows_only(monkeypatch):
    env = ToyEnv(worlds=8, per_world=4, episode_steps=6)
    spec = PPOSpec(network="cpu", num_agents=env.num_agents, horizon=12, device="cpu")
    state = ppo._initial_state(env, spec, SLICES, BINS, torch.device("cpu"))
    rows_seen, inside = [], []
    step, live_step = state.policy.step, ppo.policy_step_live

    def counting_step(obs, lstm_state, starts):
        if inside:
            rows_seen.append(obs.shape[0])
        return step(obs, lstm_state, starts)

    def marked(*args):
        inside.append(True)
        try:
            live_step(*args)
        finally:
            inside.clear()

    state.policy.step = counting_step
    monkeypatch.setattr(ppo, "policy_step_live", marked)
    buf = ppo.RolloutBuffer.allocate(spec.horizon, env.num_agents, SLICES.obs_dim, len(BINS), "cpu")
    ppo.collect_rollout(env, state, buf, torch.Generator().manual_seed(0), Stopwatch())
    live = [int(buf.active[t].sum()) for t in range(spec.horizon)]
    assert min(live) < env.num_agents  # the toy env has dead rows to skip
    assert rows_seen == [n for n in live if n > 0]
    assert (buf.logp[buf.active == 0] == 0).all() and (buf.values[buf.active == 0] == 0).all()


def test_runs_stored_before_world_restarts_resume_without_them():
    stored = PPOSpec(world_restarts=False).model_dump(mode="json")
    del stored["world_restarts"]  # a stored spec may lack the field: it reads as off
    assert spec_differences(stored, PPOSpec(world_restarts=False)) == []
    assert spec_differences(stored, PPOSpec()) == ["world_restarts"]
