"""PPO trainer on a toy env: it learns, masks done agents, anchors, and resumes exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from experiments.pipeline.specs import PPOSpec, SpecError
from experiments.training import ppo
from experiments.training.policy import BCNetwork
from experiments.training.ppo import EpisodeTally, RunControl, train_ppo
from sim.bench.harness import Stopwatch
from tests.ppo_toy_env import BINS, SLICES, ChainEnv, ToyEnv


def _spec(**overrides) -> PPOSpec:
    values = dict(network="cpu", total_steps=40_000, num_agents=64, horizon=8,
                  minibatch_size=128, learning_rate=3e-3, entropy_coef=0.01, value_coef=0.5,
                  gamma=0.9, seed=0, device="cpu", checkpoint_every=1)
    values.update(overrides)
    return PPOSpec(**values)


def test_ppo_learns_the_toy_task():
    result = train_ppo(ToyEnv(), _spec(), SLICES, BINS)
    scores = [row["score"] for row in result.history if "score" in row]
    assert np.mean(scores[:3]) < 0.65
    assert np.mean(scores[-3:]) > 0.9
    assert result.global_step >= 40_000


def test_only_active_transitions_count():
    tally = EpisodeTally(3)
    info = {"goal_reached": np.array([1, 0, 0], bool), "collision": np.array([0, 1, 0], bool),
            "offroad": np.zeros(3, bool)}
    tally.record(info, ended=np.array([1, 1, 0], bool), active=np.array([1, 0, 1], bool))
    # slot 1 was not active: its collision flag is ignored; slot 0 ends with a goal
    assert tally.finished["episodes"] == 1 and tally.finished["score"] == 1


def test_recent_rates_pool_the_last_updates_episodes():
    tally = EpisodeTally(2, window=2)
    none = np.zeros(2, bool)
    hits = {"goal_reached": np.array([1, 0], bool), "collision": none, "offroad": none}
    tally.record(hits, ended=np.ones(2, bool), active=np.ones(2, bool))
    assert tally.rates()["score"] == tally.rates()["score_recent"] == 0.5
    tally.reset_totals()
    # Nothing ended in this update yet; the window still holds the previous one.
    assert "score" not in tally.rates() and tally.rates()["score_recent"] == 0.5
    tally.record({"goal_reached": np.array([1, 1], bool), "collision": none, "offroad": none},
                 ended=np.ones(2, bool), active=np.ones(2, bool))
    rates = tally.rates()
    assert (rates["score"], rates["episodes"]) == (1.0, 2)
    assert (rates["score_recent"], rates["episodes_recent"]) == (0.75, 4)
    tally.reset_totals()
    tally.reset_totals()  # two updates later the first update has left the window of 2
    tally.record(hits, ended=np.ones(2, bool), active=np.ones(2, bool))
    assert (tally.rates()["score_recent"], tally.rates()["episodes_recent"]) == (0.5, 2)


def test_kl_coef_pulls_the_policy_toward_the_anchor():
    torch.manual_seed(5)
    anchor = BCNetwork(SLICES, BINS, width=16, hidden=32)
    free = train_ppo(ToyEnv(), _spec(total_steps=8_000), SLICES, BINS, anchor=anchor)
    tied = train_ppo(ToyEnv(), _spec(total_steps=8_000, kl_coef=1.0), SLICES, BINS,
                     anchor=anchor)
    assert "kl_to_anchor" in free.history[-1]
    assert tied.history[-1]["kl_to_anchor"] < 0.5 * free.history[-1]["kl_to_anchor"]
    with pytest.raises(SpecError, match="needs an anchor"):
        train_ppo(ToyEnv(), _spec(kl_coef=0.1), SLICES, BINS)


def test_resume_gives_the_same_next_update(tmp_path):
    spec = _spec(total_steps=4_000)
    straight = train_ppo(ToyEnv(), spec, SLICES, BINS, run_dir=tmp_path / "a",
                         control=RunControl(max_updates=3))
    train_ppo(ToyEnv(), spec, SLICES, BINS, run_dir=tmp_path / "b",
              control=RunControl(max_updates=2))
    resumed = train_ppo(ToyEnv(), spec, SLICES, BINS, run_dir=tmp_path / "b", resume=True,
                        control=RunControl(max_updates=1))
    assert resumed.updates == 3 and resumed.global_step == straight.global_step
    assert resumed.history[0]["loss"] == straight.history[2]["loss"]
    for a, b in zip(straight.policy.state_dict().values(), resumed.policy.state_dict().values(),
                    strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def _rollout(spec: PPOSpec):
    """One collected rollout of the toy env with a fresh policy: (state, buffer, generator)."""
    env = ToyEnv()
    state = ppo._initial_state(env, spec, SLICES, BINS, torch.device("cpu"))
    initial = (state.lstm_state[0].clone(), state.lstm_state[1].clone())
    buf = ppo.RolloutBuffer.allocate(spec.horizon, env.num_agents, SLICES.obs_dim, len(BINS), "cpu")
    generator = torch.Generator().manual_seed(0)
    ppo.collect_rollout(env, state, buf, generator, Stopwatch())
    return state, buf, initial


def _loss_gradient(state, buf, initial, advantages, returns, spec) -> list[torch.Tensor]:
    agents = torch.arange(buf.obs.shape[1])
    loss, _ = ppo.minibatch_loss(state.policy, None, buf, agents, initial, advantages, returns,
                                 spec, torch.Generator().manual_seed(0))
    return torch.autograd.grad(loss, list(state.policy.parameters()))


def test_done_agents_contribute_nothing_to_the_gradient():
    spec = _spec(horizon=16)
    torch.manual_seed(0)
    state, buf, initial = _rollout(spec)
    advantages, returns = ppo.compute_advantages(state, buf, spec)
    inactive = buf.active == 0
    assert inactive.any() and (buf.active == 1).any()
    base = _loss_gradient(state, buf, initial, advantages, returns, spec)

    def perturbed(where: torch.Tensor):
        """Copies of the buffer and targets with garbage in the transitions `where` [T, N]."""
        noisy = ppo.RolloutBuffer(**{k: v.clone() for k, v in vars(buf).items()})
        noisy.obs[where] = torch.randn(int(where.sum()), SLICES.obs_dim)
        noisy.actions[where] = torch.randint(0, 2, (int(where.sum()), len(BINS)))
        noisy.logp[where] = torch.randn(int(where.sum()))
        noisy.values[where] = torch.randn(int(where.sum()))
        adv, ret = advantages.clone(), returns.clone()
        adv[where] = 100.0 * torch.randn(int(where.sum()))
        ret[where] = 100.0 * torch.randn(int(where.sum()))
        return _loss_gradient(state, noisy, initial, adv, ret, spec)

    # Garbage in every inactive transition (obs, actions, old log-probs and values, targets):
    # the gradient is unchanged, since done slots are masked and their LSTM state is cleared at
    # the next episode start.
    for a, b in zip(base, perturbed(inactive), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
    # The same garbage in a few active transitions does change it (the check can fail).
    some_active = (buf.active == 1) & (torch.rand(buf.active.shape) < 0.05)
    changed = perturbed(some_active)
    assert any(not torch.allclose(a, b, rtol=1e-3, atol=1e-5)
               for a, b in zip(base, changed, strict=True))


def test_rollout_clears_lstm_state_at_episode_starts():
    spec = _spec(horizon=16)
    torch.manual_seed(0)
    state, buf, _ = _rollout(spec)
    starts = buf.starts == 1
    assert starts[1:].any() and (~starts[1:]).any()
    policy, n = state.policy, buf.obs.shape[1]
    with torch.no_grad():
        for t in range(1, buf.obs.shape[0]):
            # The value recorded at step t, recomputed from a zero LSTM state.
            _, fresh, _ = policy.step(buf.obs[t], policy.initial_state(n), torch.ones(n))
            at_start = starts[t]
            torch.testing.assert_close(fresh[at_start], buf.values[t][at_start])
            if t > 2:
                # Mid-episode the carried state matters: a zero state gives other values.
                assert not torch.allclose(fresh[~at_start], buf.values[t][~at_start])


def test_kl_rows_draw_a_share_of_the_counted_transitions_without_bias():
    mask = torch.tensor([1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.0])
    generator = torch.Generator().manual_seed(0)
    counted = set(mask.nonzero().squeeze(1).tolist())
    # At share 1 the anchor sees every counted transition and none of the masked ones.
    assert ppo.kl_rows(mask, 1.0, generator).tolist() == sorted(counted)
    values = torch.arange(10.0) ** 2  # a per-transition KL stand-in
    means = []
    for _ in range(4000):
        rows = ppo.kl_rows(mask, 0.25, generator)
        assert rows.numel() == 2 and len(set(rows.tolist())) == 2  # ceil(0.25 * 7)
        assert set(rows.tolist()) <= counted
        means.append(values[rows].mean())
    full = values[mask == 1].mean()
    assert abs(torch.stack(means).mean() - full) < 0.05 * full  # ~5 standard errors


def _rigged_value(policy, value: float) -> None:
    """Make the value head output `value` for every input."""
    with torch.no_grad():
        policy.critic.weight.zero_()
        policy.critic.bias.fill_(value)


@pytest.mark.parametrize("horizon", [5, 7])
def test_time_limit_bootstraps_from_the_last_observation(horizon):
    # With V = 1 / (1 - gamma), the true value of the never-ending task, every TD error is
    # zero, including at the time limit: r + gamma * V(final obs) - V = 1 + 9 - 10.
    spec = _spec(horizon=horizon, gamma=0.9, gae_lambda=0.95)
    env = ChainEnv(num_agents=8, length=3, ends="truncate")
    state = ppo._initial_state(env, spec, SLICES, BINS, torch.device("cpu"))
    _rigged_value(state.policy, 10.0)
    buf = ppo.RolloutBuffer.allocate(spec.horizon, env.num_agents, SLICES.obs_dim, len(BINS), "cpu")
    ppo.collect_rollout(env, state, buf, torch.Generator().manual_seed(0), Stopwatch())
    assert buf.dones.sum() > 0
    torch.testing.assert_close(buf.final_values, 10.0 * buf.dones)
    advantages, returns = ppo.compute_advantages(state, buf, spec)
    torch.testing.assert_close(advantages, torch.zeros_like(advantages), atol=1e-5, rtol=0)
    torch.testing.assert_close(returns, torch.full_like(returns, 10.0), atol=1e-5, rtol=0)


def test_termination_does_not_bootstrap():
    spec = _spec(horizon=6, gamma=0.9)
    env = ChainEnv(num_agents=8, length=3, ends="terminate")
    state = ppo._initial_state(env, spec, SLICES, BINS, torch.device("cpu"))
    _rigged_value(state.policy, 10.0)
    buf = ppo.RolloutBuffer.allocate(spec.horizon, env.num_agents, SLICES.obs_dim, len(BINS), "cpu")
    ppo.collect_rollout(env, state, buf, torch.Generator().manual_seed(0), Stopwatch())
    assert (buf.final_values == 0).all()
    advantages, _ = ppo.compute_advantages(state, buf, spec)
    ends = buf.dones == 1
    # The TD error at each terminal step is r - V = 1 - 10: nothing is bootstrapped.
    delta = buf.rewards + 0.9 * torch.cat([buf.values[1:], torch.zeros(1, 8)]) \
        * (1 - buf.dones) - buf.values
    torch.testing.assert_close(delta[ends], torch.full_like(delta[ends], -9.0), atol=1e-5, rtol=0)
    assert advantages[ends].max() < -8.0


@pytest.mark.slow
@pytest.mark.parametrize("ends", ["truncate", "terminate"])
def test_learned_values_match_the_true_values(ends):
    # PPO's value head, trained on the chain, learns the true values: with the time limit
    # bootstrapped it does not learn the cap (which its LSTM could count to) as an ending.
    gamma, length = 0.8, 4
    spec = _spec(total_steps=24_000, num_agents=32, horizon=8, minibatch_size=256, gamma=gamma,
                 value_clip=100.0, value_coef=1.0, learning_rate=3e-3, anneal_lr=False)
    env = ChainEnv(num_agents=32, length=length, ends=ends)
    result = train_ppo(env, spec, SLICES, BINS)
    policy = result.policy
    state = policy.initial_state(env.num_agents)
    obs, starts = torch.from_numpy(env.reset(0)), torch.ones(env.num_agents)
    learned, true = [], []
    with torch.no_grad():
        for t in range(length):
            _, value, state = policy.step(obs, state, starts)
            learned.append(value.mean().item())
            true.append(1 / (1 - gamma) if ends == "truncate"
                        else (1 - gamma ** (length - t)) / (1 - gamma))
            obs = torch.from_numpy(env.step(np.zeros((env.num_agents, 3), np.int64))[0])
            starts = torch.zeros(env.num_agents)
    np.testing.assert_allclose(learned, true, atol=0.25)
