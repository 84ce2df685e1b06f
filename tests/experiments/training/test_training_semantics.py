"""Training semantics on the real simulator: the autoreset contract of `TrainingEnv` (active
mask, zero reward after done, truncation with the final observation, episode starts, staggered
phases), exact resume, Ctrl-C, and the paths `make demo` and the paper's comparisons take
(a PPO checkpoint evaluated in every mode, training against human-replay co-players)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from experiments.pipeline.checkpoints import load_checkpoint
from experiments.pipeline.specs import ppo_preset
from experiments.training.bc import grid_dict
from experiments.training.envs import TrainingEnv
from experiments.training.policy import ObsSlices
from experiments.training.ppo import RunControl, train_ppo
from experiments.training.rl_run import make_training_env
from sim.core.env import SimSettings, VecEnv
from sim.core.events import EventSettings
from sim.core.observe import LAYOUT
from tests.cli_helpers import ROOT, spiced
from tests.sim_fixtures import traffic_scene, write_traffic_store

SCENES = [traffic_scene(seed=k, scenario_id=f"sem-{k}") for k in range(3)]


def _settings(length: int, behaviour: str) -> SimSettings:
    return SimSettings(mode="self-play", episode_steps=length,
                       events=EventSettings(collision_behaviour=behaviour,
                                            offroad_behaviour=behaviour))


def _random_actions(rng, env, n):
    return np.stack([rng.integers(0, b, n) for b in env.env.grid.bins], 1)


def test_autoreset_contract_and_final_observation():
    # The lock-step contract (restart_worlds=False); tests/sim/core/test_slots.py covers the
    # default.
    env = TrainingEnv(SCENES, _settings(12, "remove"), 8, restart_worlds=False)
    # The same first episode, stepped by hand on a bare simulator.
    bare = VecEnv(SCENES, SimSettings(**{**vars(_settings(12, "remove")), "target_agents": 8}))
    obs = env.reset(5)
    bare_obs = bare.reset(int(np.random.default_rng(5).integers(2**31)))
    np.testing.assert_array_equal(obs, bare_obs)
    rng = np.random.default_rng(0)
    done = np.zeros(8, bool)
    saw_done = saw_truncation = False
    for t in range(1, 25):
        actions = _random_actions(rng, env, 8)
        obs, reward, term, trunc, info = env.step(actions)
        np.testing.assert_array_equal(info["active"], ~done)
        assert not (reward[done] != 0).any() and not term[done].any() and not trunc[done].any()
        assert not (term & trunc).any()
        done |= term
        saw_done |= bool(term.any())
        if t <= 12:
            bare_obs, *_ = bare.step(actions)
        if info["episode_start"].any():
            # Lock-step: every slot at once, at the 12-step limit (or when all are done).
            assert info["episode_start"].all() and (t % 12 == 0 or done.all())
            np.testing.assert_array_equal(trunc, ~done)
            if t == 12:
                np.testing.assert_array_equal(info["final_obs"][trunc], bare_obs[trunc])
                assert not np.array_equal(obs[trunc], info["final_obs"][trunc])  # new episode
                saw_truncation = bool(trunc.any())
            done[:] = False
        else:
            assert not trunc.any()
    assert saw_done and saw_truncation


def test_groups_run_at_spread_phases():
    env = TrainingEnv(SCENES, _settings(12, "continue"), 8, phases=2, restart_worlds=False)
    env.reset(0)
    rng = np.random.default_rng(1)
    starts = {0: [], 1: []}
    for t in range(1, 31):
        info = env.step(_random_actions(rng, env, 8))[4]
        for g in (0, 1):
            if info["episode_start"][4 * g: 4 * g + 4].all():
                starts[g].append(t)
            else:
                assert not info["episode_start"][4 * g: 4 * g + 4].any()
    # Group 1's first episode is cut at half the length; after that both run full episodes
    # (unless all of a group's agents reach their goals first, which random driving does not).
    assert starts == {0: [12, 24], 1: [6, 18, 30]}


def _train(run_dir, spec, updates, resume=False, on_update=None):
    env = make_training_env(SCENES, spec)
    return train_ppo(env, spec, ObsSlices.from_layout(LAYOUT), env.env.grid.bins,
                     run_dir=run_dir, resume=resume, control=RunControl(max_updates=updates),
                     on_update=on_update,
                     obs_layout=LAYOUT.describe(), action_grid=grid_dict(env.env.grid))


SPEC = dict(num_agents=8, horizon=8, minibatch_size=32, total_steps=100_000, episode_steps=20,
            episode_phases=2, collision_behaviour="continue", seed=1, device="cpu",
            checkpoint_every=1, torch_threads=1)
TIMING = ("steps_per_s", "slot_steps_per_s", "env_s", "rollout_forward_s", "rollout_other_s",
          "update_s")


def test_resume_on_the_real_environment_equals_an_uninterrupted_run(tmp_path):
    spec = ppo_preset("cpu", **SPEC)
    straight = _train(tmp_path / "a", spec, 5)
    _train(tmp_path / "b", spec, 3)
    resumed = _train(tmp_path / "b", spec, 2, resume=True)
    assert resumed.updates == 5 and resumed.global_step == straight.global_step
    for want, got in zip(straight.history[3:], resumed.history, strict=True):
        assert {k: v for k, v in want.items() if k not in TIMING} == \
            {k: v for k, v in got.items() if k not in TIMING}
    for a, b in zip(straight.policy.state_dict().values(), resumed.policy.state_dict().values(),
                    strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_ctrl_c_stops_after_the_update_with_a_checkpoint(tmp_path):
    spec = ppo_preset("cpu", **SPEC)
    interrupt = lambda row: os.kill(os.getpid(), signal.SIGINT)  # noqa: E731
    result = _train(tmp_path / "run", spec, None, on_update=interrupt)
    assert result.interrupted and result.updates == 1
    assert load_checkpoint(tmp_path / "run" / "latest.pt").extra["update"] == 1
    assert _train(tmp_path / "run", spec, 1, resume=True).updates == 2


def test_ctrl_c_on_the_cli_keeps_a_checkpoint_and_mlflow_continues_the_run(tmp_path):
    import mlflow

    store = write_traffic_store(tmp_path / "store", 3, "cc")
    out, db = tmp_path / "run", tmp_path / "mlflow.db"
    args = ["train", "rl", store, "--out", out, "--agents", "8", "--threads", "1",
            "--tracking-uri", db, "--steps", "10000000"]
    proc = subprocess.Popen([sys.executable, "-m", "spiced_cli", *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    while not (out / "history.jsonl").exists() or not (out / "history.jsonl").read_text():
        assert time.time() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 130, stderr
    assert "interrupted at step" in stderr and "--resume" in stderr
    assert "Traceback" not in stderr
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{db}")
    run_id = json.loads((out / "tracking.json").read_text())["run_id"]
    assert client.get_run(run_id).info.status == "KILLED"
    steps = json.loads((out / "summary.json").read_text())["global_step"]
    again = spiced("train", "rl", store, "--out", out, "--resume", "--tracking-uri", db,
                   "--steps", steps + 100, "--json")
    assert again.returncode == 0, again.stderr
    assert json.loads((out / "tracking.json").read_text())["run_id"] == run_id
    assert client.get_run(run_id).info.status == "FINISHED"
    experiment = client.get_experiment_by_name("ppo")
    assert len(client.search_runs([experiment.experiment_id])) == 1


@pytest.fixture(scope="module")
def human_replay_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("semantics")
    store = write_traffic_store(root / "store", 4, "hr")
    proc = spiced("train", "rl", store, "--out", root / "run", "--agents", "3", "--steps", "200",
                  "--co-players", "human-replay", "--episode-steps", "30", "--json")
    assert proc.returncode == 0, proc.stderr
    return store, root / "run", json.loads(proc.stdout)


def test_training_against_human_replay_co_players(human_replay_run):
    _, run, summary = human_replay_run
    assert 200 <= summary["global_step"] < 203 and summary["final"]["rollout_steps"] >= 1
    assert json.loads((run / "spec.json").read_text())["spec"]["co_players"] == "human-replay"


@pytest.mark.parametrize("mode", ["self-play", "human-replay", "idm"])
def test_a_ppo_checkpoint_evaluates_in_every_mode(human_replay_run, mode):
    store, run, _ = human_replay_run
    proc = spiced("eval", run / "latest.pt", store, "--mode", mode, "--split", "train",
                  "--limit", "2", "--episode-steps", "30", "--json")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["mode"] == mode and result["agents"] >= 2
    assert 0.0 <= result["metrics"]["score"]["mean"] <= 1.0
