"""One scene as a PettingZoo ParallelEnv, and the SDC as a single-agent Gymnasium Env.

Both are thin layers over `sim.core.env.VecEnv` (optional group `[gym]`):
  - `SceneParallelEnv`: every controlled agent of one scenario (self-play by default) is a
    PettingZoo agent named `agent_<id>` by its scenario agent id; each has its own
    Box(1124,) float32 observation space and MultiDiscrete action space. An agent leaves
    `agents` on the step it reaches its goal or is stopped / removed by an event (terminated),
    or when the episode's time runs out (truncated). The scene is the same at every reset.
  - `SdcEnv`: the self-driving car of a scene drawn from a pool at each reset, among logged
    co-players (`co_players="log"`, human-replay) or IDM co-players (`"idm"`). Scenes without a
    valid SDC at the start step are never drawn. After a collision or an off-road crossing the
    SDC is removed and its episode ends (`terminated`), the project's default (the training
    spec's `collision_behaviour` / `offroad_behaviour`); `collision` and `offroad` give the
    other behaviours: `stop` (terminated, frozen in place) or `continue` (penalised once per
    event, the episode goes on).
Actions are checked as in the vector env: integer bins in range on every axis, or one error
(never clipped). A PettingZoo step needs an action for every agent in `agents`: an agent left
out is an error naming it (an agent that should not move takes `stand_still_action`).
They sit beside the vector env in experiments/ so that every Gymnasium adapter is in one layer
and sim/ keeps no optional dependency.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Literal, get_args

import gymnasium as gym
import numpy as np
from pettingzoo import ParallelEnv

from experiments.interop.gym_vector import (
    action_space,
    check_actions,
    check_scenarios,
    observation_space,
)
from sim.core.env import SimSettings, VecEnv
from sim.core.events import EVENT_NAMES, EventBehaviour
from sim.data.scenario import Scenario
from sim.errors import SpicedError

CoPlayers = Literal["log", "idm"]
MODE_OF_CO_PLAYERS = {"log": "human-replay", "idm": "idm"}
BEHAVIOURS = get_args(EventBehaviour)


def _agent_info(info: dict, row: int) -> dict:
    return {name: bool(info[name][row]) for name in EVENT_NAMES}


class SceneParallelEnv(ParallelEnv):
    """Every controlled agent of one scene, stepped in parallel (see the module docstring)."""

    metadata = {"name": "spiced_scene_v0", "render_modes": []}
    render_mode = None

    def __init__(self, scenario: Scenario, settings: SimSettings | None = None):
        if not isinstance(scenario, Scenario):
            raise SpicedError(f"SceneParallelEnv takes one Scenario, got {scenario!r:.80} "
                              "(one of sim.data.store.ScenarioStore(path).read_split(split))")
        settings = dataclasses.replace(settings or SimSettings(), target_agents=None,
                                       resample=False)
        self.sim = VecEnv([scenario], settings)
        self.sim.reset(0)
        if self.sim.num_policy_agents == 0:
            raise SpicedError(f"scenario {scenario.scenario_id!r} has no agent to control "
                              f"in mode {settings.mode}")
        local = self.sim.world.local_index[self.sim.policy_agents]
        self.possible_agents = [f"agent_{int(i)}" for i in scenario.agent_id[local]]
        self._row = {name: k for k, name in enumerate(self.possible_agents)}
        obs_dim, bins = self.sim.obs_dim, self.sim.grid.bins
        self._observation_spaces = {a: observation_space(obs_dim) for a in self.possible_agents}
        self._action_spaces = {a: action_space(bins) for a in self.possible_agents}
        self._nvec = np.asarray(bins, np.int64)
        self._actions = np.zeros((len(self.possible_agents), self.sim.grid.dims), np.int64)
        self.agents: list[str] = []

    def observation_space(self, agent: str) -> gym.spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> gym.spaces.MultiDiscrete:
        return self._action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Back to the scene's start step (the scene never changes; `seed` seeds the spaces)."""
        if seed is not None:
            for k, agent in enumerate(self.possible_agents):
                self._action_spaces[agent].seed(seed + k)
        obs = self.sim.reset(0)
        self.agents = list(self.possible_agents)
        return ({a: obs[self._row[a]].copy() for a in self.agents},
                {a: {} for a in self.agents})

    def step(self, actions: dict):
        if not isinstance(actions, dict):
            raise SpicedError(f"actions must be a dict agent -> action, got "
                              f"{type(actions).__name__}")
        unknown = sorted(set(actions) - set(self.agents))
        if unknown:
            raise SpicedError(f"actions for agents that are not in the scene: {unknown[:3]}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise SpicedError(f"no action for live agent {missing[0]}"
                              + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else "")
                              + ": every agent in env.agents acts at every step (stand still "
                              "with experiments.interop.gym_vector.stand_still_action)")
        # Rows of agents that have left are ignored by the simulator.
        self._actions[:] = 0
        for agent, action in actions.items():
            self._actions[self._row[agent]] = check_actions(action, self._nvec,
                                                            self._nvec.shape, f"action of {agent}")
        obs, reward, term, trunc, info = self.sim.step(self._actions)
        rows = {a: self._row[a] for a in self.agents}
        out = ({a: obs[k].copy() for a, k in rows.items()},
               {a: float(reward[k]) for a, k in rows.items()},
               {a: bool(term[k]) for a, k in rows.items()},
               {a: bool(trunc[k]) for a, k in rows.items()},
               {a: _agent_info(info, k) for a, k in rows.items()})
        self.agents = [a for a, k in rows.items() if not (term[k] or trunc[k])]
        return out


class SdcEnv(gym.Env):
    """The SDC of a scene from `scenarios`, among logged or IDM co-players."""

    metadata = {"render_modes": []}

    def __init__(self, scenarios: Sequence[Scenario], co_players: CoPlayers = "log",
                 settings: SimSettings | None = None, collision: EventBehaviour = "remove",
                 offroad: EventBehaviour = "remove"):
        scenarios = check_scenarios(scenarios)
        if co_players not in MODE_OF_CO_PLAYERS:
            raise SpicedError(f"co_players must be log or idm, got {co_players!r}")
        for name, value in (("collision", collision), ("offroad", offroad)):
            if value not in BEHAVIOURS:
                raise SpicedError(f"{name} must be one of {', '.join(BEHAVIOURS)}, got {value!r}")
        settings = settings or SimSettings()
        events = dataclasses.replace(settings.events, collision_behaviour=collision,
                                     offroad_behaviour=offroad)
        settings = dataclasses.replace(settings, mode=MODE_OF_CO_PLAYERS[co_players],
                                       target_agents=1, resample=True, events=events)
        self.sim = VecEnv(scenarios, settings)
        self.observation_space = observation_space(self.sim.obs_dim)
        self.action_space = action_space(self.sim.grid.bins)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs = self.sim.reset(int(self.np_random.integers(2**31)))
        return obs[0].copy(), {"scenario_id": self.sim.world.scenario_ids[0]}

    def step(self, action):
        nvec = self.action_space.nvec
        action = check_actions(action, nvec, nvec.shape).reshape(1, -1)
        obs, reward, term, trunc, info = self.sim.step(action)
        return obs[0].copy(), float(reward[0]), bool(term[0]), bool(trunc[0]), _agent_info(info, 0)
