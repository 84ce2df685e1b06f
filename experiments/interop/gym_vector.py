"""The training environment as a Gymnasium 1.x vector env (optional group `[gym]`).

`SpicedVectorEnv` is a thin layer over `experiments.training.envs.TrainingEnv`: one sub-environment
per agent slot (`num_envs` = slots), each slot's observation a Box(1124,) float32 row and its action
a MultiDiscrete over the action grid's bins. Autoreset is `AutoresetMode.SAME_STEP`, as
Gymnasium documents it: on the step where a slot's episode ends (`terminated` or `truncated`)
its last observation (at the state the agent ended in) is `infos["final_obs"][i]` with
`infos["_final_obs"][i]` set, and the returned row is already the next episode's first
observation.

Gymnasium's contract is that every sub-environment is always in an episode: every step counts
toward one (its `RecordEpisodeStatistics` adds each step's reward and length to every row). The
agents of one world start together but end apart, so a slot freed by a finished agent of a
shared world would have to wait for a whole world to fit. By default (`shared_worlds=False`)
each world therefore has one controlled agent among logged co-players (its other agents replay
the log; the first candidate, the SDC where it is eligible, is controlled): a freed slot takes
the next world at once, in the same step, and every row at every step is a live agent's
(`infos["live"]` is all True; `sim.core.slots` with `world_agents=1`). Self-play among
learners in shared worlds is `shared_worlds=True`, outside that contract: a slot whose agent
ended waits, not live, until a world with few enough agents starts in it (`restart_worlds`,
see `sim.core.slots`); its rows are zeros, its actions ignored and its rewards 0, and a trainer
masks them out of its loss with `infos["live"]` (episode statistics over all rows then count
the waits). One scene's agents as a multi-agent env: `experiments.interop.gym_scene`.

Actions are checked: integers in 0..bins-1 per axis (`stand_still_action` gives the bins of
no motion), anything else refused with one message rather than clipped.

The adapter lives in experiments/ because the training env does; it imports neither torch nor
anything beyond gymnasium, so a trainer of any framework can use it.
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from experiments.training.envs import TrainingEnv
from sim.core.dynamics import ActionGrid, encode_actions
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


def stand_still_action(grid: ActionGrid) -> np.ndarray:
    """The bins nearest zero on every axis: with the default delta_local grid (25, 25, 63),
    no displacement and no turn (with the bicycle model: no acceleration and no steering)."""
    arrays = grid.arrays()
    out = np.zeros((1, grid.dims), np.int64)
    encode_actions(np.zeros((1, grid.dims)), arrays.low, arrays.high, arrays.bins, out)
    return out[0]


def check_count(value, name: str) -> int:
    """A whole number >= 1 (not a bool, not a float), or one SpicedError naming it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise SpicedError(f"{name} must be a whole number >= 1, got {value!r}")
    return int(value)


def check_scenarios(scenarios, name: str = "scenarios") -> list[Scenario]:
    """A non-empty sequence of `Scenario` objects, or one SpicedError saying what was given."""
    if isinstance(scenarios, str | bytes | os.PathLike):
        raise SpicedError(f"{name} must be Scenario objects, got the path {str(scenarios)!r} "
                          "(read a store with sim.data.store.ScenarioStore(path).read_split)")
    if not isinstance(scenarios, Sequence) or not scenarios:
        raise SpicedError(f"{name} must be a non-empty list of Scenario objects, got "
                          f"{scenarios!r:.80}")
    wrong = [type(s).__name__ for s in scenarios if not isinstance(s, Scenario)]
    if wrong:
        raise SpicedError(f"{name} must be Scenario objects, got {wrong[0]}")
    return list(scenarios)


def check_actions(actions, nvec: np.ndarray, shape: tuple[int, ...], who: str = "actions"
                  ) -> np.ndarray:
    """`actions` as int64 of `shape`, each in 0..nvec-1 on its axis, or one SpicedError naming
    the first bad value (never clipped: a wrong index is the caller's bug)."""
    a = np.asarray(actions)
    if a.shape != shape:
        raise SpicedError(f"{who} must have shape {shape}, got {a.shape}")
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
        raise SpicedError(f"{who} must be integer bin indices, got dtype {a.dtype}")
    bad = (a < 0) | (a >= nvec)
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        axis = where[-1]
        raise SpicedError(f"{who}: bin {int(a[where])} at index {where} is out of range "
                          f"0..{int(nvec[axis]) - 1} of axis {axis}")
    return a.astype(np.int64, copy=False)


