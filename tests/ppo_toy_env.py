"""A tiny vector environment with the simulator's autoreset contract, for PPO tests.

Worlds of `per_world` slots. Each step a slot sees a target class one-hot in its ego features;
choosing it on head 0 reaches the goal (+1, done), choosing the next class collides (-1, done),
anything else continues. A world resets when all its slots are done or after `episode_steps`.
A uniform-random policy scores about 0.5; the optimum is 1.0.
"""

from __future__ import annotations

import numpy as np

from experiments.training.policy import ObsSlices

SLICES = ObsSlices(ego_dim=11, num_partners=2, partner_dim=7, num_roads=3, road_dim=7)
BINS = (3, 2, 2)


class ToyEnv:
    def __init__(self, worlds: int = 16, per_world: int = 4, episode_steps: int = 8):
        self.worlds, self.per_world, self.episode_steps = worlds, per_world, episode_steps
        self.num_agents = worlds * per_world
        self.rng = np.random.default_rng(0)
        self.t = np.zeros(worlds, np.int64)
        self.done = np.zeros(self.num_agents, bool)
        self.target = np.zeros(self.num_agents, np.int64)
        self.obs = np.zeros((self.num_agents, SLICES.obs_dim), np.float32)

    def reset(self, seed: int) -> np.ndarray:
        self.rng = np.random.default_rng(seed)
        self.t[:] = 0
        self.done[:] = False
        self.target = self.rng.integers(0, 3, self.num_agents)
        return self._observe()

    def _observe(self) -> np.ndarray:
        self.obs[:] = 0.0
        self.obs[np.arange(self.num_agents), self.target] = 1.0
        self.obs[:, 3] = self.t.repeat(self.per_world) / self.episode_steps
        self.obs[self.done] = 0.0
        return self.obs.copy()

    def step(self, actions: np.ndarray):
        active = ~self.done
        choice = actions[:, 0]
        goal = active & (choice == self.target)
        collision = active & (choice == (self.target + 1) % 3)
        reward = goal.astype(np.float32) - collision.astype(np.float32)
        terminated = goal | collision
        self.done |= terminated
        self.t += 1
        world_done = self.done.reshape(self.worlds, -1).all(1) | (self.t >= self.episode_steps)
        slot_reset = world_done.repeat(self.per_world)
        truncated = slot_reset & ~self.done
        final_obs = self._observe()
        self.t[world_done] = 0
        self.done[slot_reset] = False
        self.target = np.where(slot_reset | active, self.rng.integers(0, 3, self.num_agents),
                               self.target)
        info = {"active": active, "episode_start": slot_reset, "goal_reached": goal,
                "collision": collision, "offroad": np.zeros_like(goal), "final_obs": final_obs}
        return self._observe(), reward, terminated, truncated, info

    def state_dict(self) -> dict:
        return {"meta": {"rng": self.rng.bit_generator.state},
                "arrays": {"t": self.t.copy(), "done": self.done.copy(),
                           "target": self.target.copy()}}

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state["meta"]["rng"]
        for name, value in state["arrays"].items():
            getattr(self, name)[...] = value


class ChainEnv:
    """Every slot earns +1 at every step; its episode ends after `length` steps, either by a
    time limit (`ends="truncate"`: the task itself goes on forever) or for good
    (`ends="terminate"`). Actions do not matter, so the true values are known:
    truncate: V = 1 / (1 - gamma) at every step (the observation is constant);
    terminate: V(t) = (1 - gamma^(length - t)) / (1 - gamma) (the observation is one-hot in t).
    """

    def __init__(self, num_agents: int = 32, length: int = 5, ends: str = "truncate"):
        assert length < SLICES.ego_dim and ends in ("truncate", "terminate")
        self.num_agents, self.length, self.ends = num_agents, length, ends
        self.t = 0
        self.obs = np.zeros((num_agents, SLICES.obs_dim), np.float32)

    def reset(self, seed: int) -> np.ndarray:
        self.t = 0
        return self._observe()

    def _observe(self) -> np.ndarray:
        self.obs[:] = 0.0
        self.obs[:, 0 if self.ends == "truncate" else self.t] = 1.0
        return self.obs.copy()

    def step(self, actions: np.ndarray):
        n = self.num_agents
        self.t += 1
        end = np.full(n, self.t == self.length)
        final_obs = self._observe()
        if self.t == self.length:
            self.t = 0
        terminated = end if self.ends == "terminate" else np.zeros(n, bool)
        truncated = end if self.ends == "truncate" else np.zeros(n, bool)
        info = {"active": np.ones(n, bool), "episode_start": end, "goal_reached": np.zeros(n, bool),
                "collision": np.zeros(n, bool), "offroad": np.zeros(n, bool),
                "final_obs": final_obs}
        return self._observe(), np.ones(n, np.float32), terminated, truncated, info
