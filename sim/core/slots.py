"""A training simulator whose policy slots never wait for a whole batch: worlds stream through.

`VecEnv` runs one synchronous episode: every world starts at step 0 and the batch ends together,
so under the `remove` behaviours the slots of agents that left idle until the last world ends.
`SlotEnv` keeps `slots` policy slots busy instead. It batches a pool of worlds holding about
`pool_factor` times as many controlled agents as slots (each scenario capped at `slots`
agents, or `world_agents` where given: `world_agents=1` makes every world a single controlled agent
among logged co-players, so a freed slot is refilled in the same step and no slot ever waits),
and runs each world's episodes on the world's own clock:
  - a world is *running* (its agents in the scene, its logged agents replaying its log from its
    own start step) or *parked* (every agent of it out of the scene and done);
  - parked worlds wait in one first-in first-out queue; whenever the free slots can hold the
    controlled agents of the world at the queue's head, it starts an episode at its start step
    (same scenario, fresh event history) and its agents take the lowest free slots. The head
    is never skipped for a smaller world, so the order does not favour small scenes;
  - a slot is freed at the step its agent is done (goal, or an event under stop / remove:
    reported `terminated` at that step), so a world's survivors keep driving while the
    slots of its finished agents go to the next world;
  - a world with no live agent left parks at once and rejoins the queue's back; so does a world
    whose own clock reaches `episode_steps`, reporting its live agents `truncated` (their last
    observations, to bootstrap from, are in `info["final_obs"]`; their slots may already hold
    the next world's agents);
  - the whole pool is redrawn (new scenarios, from the seed of `reset`) every `period_steps`
    env steps (`info["episode_done"]`: the caller resets; agents still driving are truncated).

Arrays over slots: `step(actions [S, H])` -> obs [S, D], reward [S], terminated [S],
truncated [S], info with per-slot `collision`, `offroad`, `goal_reached`, `at_fault_collision`,
`started` (a new episode's agent took the slot at this step: its row is that episode's first
observation), `first_of_world` (that episode is its world's first since the reset), `live`
(the slot acts at the next step) and `final_obs` [S, D] (rows of the slots whose agent ended at
this step, terminated or truncated: its observation at its last state); free
slots have zero rows and ignore their actions. Penalties
are paid once per event as in `VecEnv` (a world's event history restarts with its episode).
"""

from __future__ import annotations

import dataclasses
import time
from collections import deque
from collections.abc import Sequence

import numpy as np

from sim.core.arrays import agent_state, last_displacement
from sim.core.control import log_step, replay_log
from sim.core.env import SimSettings, VecEnv
from sim.core.events import EVENT_NAMES, world_events
from sim.core.observe import _NO_CELL, Observer
from sim.data.scenario import Scenario
from sim.errors import SpicedError


