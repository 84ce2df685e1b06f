"""PPO trainer on a toy env: it learns, masks done agents, anchors, and resumes exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from experiments.policy import BCNetwork
from experiments.ppo import EpisodeTally, train_ppo
from experiments.specs import PPOSpec, SpecError
from tests.ppo_toy_env import BINS, SLICES, ToyEnv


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
    info = {"goal": np.array([1, 0, 0], bool), "collision": np.array([0, 1, 0], bool),
            "offroad": np.zeros(3, bool)}
    tally.record(info, ended=np.array([1, 1, 0], bool), active=np.array([1, 0, 1], bool))
    # slot 1 was not active: its collision flag is ignored; slot 0 ends with a goal
    assert tally.finished["episodes"] == 1 and tally.finished["score"] == 1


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
    straight = train_ppo(ToyEnv(), spec, SLICES, BINS, run_dir=tmp_path / "a", max_updates=3)
    train_ppo(ToyEnv(), spec, SLICES, BINS, run_dir=tmp_path / "b", max_updates=2)
    resumed = train_ppo(ToyEnv(), spec, SLICES, BINS, run_dir=tmp_path / "b", resume=True,
                        max_updates=1)
    assert resumed.updates == 3 and resumed.global_step == straight.global_step
    assert resumed.history[0]["loss"] == straight.history[2]["loss"]
    for a, b in zip(straight.policy.state_dict().values(), resumed.policy.state_dict().values(),
                    strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
