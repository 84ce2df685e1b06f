"""The failure sampler inside training: the weights reach each group's draw, finished episodes
are credited to their scenes, the history shows the draw, and a resume continues it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments.pipeline.specs import ppo_preset
from experiments.training.envs import TrainingEnv
from experiments.training.ppo import RunControl, train_ppo
from experiments.training.rl_run import make_training_env, run_rl, training_scenarios
from tests.ppo_toy_env import BINS, SLICES, ToyEnv
from tests.sim_fixtures import write_traffic_store

SPEC = {"num_agents": 8, "horizon": 16, "minibatch_size": 128, "episode_steps": 12,
        "torch_threads": 1, "seed": 5, "checkpoint_every": 1, "scene_sampler": "failure",
        "sampler_smoothing": 0.5, "sampler_floor": 0.2}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return write_traffic_store(tmp_path_factory.mktemp("curriculum") / "store", 3, "cur")


def _env(store, **changes) -> TrainingEnv:
    spec = ppo_preset("cpu", **{**SPEC, **changes})
    return make_training_env(training_scenarios(store, None), spec)


def _scenes_seen(env: TrainingEnv, steps: int) -> set[int]:
    env.reset(0)
    seen: set[int] = set()
    for _ in range(steps):
        *_, info = env.step(np.zeros((env.num_agents, 3), np.int64))
        seen |= set(info["scene"].tolist())
    return seen - {-1}


@pytest.mark.parametrize("restart_worlds", [True, False])
def test_the_weights_pick_the_scenes_and_each_slot_names_its_scene(store, restart_worlds):
    env = _env(store, world_restarts=restart_worlds)
    for only in (1, 2):
        weights = np.zeros(env.num_scenes)
        weights[only] = 1.0
        env.set_scene_weights(weights)
        # Past a period (two episodes) every group has redrawn its pool by the weights.
        assert _scenes_seen(env, 3 * SPEC["episode_steps"]) == {only}
    env.set_scene_weights(np.full(env.num_scenes, 1 / 3))
    assert _scenes_seen(env, 3 * SPEC["episode_steps"]) == {0, 1, 2}


class SceneToyEnv(ToyEnv):
    """ToyEnv whose world w is scene w % 3: scene 0 reaches its goal whatever the action,
    scene 1 always collides, scene 2 is the toy task (about half its episodes fail)."""

    num_scenes = 3

    def __init__(self):
        super().__init__(worlds=6, per_world=2, episode_steps=4)
        self.scene = np.repeat(np.arange(self.worlds) % 3, self.per_world)
        self.weights = None

    def set_scene_weights(self, weights) -> None:
        self.weights = np.asarray(weights)

    def step(self, actions):
        choice = actions[:, 0]
        self.target = np.select([self.scene == 0, self.scene == 1],
                                [choice, (choice - 1) % 3], self.target)
        obs, reward, terminated, truncated, info = super().step(actions)
        return obs, reward, terminated, truncated, info | {"scene": self.scene}


def test_finished_episodes_are_credited_to_their_scenes_each_rollout():
    # Smoothing 1: f = the last rollout's failure rate of every scene with a finished episode.
    # Scene 0 never fails (f0 = 0), scene 1 always (f1 = 1), scene 2 has f2 in [0, 1], so
    # with floor 0.3: p0 = 0.3 / 3 = 0.1 exactly, p1 = 0.1 + 0.7 / (1 + f2) >= p2.
    env = SceneToyEnv()
    spec = ppo_preset("cpu", num_agents=env.num_agents, horizon=8, minibatch_size=32,
                      total_steps=400, device="cpu", scene_sampler="failure",
                      sampler_smoothing=1.0, sampler_floor=0.3)
    result = train_ppo(env, spec, SLICES, BINS)
    assert env.weights[0] == pytest.approx(0.1)
    assert env.weights[1] >= env.weights[2] and env.weights.sum() == pytest.approx(1.0)
    last = result.history[-1]
    assert last["sampler_min_p"] == pytest.approx(0.1)
    assert last["sampler_max_p"] == pytest.approx(env.weights[1])


def _history(run_dir) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "history.jsonl").read_text().splitlines()]


def test_history_logs_the_draw_and_a_resume_continues_the_same_curriculum(store, tmp_path):
    spec = ppo_preset("cpu", **SPEC, total_steps=2000)
    straight = tmp_path / "straight"
    run_rl(store, straight, spec, control=RunControl(max_updates=4))
    rows = _history(straight)
    assert len(rows) == 4
    # Every scene keeps at least floor / N; the entropy is at most log2 3 (uniform).
    for row in rows:
        assert row["sampler_min_p"] >= 0.2 / 3 - 1e-12
        assert row["sampler_entropy_bits"] <= np.log2(3) + 1e-9
    resumed = tmp_path / "resumed"
    run_rl(store, resumed, spec, control=RunControl(max_updates=2))
    run_rl(store, resumed, spec, resume=True, control=RunControl(max_updates=2))
    again = _history(resumed)
    keys = ("sampler_entropy_bits", "sampler_max_p", "sampler_mean_failure", "global_step",
            "episodes", "loss")
    for a, b in zip(again, rows, strict=True):
        assert [a.get(k) for k in keys] == pytest.approx([b.get(k) for k in keys])
