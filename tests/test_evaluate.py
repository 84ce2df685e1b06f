"""Closed-loop evaluation: standard errors by hand, determinism, and sanity of the metrics."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

from experiments.evaluate import RandomActor, evaluate, mean_se
from tests.cli_helpers import assert_clean_error, spiced
from tests.sim_fixtures import traffic_scene, write_traffic_store


@dataclass
class ConstantActor:
    """Always the same bins (e.g. dx = 0: stand still)."""

    bins: tuple[int, int, int]
    kl_coef: float = 0.0

    def start(self, n: int, seed: int) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.tile(np.array(self.bins), (obs.shape[0], 1))


SCENES = [traffic_scene(seed=k, scenario_id=f"eval-{k}") for k in range(4)]


def test_mean_se_by_hand():
    # samples 1, 2, 3, 6: mean 3, sample std sqrt(14/3), se = sqrt(14/3)/2 = 1.0801
    m = mean_se(np.array([1.0, 2.0, 3.0, 6.0]))
    assert m["mean"] == 3.0 and m["n"] == 4
    assert m["se"] == pytest.approx(np.sqrt(14 / 3) / 2)
    assert mean_se(np.array([]))["mean"] is None and mean_se(np.array([2.0]))["se"] is None


def test_standing_still_makes_no_progress_and_reaches_no_goal():
    result = evaluate(ConstantActor((25, 25, 63)), SCENES, "human-replay", rollouts=1)
    m = result["metrics"]
    assert result["agents"] == len(SCENES)
    assert m["goal_reached"]["mean"] == 0.0 and m["score"]["mean"] == 0.0
    assert m["route_progress"]["mean"] < 0.05
    # the SDC drives 6 m/s on the log; standing still it ends ~54 m behind its final log state
    assert m["ade"]["mean"] > 20


def test_random_policy_is_deterministic_per_seed_and_rollouts_multiply_samples():
    a = evaluate(RandomActor((51, 51, 127)), SCENES, "self-play", rollouts=2, seed=3)
    b = evaluate(RandomActor((51, 51, 127)), SCENES, "self-play", rollouts=2, seed=3)
    assert a == b
    single = evaluate(RandomActor((51, 51, 127)), SCENES, "self-play", rollouts=1, seed=3)
    assert a["agents"] == 2 * single["agents"] == 2 * sum(s.num_agents for s in SCENES)


def test_eval_cli_end_to_end(tmp_path):
    write_traffic_store(tmp_path / "store", 12, "cli", fractions=(0.5, 0.0, 0.5))
    assert spiced("demos", "extract", tmp_path / "store", tmp_path / "demos",
                  "--scenarios", 6).returncode == 0
    proc = spiced("train", "bc", tmp_path / "demos", "--out", tmp_path / "bc.pt",
                  "--max-epochs", 2, "--batch-size", 128, "--device", "cpu", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["epochs_run"] == 2
    proc = spiced("eval", tmp_path / "bc.pt", tmp_path / "store", "--json",
                  "--episode-steps", 40)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["mode"] == "human-replay" and result["agents"] >= 1
    assert result["episode_steps"] == 40 and result["metrics"]["episode_length"]["mean"] <= 40
    assert set(result["metrics"]) >= {"score", "collision", "offroad", "route_progress", "ade"}
    assert_clean_error(spiced("eval", tmp_path / "missing.pt", tmp_path / "store"),
                       "missing.pt")
    assert_clean_error(spiced("train", "bc", tmp_path / "store", "--out", tmp_path / "x.pt"),
                       "not a spiced demonstrations manifest")


def test_episode_steps_sets_the_episode_length():
    still = ConstantActor((25, 25, 63))
    full = evaluate(still, SCENES, "human-replay")["metrics"]["episode_length"]["mean"]
    short = evaluate(still, SCENES, "human-replay", episode_steps=30)
    assert short["episode_steps"] == 30
    assert short["metrics"]["episode_length"]["mean"] == 30 < full
