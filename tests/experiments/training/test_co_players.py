"""Anchor-driven co-players: which agents the anchor drives (worked by hand on toy worlds),
that the assignment follows the seed and survives a resume, and that the trainer acts for them
with the anchor and leaves their transitions out of the loss, the steps and the score."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from experiments.pipeline.specs import PPOSpec, SpecError, build_spec, key_values
from experiments.training import ppo
from experiments.training.co_players import co_player_rows
from experiments.training.envs import TrainingEnv
from experiments.training.ppo import train_ppo
from sim.bench.harness import Stopwatch
from sim.core.env import SimSettings
from tests.ppo_toy_env import BINS, SLICES, ToyEnv
from tests.sim_fixtures import traffic_scene

# Three worlds: world 0 of 3 agents whose SDC is row 1, world 1 of 2 agents without an SDC,
# world 2 of 5 agents whose SDC is row 9; and world 3, a lone SDC.
WORLD_OF = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2, 2, 3])
IS_SDC = np.zeros(11, bool)
IS_SDC[[1, 9, 10]] = True


def _rows(share: float, seed: int) -> np.ndarray:
    return co_player_rows(WORLD_OF, IS_SDC, share, np.random.default_rng(seed))


def test_the_anchor_drives_a_share_of_each_worlds_other_agents_by_hand():
    # share 0.5: world 0 has 2 others -> exactly 1; world 1 (keeper: its first row, 3) has 1
    # other -> 0.5, i.e. 0 or 1; world 2 has 4 others -> exactly 2; the lone SDC none.
    for seed in range(20):
        rows = _rows(0.5, seed)
        assert not rows[[1, 3, 9, 10]].any()  # the SDC, or the first agent, stays the learner's
        assert rows[[0, 2]].sum() == 1 and rows[5:9].sum() == 2
    # share 0.25: world 2's 4 others give exactly 1; world 0's 2 others 0.5 (0 or 1).
    assert all(_rows(0.25, seed)[5:9].sum() == 1 for seed in range(20))
    assert not _rows(0.0, 0).any()


def test_stochastic_rounding_gives_the_share_in_expectation():
    # World 1's one other agent at share 0.5, world 0's two at 0.25 (0.5 of an agent): each is
    # anchor-driven in about half of the draws, where rounding would give always or never.
    draws = np.array([_rows(0.5, seed) for seed in range(2000)])
    assert 0.45 < draws[:, 4].mean() < 0.55
    quarter = np.array([_rows(0.25, seed)[[0, 2]].sum() for seed in range(2000)])
    assert 0.45 < quarter.mean() < 0.55 and set(quarter) == {0, 1}


def test_the_choice_among_the_others_is_uniform_and_follows_the_seed():
    np.testing.assert_array_equal(_rows(0.5, 7), _rows(0.5, 7))
    picks = np.array([_rows(0.5, seed)[5:9] for seed in range(2000)]).mean(0)
    np.testing.assert_allclose(picks, 0.5, atol=0.05)
    assert len({tuple(_rows(0.5, seed)) for seed in range(20)}) > 1


SCENES = [traffic_scene(n_agents=n, seed=k, scenario_id=f"co-{k}")
          for k, n in enumerate((5, 3, 1, 4))]


def _env(share: float, restart: bool = True) -> TrainingEnv:
    settings = SimSettings(mode="self-play", episode_steps=12)
    return TrainingEnv(SCENES, settings, 12, phases=2, restart_worlds=restart,
                       co_player_share=share)


@pytest.mark.parametrize("restart", [True, False])
def test_training_env_names_the_anchor_driven_slots_per_world(restart):
    env = _env(0.5, restart)
    env.reset(3)
    rng = np.random.default_rng(0)
    seen = []
    for _ in range(40):
        driven = env.anchor_driven
        for g, group in enumerate(env.groups):
            slots = driven[env._slots(g)]
            rows = group.agent_of if restart else np.arange(len(group.policy_agents))
            mapped = rows >= 0
            agents = group.policy_agents[rows[mapped]]
            assert not (slots[mapped] & group.world.is_sdc[agents]).any()
            assert not slots[~mapped].any()
            seen.append(slots[mapped].mean())
        env.step(np.stack([rng.integers(0, b, 12) for b in env.env.grid.bins], 1))
    assert 0.2 < np.mean(seen) < 0.5  # half of the others, the SDCs never
    assert not _env(0.0, restart).anchor_driven.any()


def test_the_assignment_follows_the_seed_and_is_restored_on_resume():
    a, b = _env(0.5), _env(0.5)
    a.reset(11)
    b.reset(11)
    rng = np.random.default_rng(1)
    for _ in range(30):
        np.testing.assert_array_equal(a.anchor_driven, b.anchor_driven)
        actions = np.stack([rng.integers(0, n, 12) for n in a.env.grid.bins], 1)
        a.step(actions)
        b.step(actions)
    restored = _env(0.5)
    restored.reset(99)
    restored.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(restored.anchor_driven, a.anchor_driven)


class CoPlayerToyEnv(ToyEnv):
    """The toy env with a fixed set of anchor-driven slots: the first slot of every world."""

    @property
    def anchor_driven(self) -> np.ndarray:
        return np.arange(self.num_agents) % self.per_world == 0


class GoalAnchor(torch.nn.Module):
    """An anchor whose head 0 puts (nearly) all its mass on the target class the toy shows, so
    the slots it drives reach their goal at the first step."""

    def forward(self, obs):
        n = obs.shape[0]
        return [obs[:, :BINS[0]] * 50.0] + [torch.zeros(n, b) for b in BINS[1:]]


def _spec(**overrides) -> PPOSpec:
    values = dict(network="cpu", total_steps=4_000, num_agents=64, horizon=8,
                  minibatch_size=128, seed=0, device="cpu", checkpoint_every=1,
                  anchor_co_player_share=0.25)
    return PPOSpec(**values | overrides)


def test_anchor_driven_transitions_are_out_of_the_buffer_steps_and_score():
    spec = _spec()
    env = CoPlayerToyEnv()
    state = ppo._initial_state(env, spec, SLICES, BINS, torch.device("cpu"))
    buf = ppo.RolloutBuffer.allocate(spec.horizon, env.num_agents, SLICES.obs_dim, len(BINS),
                                     "cpu")
    steps = ppo.collect_rollout(env, state, buf, torch.Generator().manual_seed(0), Stopwatch(),
                                co_player=GoalAnchor())
    driven = torch.from_numpy(env.anchor_driven)
    # Not in the loss: no active transition, zero actions, log-probabilities and values.
    assert buf.active[:, driven].sum() == 0 and (buf.active[:, ~driven] == 1).any()
    for part in (buf.actions, buf.logp, buf.values):
        assert not part[:, driven].any()
    # The steps count the learner's transitions only; the anchor's are counted apart.
    assert state.global_step == int(buf.active.sum())
    assert state.co_player_steps > 0 and state.co_player_steps + state.global_step <= \
        steps * env.num_agents
    # The anchor drove its slots (each reaches the goal at its first step) and its episodes
    # are tallied apart: a score of 1, while the random learner's stays near one half.
    assert state.co_tally.rates()["score"] == 1.0
    assert state.tally.rates()["score"] < 0.8


def test_a_run_reports_the_co_players_apart():
    result = train_ppo(CoPlayerToyEnv(), _spec(total_steps=600), SLICES, BINS,
                       anchor=GoalAnchor())
    row = result.history[0]  # the learner is still the random one it started as
    assert row["anchor_score"] == 1.0 and row["score"] < 0.8
    # A quarter of the slots are the anchor's, and they finish at once: they act a share of
    # the slot-steps below a quarter.
    assert 0 < row["anchor_driven_fraction"] < 0.25


def test_co_players_need_an_anchor_even_at_lambda_0():
    with pytest.raises(SpecError, match="anchor_co_player_share > 0 needs an anchor"):
        train_ppo(CoPlayerToyEnv(), _spec(kl_coef=0.0), SLICES, BINS)


def test_the_share_is_validated_and_key_neutral_at_zero():
    for bad in (-0.1, 1.0):
        with pytest.raises(SpecError, match="anchor_co_player_share"):
            build_spec(PPOSpec, {"anchor_co_player_share": bad})
    with pytest.raises(SpecError, match="needs co_players self-play"):
        build_spec(PPOSpec, {"anchor_co_player_share": 0.5, "co_players": "human-replay"})
    assert "anchor_co_player_share" not in key_values(PPOSpec())
    assert key_values(PPOSpec(anchor_co_player_share=0.5))["anchor_co_player_share"] == 0.5
