"""Stable-Baselines3 PPO on spiced's single-agent env (optional groups `[gym]` and `[sb3]`).

    python examples/sb3_ppo.py STORE [--total-timesteps N] [--n-envs N] [--seed S] ...

`SdcEnv` is the SDC of a scene among logged co-players, with the project's event default: a
collision or an off-road crossing removes the SDC and ends its episode. SB3's PPO trains on
the train split of STORE; the goal rate is measured before (a random policy) and after
training, on the train scenes and on the held-out scenes (the val and test splits, 4-7 scenes
in a 40-scene store), each as a rate with its 95 % Wilson interval over `--eval-episodes`
episodes of the stochastic policy (the trained policy samples its actions as in training:
every episode is then an independent draw, where a deterministic policy would repeat one
outcome per scene and a few held-out scenes would decide the rate).

Settings, as in examples/cleanrl_ppo.py (whose docstring says what each gained there): the
action grid `GRID` (0.05 rad heading bins), a potential-based shaping term during training,
the decrease of the distance to the goal (`--shaping-coef` per metre; it leaves the optimal
policy unchanged), and observations and rewards scaled by SB3's `VecNormalize`. SB3's PPO
defaults otherwise, but for the rollout length (`--n-steps` 256 per env, 8 envs) and the
minibatch (`--batch-size` 256 instead of 64: four times fewer gradient steps, so 200k steps
fit in a few minutes on one loaded core). SB3 bootstraps truncated episodes itself
(`TimeLimit.truncated`). The goal rates printed are the environment's own.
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
from stable_baselines3.common.vec_env import VecNormalize

from experiments.interop.gym_scene import SdcEnv
from sim.core.dynamics import ActionGrid
from sim.core.env import SimSettings
from sim.core.observe import EGO_FIELDS
from sim.data.store import ScenarioStore

GOAL_DX, GOAL_DY = EGO_FIELDS.index("goal_dx"), EGO_FIELDS.index("goal_dy")
GOAL_OBS_PER_M = 0.005  # sim/core/observe.py: goal offsets are scaled by 0.005 per metre
# examples/cleanrl_ppo.py's grid (its GRID says why): -0.5..2.5 m forward per step in 0.25 m
# bins, heading changes up to 0.2 rad per step in 0.05 rad bins.
GRID = ActionGrid(low=(-0.5, -0.1, -0.2), high=(2.5, 0.1, 0.2), bins=(13, 3, 9))


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("store", help="scenario store: trains on train, measures on val and test")
    p.add_argument("--total-timesteps", type=int, default=200_000)
    p.add_argument("--n-envs", type=int, default=8, help="SDC envs stepped together")
    p.add_argument("--n-steps", type=int, default=256, help="rollout length per env")
    p.add_argument("--episode-steps", type=int, default=90)
    p.add_argument("--shaping-coef", type=float, default=0.05, help="reward per metre of progress")
    p.add_argument("--eval-episodes", type=int, default=200, help="episodes per measurement")
    p.add_argument("--batch-size", type=int, default=256, help="minibatch size (SB3's is 64)")
    p.add_argument("--n-epochs", type=int, default=10)
    p.add_argument("--learning-rate", type=float, default=3e-4)
    p.add_argument("--ent-coef", type=float, default=0.0)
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
    """Goal rate of `act(obs) -> action` over `episodes` episodes of `env`'s scenes."""
    goals = 0
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(act(obs))
            done = terminated or truncated
        goals += bool(info["goal_reached"])
    low, high = wilson(goals, episodes)
    return {"goal_rate": goals / episodes, "interval": [low, high], "episodes": episodes}


def show(name: str, m: dict) -> str:
    low, high = m["interval"]
    return (f"{name}: goal rate {m['goal_rate']:.3f} (95 % interval {low:.3f}-{high:.3f}, "
            f"{m['episodes']} episodes)")


def measure(envs: dict[str, SdcEnv], act, episodes: int) -> dict[str, dict]:
    """The goal rate on each scene set, the same episode seeds for every policy."""
    return {name: goal_rate(env, act, episodes, 10_000 * (k + 1))
            for k, (name, env) in enumerate(envs.items())}


def main() -> None:
    args = parse_args()
    torch.set_num_threads(args.threads)
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    store = ScenarioStore(args.store)
    train = store.read_split("train")
    held_out = store.read_split("val") + store.read_split("test")
    envs = {"train": make_env(train, args), "held_out": make_env(held_out or train, args)}
    space = envs["train"].action_space
    space.seed(args.seed)
    results = {"random": measure(envs, lambda _: space.sample(), args.eval_episodes)}

    vec = make_vec_env(lambda: ProgressShaping(make_env(train, args), args.shaping_coef),
                       n_envs=args.n_envs, seed=args.seed)
    # Observations and rewards scaled by running statistics, SB3's own wrapper.
    vec = VecNormalize(vec, norm_obs=True, norm_reward=True, gamma=0.99)
    model = PPO("MlpPolicy", vec, n_steps=args.n_steps, batch_size=args.batch_size,
                n_epochs=args.n_epochs, learning_rate=args.learning_rate, ent_coef=args.ent_coef,
                seed=args.seed, device="cpu", verbose=0)
    start = time.time()
    model.learn(total_timesteps=args.total_timesteps)
    seconds = time.time() - start
    # The stochastic policy, as trained: episodes are then independent draws, so the Wilson
    # interval holds (a deterministic policy repeats one outcome per scene).
    results["trained"] = measure(envs, lambda obs: model.predict(vec.normalize_obs(obs))[0],
                                 args.eval_episodes)
    for policy, sets in results.items():
        for name, m in sets.items():
            print(show(f"{policy} policy, {name.replace('_', '-')} scenes", m), flush=True)
    summary = {f"{policy}_{name}": m for policy, sets in results.items()
               for name, m in sets.items()}
    summary |= {"train_scenes": len(train), "held_out_scenes": len(held_out),
                "total_timesteps": args.total_timesteps, "seconds": seconds}
    print("summary " + json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
