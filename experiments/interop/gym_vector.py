"""The training environment as a Gymnasium 1.x vector env (optional group `[gym]`).

`SpicedVectorEnv` is a thin layer over `experiments.training.envs.TrainingEnv`: one sub-environment
per agent slot (`num_envs` = slots), each slot's observation a Box(1124,) float32 row and its action
a MultiDiscrete over the action grid's bins. Autoreset is `AutoresetMode.SAME_STEP`, as
Gymnasium documents it: on the step where a slot's episode ends (`terminated` or `truncated`)
its last observation is `infos["final_obs"][i]` with `infos["_final_obs"][i]` set, and the
returned row is already the next episode's first observation once its world has restarted.

Slots are agents of shared worlds. An agent that ends early (goal, or removed after a
collision / off-road crossing) cannot restart alone: its slot waits, not live, until the
training env hands it to the next world that starts (with `restart_worlds`, the default, a
waiting world takes freed slots at once; see `sim.core.slots`). `infos["live"][i]` says whether
row i of the returned observations belongs to an
agent that will act on it; rows that are not live are zeros, their actions are ignored and their
rewards are 0. A trainer masks them out of its loss (examples/cleanrl_ppo.py does). A terminated
slot's `final_obs` row is zeros (its agent has left the scene; nothing bootstraps from it).

The adapter lives in experiments/ because the training env does; it imports neither torch nor
anything beyond gymnasium, so a trainer of any framework can use it.
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from experiments.training.envs import TrainingEnv
from sim.core.env import SimSettings
from sim.core.events import EVENT_NAMES
from sim.data.scenario import Scenario
from sim.errors import SpicedError


def observation_space(obs_dim: int) -> gym.spaces.Box:
    """One agent's observation: any finite float32 (the goal offsets grow with the distance, so
    no tighter bound holds for every scene; finite bounds, as Gymnasium's checker asks)."""
    limit = np.finfo(np.float32).max
    return gym.spaces.Box(-limit, limit, (obs_dim,), np.float32)


def action_space(bins: Sequence[int]) -> gym.spaces.MultiDiscrete:
    """One agent's action: a bin index per axis of the action grid."""
    return gym.spaces.MultiDiscrete(np.asarray(bins, np.int64))


class SpicedVectorEnv(gym.vector.VectorEnv):
    """`num_envs` agent slots of self-play (or the co-players of `settings.mode`)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, scenarios: Sequence[Scenario], num_envs: int,
                 settings: SimSettings | None = None, phases: int = 1, copy: bool = True):
        self.training = TrainingEnv(scenarios, settings or SimSettings(), num_envs, phases,
                                    fresh_obs=copy)
        self.num_envs = num_envs
        self.copy = copy
        self.single_observation_space = observation_space(self.training.obs_dim)
        self.single_action_space = action_space(self.training.env.grid.bins)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._live = np.zeros(num_envs, bool)
        self._final_buffer = np.zeros((num_envs, self.training.obs_dim), np.float32)
        self._seed_rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start every slot's world; -> (obs [num_envs, 1124], {"live": all True})."""
        if seed is not None and not isinstance(seed, int | np.integer):
            raise SpicedError("SpicedVectorEnv.reset takes one int seed (the slots share "
                              f"worlds, and one generator draws them), got {seed!r}")
        super().reset(seed=None if seed is None else int(seed))
        if seed is not None:
            self._seed_rng = np.random.default_rng(int(seed))
        obs = self.training.reset(int(self._seed_rng.integers(2**31)))
        self._live[:] = True
        return self._out(obs), {"live": self._live.copy()}

    def step(self, actions):
        """One step of every world; -> obs, reward, terminated, truncated, infos (module doc)."""
        actions = np.asarray(actions)
        if actions.shape != self.action_space.shape:
            raise SpicedError(f"actions must have shape {self.action_space.shape}, "
                              f"got {actions.shape}")
        obs, reward, terminated, truncated, out = self.training.step(actions)
        ended = terminated | truncated
        restarted = out["episode_start"]
        # Live next step: the training env's own answer (a slot still driving, or one that a
        # restarted or newly streamed-in world has just filled).
        self._live[:] = out["next_active"]
        # The training env builds these arrays anew every step (only its observation buffers
        # are reused): they are handed out without a copy.
        infos = {"live": self._live.copy(), "episode_start": restarted}
        infos |= {name: out[name] for name in EVENT_NAMES if name in out}
        if ended.any():
            infos["final_obs"], infos["_final_obs"] = self._final_obs(out, ended, truncated), ended
        return self._out(obs), reward, terminated, truncated, infos

    def _final_obs(self, out: dict, ended: np.ndarray, truncated: np.ndarray) -> np.ndarray:
        """Truncated rows: the training env's kept last observation; terminated rows: zeros.
        With `copy` a new array (np.zeros maps its pages lazily: only written rows cost);
        without, one buffer of the adapter's, rewritten at the ended rows only."""
        if self.copy:
            final = np.zeros(out["final_obs"].shape, np.float32)
        else:
            final = self._final_buffer
            final[ended] = 0.0
        final[truncated] = out["final_obs"][truncated]
        return final

    def _out(self, obs: np.ndarray) -> np.ndarray:
        # With copy the training env wrote this step's observations into a new array
        # (fresh_obs): the caller owns it without a second copy.
        out = obs
        # The training env leaves rows of slots without an agent as they were; the adapter's
        # contract is zeros there (the training env reads no row of a slot that is not live).
        out[~self._live] = 0.0
        return out