class SpicedVectorEnv(gym.vector.VectorEnv):
    """`num_envs` agent slots, one agent per world by default (see the module docstring)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, scenarios: Sequence[Scenario], num_envs: int,
                 settings: SimSettings | None = None, phases: int = 1, copy: bool = True,
                 shared_worlds: bool = False):
        scenarios = check_scenarios(scenarios)
        num_envs = check_count(num_envs, "num_envs")
        phases = check_count(phases, "phases")
        if phases > num_envs:
            raise SpicedError(f"phases must be at most num_envs {num_envs}, got {phases}")
        if settings is not None and not isinstance(settings, SimSettings):
            raise SpicedError(f"settings must be a SimSettings, got {type(settings).__name__}")
        self.training = TrainingEnv(scenarios, settings or SimSettings(), num_envs, phases,
                                    fresh_obs=copy, world_agents=None if shared_worlds else 1)
        self.num_envs = num_envs
        self.copy, self.shared_worlds = copy, shared_worlds
        self.single_observation_space = observation_space(self.training.obs_dim)
        self.single_action_space = action_space(self.training.env.grid.bins)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._nvec = self.single_action_space.nvec
        self._live = np.zeros(num_envs, bool)
        self._final_buffer = np.zeros((num_envs, self.training.obs_dim), np.float32)
        self._seed_rng = np.random.default_rng()

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        """Start every slot's world; -> (obs [num_envs, 1124], {"live": [num_envs] bool}).

        `seed` is one int or, as Gymnasium's API allows, one int per sub-environment: the slots
        share worlds and one generator draws them, so a list seeds that generator as a whole."""
        entropy = self._seed_entropy(seed)
        super().reset(seed=None if entropy is None else entropy[0])
        if entropy is not None:
            self._seed_rng = np.random.default_rng(entropy)
        obs = self.training.reset(int(self._seed_rng.integers(2**31)))
        self._live[:] = ~self.training.done
        return self._out(obs), {"live": self._live.copy()}

    def _seed_entropy(self, seed) -> list[int] | None:
        """`seed` as a list of ints >= 0 for a SeedSequence, or one SpicedError."""
        if seed is None:
            return None
        if isinstance(seed, numbers.Integral) and not isinstance(seed, bool):
            seeds = [seed]
        elif (isinstance(seed, Sequence) and not isinstance(seed, str | bytes)
              and len(seed) == self.num_envs):
            seeds = list(seed)
        else:
            raise SpicedError(f"seed must be an int or a list of {self.num_envs} ints (one per "
                              f"sub-environment), got {seed!r:.80}")
        if not all(isinstance(s, numbers.Integral) and not isinstance(s, bool) and s >= 0
                   for s in seeds):
            raise SpicedError(f"seeds must be whole numbers >= 0, got {seed!r:.80}")
        return [int(s) for s in seeds]

    def step(self, actions):
        """One step of every world; -> obs, reward, terminated, truncated, infos (module doc)."""
        actions = check_actions(actions, self._nvec, self.action_space.shape)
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
            infos["final_obs"], infos["_final_obs"] = self._final_obs(out, ended), ended
        return self._out(obs), reward, terminated, truncated, infos

    def _final_obs(self, out: dict, ended: np.ndarray) -> np.ndarray:
        """The ended rows' last observations (the training env's, terminated and truncated
        alike). With `copy` a new array (np.zeros maps its pages lazily: only written rows
        cost); without, one buffer of the adapter's, rewritten at the ended rows only."""
        final = np.zeros(out["final_obs"].shape, np.float32) if self.copy else self._final_buffer
        final[ended] = out["final_obs"][ended]
        return final

    def _out(self, obs: np.ndarray) -> np.ndarray:
        # With copy the training env wrote this step's observations into a new array
        # (fresh_obs): the caller owns it without a second copy.
        out = obs
        # The training env leaves rows of slots without an agent as they were; the adapter's
        # contract is zeros there (the training env reads no row of a slot that is not live).
        out[~self._live] = 0.0
        return out