class SlotEnv(VecEnv):
    """Worlds streaming through `slots` policy slots (see the module docstring)."""

    _world_clocks = True

    def __init__(self, scenarios: Sequence[Scenario], settings: SimSettings, slots: int,
                 pool_factor: float = 4.0, period_episodes: int = 2,
                 world_agents: int | None = None):
        if settings.mode not in ("self-play", "human-replay") or settings.record:
            raise SpicedError("SlotEnv runs self-play or human-replay without recording, got "
                              f"mode {settings.mode!r}, record {settings.record}")
        if slots < 1 or pool_factor < 1 or period_episodes < 1 or (world_agents or 1) < 1:
            raise SpicedError(f"SlotEnv needs slots >= 1, pool_factor >= 1, period_episodes "
                              f">= 1 and world_agents >= 1, got {slots}, {pool_factor}, "
                              f"{period_episodes}, {world_agents}")
        pool = max(slots, round(pool_factor * slots))
        super().__init__(scenarios, dataclasses.replace(settings, target_agents=pool,
                                                        resample=True))
        # A world must fit the slots on its own (its agents beyond the cap replay their log).
        cap = min(slots, world_agents or slots)
        self._counts = [min(c, cap) for c in self._counts]
        self.slots, self.period_episodes = slots, period_episodes
        self.agent_of = np.full(slots, -1, np.int64)  # policy row of each slot's agent
        self.live_slots = np.zeros(slots, np.bool_)
        self._started = np.zeros(slots, np.bool_)
        self._first = np.zeros(slots, np.bool_)

    # ------------------------------------------------------------------ episodes of worlds

    def _build(self, rng: np.random.Generator) -> None:
        super()._build(rng)
        # Observations are computed straight into slot order: the observer's rows are slots,
        # pointed at their agents at every step.
        self.observer = Observer(np.zeros(self.slots, np.int64))
        self.agent_of[:] = -1

    def _observe(self) -> np.ndarray:
        mapped = self.agent_of >= 0
        agents = self.policy_agents[np.maximum(self.agent_of, 0)]
        self.observer.agents[:] = agents
        observed = mapped & self.world.present[agents] & ~self.done[agents]
        return self.observer(self.world, observed, self.events.collision, self.kl_coef,
                             self.w_collision, self.w_offroad, self.w_goal)

    def reset(self, seed: int = 0) -> np.ndarray:
        """Draw a new pool, park every world, start worlds from the queue; -> obs [S, D]."""
        super().reset(seed)
        w = self.world
        self.period_steps = self.period_episodes * self.episode_steps
        self.running = np.zeros(w.num_worlds, np.bool_)
        self.world_start = np.zeros(w.num_worlds, np.int64)
        self.episodes_of_world = np.zeros(w.num_worlds, np.int64)
        self._final_obs = np.zeros((self.slots, self.obs_dim), np.float32)
        self._policy_world = w.world_of[self.policy_agents]
        self._slot_of_agent = np.full(len(self.policy_agents), -1, np.int64)
        self._log_world = w.world_of[self.log_agents]
        self._log_cols = np.arange(len(self.log_agents))
        self._park(np.arange(w.num_worlds))
        order = np.random.default_rng([seed, 1]).permutation(w.num_worlds)
        self.queue = deque(int(k) for k in order)
        self.agent_of[:] = -1
        self._admit()
        return self._slot_obs()

    def _agents_of(self, worlds: np.ndarray) -> np.ndarray:
        start = self.world.agent_start
        return np.concatenate([np.arange(start[k], start[k + 1]) for k in worlds]
                              + [np.zeros(0, np.int64)])

    def _park(self, worlds: np.ndarray) -> None:
        if not len(worlds):
            return
        agents = self._agents_of(worlds)
        self.world.present[agents] = False
        self.done[agents] = True
        self.running[worlds] = False

    def _admit(self) -> None:
        """Start worlds from the queue's head while their agents fit the free slots."""
        free = np.flatnonzero(self.agent_of < 0)
        self._started[:] = False
        started = []
        while self.queue:
            k = self.queue[0]
            rows = np.flatnonzero(self._policy_world == k)
            if len(rows) > len(free):
                break
            self.queue.popleft()
            taken, free = free[: len(rows)], free[len(rows):]
            self.agent_of[taken] = rows
            self._slot_of_agent[rows] = taken
            self._started[taken] = True
            # The observer caches each row's road window by grid cell, not by world.
            self.observer._window_key[taken] = _NO_CELL
            self._first[taken] = self.episodes_of_world[k] == 0
            started.append(k)
        if not started:
            return
        worlds = np.asarray(started, np.int64)
        agents = self._agents_of(worlds)
        w = self.world
        w.set_from_log(self.start_step, agents=agents, dt_s=self.settings.dynamics.dt_s)
        self.done[agents] = False
        self.done_step[agents] = -1
        self.was_collision[agents] = self.was_offroad[agents] = False
        self.running[worlds] = True
        self.world_start[worlds] = self.t
        self.episodes_of_world[worlds] += 1
        tracked = self.tracked[np.isin(w.world_of[self.tracked], worlds)]
        world_events(w, tracked, self.events, self.settings.events, self.radius,
                     self.offroad_check)

    def _release(self, slots: np.ndarray) -> None:
        self._slot_of_agent[self.agent_of[slots]] = -1
        self.agent_of[slots] = -1

    def _replay_world_clocks(self) -> None:
        # Each logged agent follows the clock of its world's episode; parked worlds' stay out.
        w, r = self.world, self._log_rows
        t_log = self.start_step + self.t + 1 - self.world_start[self._log_world]
        row = np.minimum(t_log, w.num_steps - 1)
        cols = self._log_cols
        valid = r["valid"][row, cols] & (t_log < w.num_steps) & self.running[self._log_world]
        replay_log(self.log_agents, self.settings.dynamics.dt_s, log_step(r, (row, cols), valid),
                   agent_state(w), last_displacement(w))

    # ------------------------------------------------------------------ step

    def step(self, actions: np.ndarray | None = None):
        """Advance every running world one step; -> obs, reward, terminated, truncated, info
        over slots (see the module docstring)."""
        if self.world is None:
            raise SpicedError("call reset() before step()")
        if self.t >= self.period_steps:
            raise SpicedError("the period is over; call reset()")
        t0 = time.perf_counter()
        self._set_policy_actions(self._agent_actions(actions))
        self._move()
        self.t += 1
        t1 = time.perf_counter()
        p = self.policy_agents
        was_done = self.done[p]
        self._events_now()
        self._rewards()
        outcome = self._slot_outcome(was_done)
        self._admit()
        t3 = time.perf_counter()
        obs = self._slot_obs()
        t4 = time.perf_counter()
        self.times.dynamics_s += t1 - t0
        self.times.events_s += t3 - t1
        self.times.observations_s += t4 - t3
        outcome[3].update(self.slot_info())
        return obs, *outcome

    def _world_of_slot(self) -> np.ndarray:
        """[S]: the world of each slot's agent (0 for free slots: mask with agent_of >= 0)."""
        return self._policy_world[np.maximum(self.agent_of, 0)]

    def _agent_actions(self, actions) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (self.slots, self.grid.dims):
            raise SpicedError(f"actions must have shape ({self.slots}, {self.grid.dims}), got "
                              f"{a.shape}")
        full = np.zeros((len(self.policy_agents), self.grid.dims), a.dtype)
        mapped = self.agent_of >= 0
        full[self.agent_of[mapped]] = a[mapped]
        return full

    def _slot_outcome(self, was_done: np.ndarray):
        """Per-slot reward and flags of this step; frees the slots of finished agents and parks
        worlds with nobody live (at once) or out of time (at the next step)."""
        p, w, ev = self.policy_agents, self.world, self.events
        mapped = np.flatnonzero(self.agent_of >= 0)
        rows = self.agent_of[mapped]
        agents = p[rows]
        n = self.slots
        reward, terminated, truncated = np.zeros(n), np.zeros(n, bool), np.zeros(n, bool)
        info = {"t": self.t, "episode_done": self.t >= self.period_steps}
        for name in EVENT_NAMES:
            info[name] = np.zeros(n, bool)
            info[name][mapped] = getattr(ev, name)[agents]
        reward[mapped] = self._reward[rows]
        done_now = self.done[agents]
        terminated[mapped] = done_now & ~was_done[rows]
        clock = self.t - self.world_start
        out_of_time = np.flatnonzero(self.running & (clock >= self.episode_steps))
        truncated[mapped] = np.isin(self._policy_world[rows], out_of_time) & ~done_now
        info["final_obs"] = self._last_observations(np.flatnonzero(terminated | truncated))
        self._release(mapped[done_now])
        self._release(np.flatnonzero(truncated))
        live = np.bincount(self._policy_world, weights=(~self.done[p]).astype(np.float64),
                           minlength=w.num_worlds)
        ended = np.union1d(np.flatnonzero(self.running & (live == 0)), out_of_time)
        self._park(ended)
        self.queue.extend(int(k) for k in ended)
        return reward, terminated, truncated, info

    def _last_observations(self, slots: np.ndarray) -> np.ndarray:
        """Rows `slots` of `_final_obs`: their agents' observations now, before their world
        parks (a separate observer, so the slots' own road-window caches stay as they are).
        A terminated agent is observed too, at the state it ended in (done, or out of the scene
        when removed), as Gymnasium's final observation is the ended episode's last."""
        if len(slots):
            agents = self.policy_agents[self.agent_of[slots]]
            observed = np.ones(len(slots), np.bool_)
            rows = Observer(agents)(self.world, observed, self.events.collision, self.kl_coef,
                                    self.w_collision, self.w_offroad, self.w_goal)
            self._final_obs[slots] = rows
        return self._final_obs

    def _slot_obs(self) -> np.ndarray:
        obs = self._observe()
        self.live_slots[:] = self.agent_of >= 0
        return obs

    def slot_info(self) -> dict[str, np.ndarray]:
        """Per-slot flags of the last step or reset: `started`, `first_of_world`, `live`."""
        return {"started": self._started, "first_of_world": self._first, "live": self.live_slots}

    @property
    def num_policy_agents(self) -> int:
        return self.slots

    # ------------------------------------------------------------------ checkpoints

    _SLOT_STATE = ("running", "world_start", "episodes_of_world", "agent_of",
                   "_slot_of_agent", "live_slots", "_first")

    def episode_state(self) -> dict[str, np.ndarray]:
        """`VecEnv.episode_state` plus the worlds' clocks, the slot map and the queue."""
        state = super().episode_state()
        for name in self._SLOT_STATE:
            state[f"slots.{name}"] = getattr(self, name).copy()
        queue = np.full(self.world.num_worlds, -1, np.int64)
        queue[: len(self.queue)] = list(self.queue)
        state["slots.queue"] = queue
        return state

    def load_episode_state(self, state: dict[str, np.ndarray]) -> None:
        # VecEnv's check compares every key (ours included) with `episode_state()`.
        super().load_episode_state(state)
        for name in self._SLOT_STATE:
            getattr(self, name)[...] = state[f"slots.{name}"]
        queue = np.asarray(state["slots.queue"])
        self.queue = deque(int(k) for k in queue[queue >= 0])
