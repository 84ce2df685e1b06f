"""The driving-side measure inside an evaluation: per-episode shares from batch rollouts
(a scene and its mirror give complementary shares), the summary worked by hand, the either-way
scenes that training and evaluation make from a spec, and a tiny train-and-evaluate run on
them."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from experiments.evaluation.driving_sides import DrivingSides, summarise_shares
from experiments.evaluation.evaluate import evaluate_checkpoint
from experiments.pipeline.scene_sources import either_way_scenes
from experiments.pipeline.specs import EvalSpec, PPOSpec, SpecError, build_spec, ppo_preset
from experiments.stages import EvalStage
from experiments.training.rl_run import run_rl, training_scenes
from sim.core.env import SimSettings, VecEnv
from sim.errors import SpicedError
from sim.generator import generate_scene


def _log_rollout(scenarios):
    env = VecEnv(scenarios, SimSettings(mode="log-replay", record=True))
    env.reset(0)
    while not env.step(None)[-1]["episode_done"]:
        pass
    r = env.rollout()
    return SimpleNamespace(rollout=r, policy=np.ones(r.world_of.shape, bool))


def test_a_scene_and_its_mirror_give_complementary_shares():
    scenes = [generate_scene(i, seed=9, families=["either_way"], traffic_side=side).scenario
              for i in range(3) for side in ("right", "left")]
    sides = DrivingSides()
    sides.add(_log_rollout(scenes), scenes, 0)
    shares = [row["share"] for row in sides.rows]
    assert set(np.round(shares, 6)) == {0.0, 1.0}
    np.testing.assert_allclose(np.add(shares[0::2], shares[1::2]), 1.0)
    assert all(row["right_m"] + row["left_m"] > 20 for row in sides.rows)


def test_summary_by_hand():
    s = summarise_shares([1.0, 0.0, math.nan, 1.0], right_m=30.0, left_m=10.0)
    assert s["episodes"] == 3 and s["undefined_episodes"] == 1
    assert s["share_mean"] == pytest.approx(2 / 3)
    se = math.sqrt(1 / 3) / math.sqrt(3)  # sample sd of (1, 0, 1) is sqrt(1/3)
    assert s["share_se"] == pytest.approx(se)
    assert s["share_lo"] == pytest.approx(2 / 3 - 1.96 * se) and s["share_hi"] == 1.0
    assert s["pooled_share"] == 0.75 and s["shares"] == [1.0, 0.0, None, 1.0]
    empty = summarise_shares([math.nan], 0.0, 0.0)
    assert empty["share_mean"] is None and empty["pooled_share"] is None


def test_either_way_scenes_per_split():
    train, test = either_way_scenes("train", 5), either_way_scenes("test", 5)
    assert not {s.scenario_id for s in train} & {s.scenario_id for s in test}
    assert all(a.equals(b) for a, b in zip(train, either_way_scenes("train", 5), strict=True))
    with pytest.raises(SpicedError, match="count"):
        either_way_scenes("test", None)


def test_train_and_evaluate_on_either_way_scenes(tmp_path):
    spec = ppo_preset("cpu", total_steps=2048, num_agents=32, minibatch_size=512,
                      checkpoint_every=1, training_scenes="either-way", train_scenarios=4)
    assert [s.scenario_id for s in training_scenes(tmp_path / "no-store", spec)] == [
        s.scenario_id for s in either_way_scenes("train", 4)]
    run_rl(tmp_path / "no-store", tmp_path / "run", spec)
    result = evaluate_checkpoint(tmp_path / "run" / "latest.pt", tmp_path / "no-store",
                                 EvalSpec(mode="self-play", limit=3, rollouts=2,
                                          scenes="either-way"))
    side = result["driving_side"]
    assert result["scenes"] == "either-way" and len(side["shares"]) == 6
    assert side["episodes"] + side["undefined_episodes"] == 6


def test_made_scenes_need_a_count():
    with pytest.raises(SpecError, match="either-way scenes need train_scenarios"):
        build_spec(PPOSpec, {"training_scenes": "either-way"})
    with pytest.raises(SpecError, match="either-way scenes need limit"):
        build_spec(EvalSpec, {"scenes": "either-way"})
    with pytest.raises(ValueError, match="either-way scenes need limit"):
        EvalStage(mode="self-play", scenes="either-way")
