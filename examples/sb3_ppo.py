"""Stable-Baselines3 PPO on spiced's single-agent env (optional groups `[gym]` and `[sb3]`).

    python examples/sb3_ppo.py STORE [--total-timesteps N] [--n-envs N] [--seed S] ...

`SdcEnv` is the SDC of a scene among logged co-players, with the project's event default: a
collision or an off-road crossing removes the SDC and ends its episode. SB3's PPO trains on
the train split of STORE with its default settings but for the rollout length; the goal rate
is measured before (a random policy) and after training, on the held-out scenes (the val and
test splits), each as a rate with its 95 % Wilson interval over `--eval-episodes` episodes.

As in examples/cleanrl_ppo.py the action grid is coarser than the paper's (fewer choices to
search on a CPU) and training adds a potential-based shaping term, the decrease of the
distance to the goal (`--shaping-coef` per metre; it leaves the optimal policy unchanged).
The goal rates printed are the environment's own.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numba
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

from experiments.interop.gym_scene import SdcEnv
from sim.core.dynamics import ActionGrid
from sim.core.env import SimSettings
from sim.core.observe import EGO_FIELDS
from sim.data.store import ScenarioStore

GOAL_DX, GOAL_DY = EGO_FIELDS.index("goal_dx"), EGO_FIELDS.index("goal_dy")
GOAL_OBS_PER_M = 0.005  # sim/core/observe.py: goal offsets are scaled by 0.005 per metre
GRID = ActionGrid(low=(-3.5, -0.1, -0.5), high=(3.5, 0.1, 0.5), bins=(15, 3, 9))


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("store", help="scenario store: trains on train, measures on val and test")
    p.add_argument("--total-timesteps", type=int, default=100_000)
    p.add_argument("--n-envs", type=int, default=8, help="SDC envs stepped together")
    p.add_argument("--n-steps", type=int, default=256, help="rollout length per env")
    p.add_argument("--episode-steps", type=int, default=90)
    p.add_argument("--shaping-coef", type=float, default=0.05, help="reward per metre of progress")
    p.add_argument("--eval-episodes", type=int, default=200, help="episodes per measurement")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch and numba threads")
    return p.parse_args()


def goal_distance_m(obs: np.ndarray) -> float:
    return float(np.hypot(obs[GOAL_DX], obs[GOAL_DY]) / GOAL_OBS_PER_M)


class ProgressShaping(gym.Wrapper):
    """Adds `coef` x metres of progress toward the goal while the episode goes on."""

    def __init__(self, env: gym.Env, coef: float):
        super().__init__(env)
        self.coef, self._distance = coef, 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._distance = goal_distance_m(obs)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        distance = goal_distance_m(obs)
        if not terminated:
            reward += self.coef * (self._distance - distance)
        self._distance = distance
        return obs, reward, terminated, truncated, info


def make_env(scenes, args) -> SdcEnv:
    return SdcEnv(scenes, "log", SimSettings(episode_steps=args.episode_steps, grid=GRID))


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a rate."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def goal_rate(env: SdcEnv, act, episodes: int, seed: int) -> dict:
    """Goal rate of `act(obs) -> action` over `episodes` episodes of held-out scenes."""
    goals = 0
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(act(obs))
            done = terminated or truncated
        goals += bool(info["goal_reached"])
    low, high = wilson(goals, episodes)
    return {"goal_rate": goals / episodes, "low": low, "high": high, "episodes": episodes}


def show(name: str, m: dict) -> str:
    return (f"{name}: goal rate {m['goal_rate']:.3f} (95 % interval {m['low']:.3f}-"
            f"{m['high']:.3f}, {m['episodes']} held-out episodes)")


def main() -> None:
    args = parse_args()
    torch.set_num_threads(args.threads)
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    store = ScenarioStore(args.store)
    train = store.read_split("train")
    held_out = store.read_split("val") + store.read_split("test")
    evaluation = make_env(held_out or train, args)
    evaluation.action_space.seed(args.seed)
    before = goal_rate(evaluation, lambda _: evaluation.action_space.sample(),
                       args.eval_episodes, 10_000)
    print(show("random policy", before), flush=True)

    vec = make_vec_env(lambda: ProgressShaping(make_env(train, args), args.shaping_coef),
                       n_envs=args.n_envs, seed=args.seed)
    model = PPO("MlpPolicy", vec, n_steps=args.n_steps, seed=args.seed, device="cpu", verbose=0)
    start = time.time()
    model.learn(total_timesteps=args.total_timesteps)
    seconds = time.time() - start
    after = goal_rate(evaluation, lambda obs: model.predict(obs, deterministic=True)[0],
                      args.eval_episodes, 10_000)
    print(show("trained policy", after), flush=True)
    summary = {"random_goal_rate": before["goal_rate"], "random_interval": [before["low"],
                                                                            before["high"]],
               "trained_goal_rate": after["goal_rate"], "trained_interval": [after["low"],
                                                                            after["high"]],
               "held_out_scenes": len(held_out), "total_timesteps": args.total_timesteps,
               "seconds": seconds}
    print("summary " + json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
