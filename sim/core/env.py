"""The vectorised environment: one step loop for every control mode.

Each agent has one role for the episode, fixed at reset:
  policy  driven by the caller's actions (self-play: every controlled agent; human-replay and
          idm: the SDC of each world)
  expert  driven by closed-loop inverse dynamics toward its log (mode `expert`); it leaves the
          scene when its log ends
  log     put on its logged state each step (present only where the log is valid)
  idm     follows its own logged path with IDM longitudinal control (mode `idm`; an agent whose
          log starts later enters at its first logged state)
Modes differ only in these roles. `reset(seed)` chooses scenarios (deterministically from the
seed), builds the batched world and returns the policy agents' observations; `step(actions)`
returns (obs [K, 1124] float32, reward [K], terminated [K], truncated [K], info) for the K
policy agents, all buffers reused between steps. Rows of done policy agents are zeros and their
actions are ignored.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from sim.core.arrays import agent_state, last_displacement, world_index
from sim.core.control import (
    IdmPaths,
    IdmSettings,
    expert_delta_local,
    log_rows,
    log_step,
    log_tracks,
    logged_paths,
    replay_log,
    step_idm,
)
from sim.core.dynamics import (
    ActionGrid,
    DynamicsSettings,
    decode_actions,
    default_grid,
    step_bicycle,
    step_delta_local,
)
from sim.core.events import (
    EVENT_NAMES,
    Events,
    EventSettings,
    PreviousEvents,
    RewardWeights,
    apply_rewards,
    box_radius,
    done_rules,
)
from sim.core.events import world_events as compute_world_events
from sim.core.metrics import Rollout
from sim.core.observe import OBS_DIM, Observer
from sim.core.world import (
    World,
    WorldSettings,
    build_world,
    choose_scenarios,
    controlled_candidates,
)
from sim.data.scenario import Scenario
from sim.errors import SpicedError

Mode = Literal["self-play", "human-replay", "idm", "log-replay", "expert"]
ActionKind = Literal["discrete", "continuous"]
ExpertAgents = Literal["sdc", "vehicles", "all"]
_CHOICES = {"mode": Mode, "expert_actions": ActionKind, "expert_agents": ExpertAgents,
            "action_space": ActionKind}
ROLE_POLICY, ROLE_EXPERT, ROLE_LOG, ROLE_IDM = 1, 2, 3, 4
_CONTROL_OF_MODE = {"self-play": "all", "human-replay": "sdc", "idm": "sdc", "log-replay": "none"}


@dataclass(frozen=True)
class SimSettings:
    """Everything that defines an environment; `world.control` is set by the mode."""

    mode: Mode = field(default="self-play", metadata={"description": "who drives whom"})
    expert_actions: ActionKind = field(
        default="discrete", metadata={"description": "expert mode: snap to the grid or not"})
    expert_agents: ExpertAgents = field(
        default="sdc", metadata={"description": "expert mode: which agents the expert drives"})
    action_space: ActionKind = field(
        default="discrete", metadata={"description": "policy actions: bin indices [K, D] or "
                                      "values [K, D]"})
    target_agents: int | None = field(
        default=None, metadata={"description": "choose scenarios until this many controlled "
                                "agents (None: every scenario of the pool once)"})
    resample: bool = field(default=True,
                           metadata={"description": "choose new scenarios at every reset"})
    episode_steps: int | None = field(
        default=None, metadata={"description": "steps per episode (None: to the end of the "
                                "longest log, 90 for WOMD from step 0)"})
    kl_coef: float = field(default=0.0,
                           metadata={"description": "KL coefficient shown in observations"})
    record: bool = field(default=False,
                         metadata={"description": "keep states and events for `rollout()`"})
    road_cache_scenarios: int = field(
        default=1024, metadata={"description": "scenarios whose road grids are kept between "
                                "resets (about 0.3 MB each for WOMD scenes)"})
    world: WorldSettings = field(default_factory=WorldSettings,
                                 metadata={"description": "batching and road settings"})
    dynamics: DynamicsSettings = field(default_factory=DynamicsSettings,
                                       metadata={"description": "dynamics model and limits"})
    grid: ActionGrid | None = field(
        default=None, metadata={"description": "action bins and bounds (None: the model's)"})
    events: EventSettings = field(default_factory=EventSettings,
                                  metadata={"description": "reward weights and done rules"})
    idm: IdmSettings = field(default_factory=IdmSettings,
                             metadata={"description": "IDM co-player parameters"})

    def __post_init__(self) -> None:
        for name, kind in _CHOICES.items():
            choices = get_args(kind)
            if getattr(self, name) not in choices:
                raise SpicedError(f"{name} must be one of {', '.join(choices)}, "
                                  f"got {getattr(self, name)!r}")
        if self.target_agents is not None and self.target_agents < 1:
            raise SpicedError(f"target_agents must be >= 1, got {self.target_agents}")
        if self.road_cache_scenarios < 0:
            raise SpicedError("road_cache_scenarios must be >= 0")

    def resolved_world(self) -> WorldSettings:
        control = self.expert_agents if self.mode == "expert" else _CONTROL_OF_MODE[self.mode]
        return dataclasses.replace(self.world, control=control)

    def resolved_grid(self) -> ActionGrid:
        grid = self.grid or default_grid(self.dynamics.model)
        if grid.dims != (3 if self.dynamics.model == "delta_local" else 2):
            raise SpicedError(f"action grid has {grid.dims} axes; {self.dynamics.model} needs "
                              f"{3 if self.dynamics.model == 'delta_local' else 2}")
        return grid


@dataclass
class StepTimes:
    """Seconds spent per phase since the last reset."""

    dynamics_s: float = 0.0
    events_s: float = 0.0
    observations_s: float = 0.0


# Episode-state fields saved by checkpoints written before the events took the names of
# `EVENT_NAMES` (`collided`, `at_fault`): a run saved then resumes under today's names.
RENAMED_STATE = {"was_collided": "was_collision", "events.collided": "events.collision",
                 "events.at_fault": "events.at_fault_collision"}


class VecEnv:
    """Batched driving environment over a pool of scenarios (see the module docstring)."""

    # Logged agents follow one clock for all worlds; `sim.core.slots.SlotEnv` gives each world
    # its own (its worlds restart at different steps).
    _world_clocks = False

    def __init__(self, scenarios: Sequence[Scenario], settings: SimSettings | None = None):
        if not scenarios:
            raise SpicedError("the scenario pool is empty")
        self.settings = settings or SimSettings()
        if self.settings.mode == "expert" and self.settings.dynamics.model != "delta_local":
            raise SpicedError("expert mode needs the delta_local dynamics model")
        self.pool = list(scenarios)
        self.grid = self.settings.resolved_grid()
        self._world_settings = self.settings.resolved_world()
        self._road_cache: dict = {}
        self._counts = [len(controlled_candidates(s, self._world_settings)) for s in self.pool]
        # Probabilities of the pool's scenarios at the next draw (a training curriculum sets
        # them); None: shuffled cycles through the pool.
        self.scene_weights: np.ndarray | None = None
        self.world: World | None = None
        self.times = StepTimes()

    # ------------------------------------------------------------------ reset

    def reset(self, seed: int = 0) -> np.ndarray:
        """Choose scenarios, build the world, put everyone on the start step; -> obs [K, 1124]."""
        if self.world is None or self.settings.resample:
            self._build(np.random.default_rng(seed))
        w, s = self.world, self.settings
        self.t = 0
        self.start_step = s.world.init_step
        w.set_from_log(self.start_step, dt_s=s.dynamics.dt_s)
        self.done[:] = False
        self.done_step[:] = -1
        self.was_collision[:] = self.was_offroad[:] = False
        self._reset_idm()
        self.times = StepTimes()
        self._events_now()
        if s.record:
            self._start_record()
        return self._observe()

    def _build(self, rng: np.random.Generator) -> None:
        s = self.settings
        if s.target_agents is None:
            chosen, takes = list(range(len(self.pool))), None
        else:
            chosen, takes = choose_scenarios(self._counts, s.target_agents, rng,
                                             self.scene_weights)
        scenarios = [self.pool[k] for k in chosen]
        # Pool index of each world's scenario.
        self.world_scenes = np.asarray(chosen, np.int64)
        self.world = w = build_world(scenarios, self._world_settings, takes, self._road_cache)
        self._trim_road_cache()
        t_max = w.num_steps
        default_steps = t_max - 1 - s.world.init_step
        self.episode_steps = default_steps if s.episode_steps is None else s.episode_steps
        if self.episode_steps < 1:
            raise SpicedError(f"episode_steps must be >= 1, got {self.episode_steps}")
        self._assign_roles()
        self._log_rows = log_rows(w, self.log_agents)
        n = w.num_agents
        self.done = np.zeros(n, np.bool_)
        self.done_step = np.full(n, -1, np.int64)
        # The previous step's event flags: a penalty is paid at an event's first step only.
        self.was_collision = np.zeros(n, np.bool_)
        self.was_offroad = np.zeros(n, np.bool_)
        self._last_valid = t_max - 1 - np.argmax(w.log_valid[:, ::-1], axis=1)
        self.events = Events.zeros(n)
        self.radius = box_radius(w.box_length, w.box_width)
        self.offroad_check = np.isin(w.agent_type, s.events.offroad_types)
        e = s.events
        self.w_goal = np.full(n, e.goal_weight)
        self.w_collision = np.full(n, e.collision_weight)
        self.w_offroad = np.full(n, e.offroad_weight)
        self.kl_coef = np.full(n, s.kl_coef)
        self.observer = Observer(self.policy_agents)
        k = len(self.policy_agents)
        self._reward = np.zeros(len(self.driven_agents))
        self._actions = np.zeros((len(self.driven_agents), self.grid.dims))
        self._terminated = np.zeros(k, np.bool_)
        self._truncated = np.zeros(k, np.bool_)
        self._action_bins = self.grid.arrays()
        self._limits = (s.dynamics.delta_local_limits() if s.dynamics.model == "delta_local"
                        else s.dynamics.bicycle_limits())
        self._done_rules = done_rules(s.events)

    def _trim_road_cache(self) -> None:
        # Oldest first (dicts keep insertion order); the current world holds its own arrays.
        excess = len(self._road_cache) - self.settings.road_cache_scenarios
        for key in list(self._road_cache)[: max(excess, 0)]:
            del self._road_cache[key]

    def _assign_roles(self) -> None:
        w, mode = self.world, self.settings.mode
        role = np.full(w.num_agents, ROLE_LOG, np.int8)
        if mode == "expert":
            role[w.controlled] = ROLE_EXPERT
        else:
            role[w.controlled] = ROLE_POLICY
        if mode == "idm":
            role[~w.controlled] = ROLE_IDM
        self.role = role
        self.policy_agents = np.flatnonzero(role == ROLE_POLICY).astype(np.int64)
        self.expert_agents = np.flatnonzero(role == ROLE_EXPERT).astype(np.int64)
        self.log_agents = np.flatnonzero(role == ROLE_LOG).astype(np.int64)
        self.idm_agents = np.flatnonzero(role == ROLE_IDM).astype(np.int64)
        # Policy rows first, so the policy's rewards are the first K rows of the driven set.
        self.driven_agents = np.concatenate([self.policy_agents, self.expert_agents])
        everyone = mode == "log-replay"
        self.tracked = np.arange(w.num_agents, dtype=np.int64) if everyone else self.driven_agents

    def _reset_idm(self) -> None:
        if not len(self.idm_agents):
            return
        self._paths = logged_paths(self.world, self.idm_agents, self.start_step)
        self._s_along = np.zeros(len(self.idm_agents))
        self._idm_accel = np.zeros(len(self.idm_agents))

    def hold(self, agents: np.ndarray) -> None:
        """Make `agents` (global indices) done where they stand, from now on: they keep their
        position and heading and stand still as obstacles (e.g. realism's agents that start at
        their goal, parked at their current state)."""
        if self.world is None:
            raise SpicedError("call reset() before hold()")
        w = self.world
        self.done[agents] = True
        self.done_step[agents] = self.t
        w.vx[agents] = w.vy[agents] = w.speed[agents] = 0.0

    # ------------------------------------------------------------------ step

    @property
    def num_policy_agents(self) -> int:
        return len(self.policy_agents)

    @property
    def obs_dim(self) -> int:
        return OBS_DIM

    def step(self, actions: np.ndarray | None = None):
        """Advance every world one step; -> obs, reward, terminated, truncated, info."""
        if self.world is None:
            raise SpicedError("call reset() before step()")
        if self.t >= self.episode_steps:
            raise SpicedError("the episode is over; call reset()")
        t0 = time.perf_counter()
        self._set_policy_actions(actions)
        self._move()
        self.t += 1
        self._end_expert_logs()
        t1 = time.perf_counter()
        was_done = self.done[self.policy_agents]
        self._events_now()
        present_at_events = self.world.present.copy() if self.settings.record else None
        self._rewards()
        t2 = time.perf_counter()
        obs = self._observe()
        t3 = time.perf_counter()
        self.times.dynamics_s += t1 - t0
        self.times.events_s += t2 - t1
        self.times.observations_s += t3 - t2
        if self.settings.record:
            self._record(present_at_events)
        return obs, *self._outcome(was_done)

    def _set_policy_actions(self, actions) -> None:
        k = len(self.policy_agents)
        if k == 0:
            return
        a = np.asarray(actions)
        if a.shape != (k, self.grid.dims):
            raise SpicedError(f"actions must have shape ({k}, {self.grid.dims}), got {a.shape}")
        if self.settings.action_space == "discrete":
            if not np.issubdtype(a.dtype, np.integer):
                raise SpicedError("discrete actions must be integer bin indices")
            g = self._action_bins
            decode_actions(a.astype(np.int64, copy=False), g.low, g.high, g.bins,
                           self._actions[:k])
        else:
            if not np.isfinite(a).all():
                raise SpicedError("continuous actions must be finite")
            self._actions[:k] = a

    def _move(self) -> None:
        w, s = self.world, self.settings
        k, state, last = len(self.policy_agents), agent_state(w), last_displacement(w)
        if len(self.expert_agents):
            expert_delta_local(self.expert_agents, self.start_step + self.t + 1,
                               s.expert_actions == "discrete", self._action_bins, log_tracks(w),
                               state, last, self._actions[k:])
        d = s.dynamics
        # Done agents stay where they are (removed, or standing as obstacles).
        step = step_delta_local if d.model == "delta_local" else step_bicycle
        step(self.driven_agents, self._actions, self.done, self._action_bins, state, last,
             self._limits)
        t_log = self.start_step + self.t + 1
        if len(self.log_agents) and self._world_clocks:
            self._replay_world_clocks()
        elif len(self.log_agents):
            if t_log < w.num_steps:
                replay_log(self.log_agents, d.dt_s, log_step(self._log_rows, t_log), state,
                           last)
            else:
                w.present[self.log_agents] = False
        if len(self.idm_agents):
            step_idm(self.idm_agents, t_log, IdmPaths(**self._paths), self._s_along,
                     world_index(w), state, w.length, w.width, d.dt_s, s.idm.params(),
                     self._idm_accel)

    def _end_expert_logs(self) -> None:
        # An expert agent whose log has ended has nothing left to follow: it leaves the scene.
        if not len(self.expert_agents):
            return
        ended = self.expert_agents[self._last_valid[self.expert_agents] < self.start_step + self.t]
        ended = ended[~self.done[ended]]
        self.world.present[ended] = False
        self.done[ended] = True
        self.done_step[ended] = self.t

    def _events_now(self) -> None:
        compute_world_events(self.world, self.tracked, self.events, self.settings.events,
                             self.radius, self.offroad_check)

    def _rewards(self) -> None:
        ev = self.events
        before = self.done[self.driven_agents]
        apply_rewards(self.driven_agents, ev.rewarded(),
                      PreviousEvents(self.was_collision, self.was_offroad),
                      RewardWeights(self.w_goal, self.w_collision, self.w_offroad),
                      self._done_rules, self.done, agent_state(self.world), self._reward)
        self.was_collision[:] = ev.collision
        self.was_offroad[:] = ev.offroad
        newly = self.driven_agents[self.done[self.driven_agents] & ~before]
        self.done_step[newly] = self.t

    def _observe(self) -> np.ndarray:
        p = self.policy_agents
        observed = self.world.present[p] & ~self.done[p]
        return self.observer(self.world, observed, self.events.collision, self.kl_coef,
                             self.w_collision, self.w_offroad, self.w_goal)

    def _outcome(self, was_done: np.ndarray):
        p, k = self.policy_agents, len(self.policy_agents)
        done_now = self.done[p]
        self._terminated[:] = done_now & ~was_done
        at_end = self.t >= self.episode_steps
        self._truncated[:] = at_end & ~done_now
        all_done = bool(self.done[self.driven_agents].all()) if len(self.driven_agents) else False
        ev = self.events
        info = {"t": self.t, "episode_done": at_end or all_done,
                **{name: getattr(ev, name)[p] for name in EVENT_NAMES},
                "delta_v_mps": ev.delta_v_mps[p]}
        return self._reward[:k], self._terminated, self._truncated, info

    # ------------------------------------------------------------------ checkpoints

    _OWN_STATE = ("done", "done_step", "was_collision", "was_offroad")
    _IDM_STATE = ("_s_along", "_idm_accel")
    _WORLD_STATE = ("x", "y", "heading", "vx", "vy", "speed", "prev_dx", "prev_dy", "present")
    _EVENT_STATE = (*EVENT_NAMES, "delta_v_mps", "at_fault_delta_v_mps", "partner")

    def _state_parts(self) -> list[tuple[str, object, tuple[str, ...]]]:
        own = self._OWN_STATE + (self._IDM_STATE if len(self.idm_agents) else ())
        return [("", self, own), ("world.", self.world, self._WORLD_STATE),
                ("events.", self.events, self._EVENT_STATE)]

    def episode_state(self) -> dict[str, np.ndarray]:
        """What `reset(seed)` does not rebuild of the episode in progress (the step count,
        agent states, events, done flags), as plain arrays: `reset(seed)` with the episode's
        seed, then `load_episode_state`, continues it exactly. Recording is not covered."""
        if self.world is None:
            raise SpicedError("call reset() before episode_state()")
        state = {"t": np.array(self.t, np.int64)}
        for prefix, owner, names in self._state_parts():
            for name in names:
                state[prefix + name] = getattr(owner, name).copy()
        return state

    def load_episode_state(self, state: dict[str, np.ndarray]) -> None:
        """Put an `episode_state()` back, after `reset(seed)` with the seed of its episode.
        States saved under the events' earlier names (`RENAMED_STATE`) read as today's."""
        state = {RENAMED_STATE.get(k, k): v for k, v in state.items()}
        expected = self.episode_state()
        wrong = sorted(set(expected) ^ set(state))
        wrong += [k for k in expected if k in state and (np.shape(state[k]) != expected[k].shape
                                                         or np.asarray(state[k]).dtype
                                                         != expected[k].dtype)]
        if wrong:
            raise SpicedError("the saved episode does not fit this simulator and scenario pool "
                              f"(fields {', '.join(wrong[:4])})")
        for prefix, owner, names in self._state_parts():
            for name in names:
                getattr(owner, name)[...] = state[prefix + name]
        self.t = int(state["t"])

    # ------------------------------------------------------------------ recording

    def _start_record(self) -> None:
        s1, n = self.episode_steps + 1, self.world.num_agents
        self._rec = {name: np.zeros((s1, n), np.float32) for name in ("x", "y", "heading",
                                                                      "at_fault_delta_v_mps")}
        for name in ("present", *EVENT_NAMES):
            self._rec[name] = np.zeros((s1, n), np.bool_)
        self._record(self.world.present.copy())

    def _record(self, present: np.ndarray) -> None:
        w, ev, r, t = self.world, self.events, self._rec, self.t
        r["x"][t], r["y"][t], r["heading"][t] = w.x, w.y, w.heading
        r["present"][t] = present
        for name in EVENT_NAMES:
            r[name][t] = getattr(ev, name)
        r["at_fault_delta_v_mps"][t] = ev.at_fault_delta_v_mps

    def rollout(self) -> Rollout:
        """The recorded episode so far (needs `record=True`)."""
        if not self.settings.record or self.world is None:
            raise SpicedError("rollout() needs SimSettings(record=True) and a reset()")
        w, t = self.world, self.t
        span = slice(self.start_step, self.start_step + t + 1)
        log = {}
        for k in ("x", "y", "heading", "valid"):
            # Self-play may run past the end of the logs: pad with invalid steps.
            out = np.zeros((t + 1, w.num_agents), getattr(w, f"log_{k}").dtype)
            part = getattr(w, f"log_{k}")[:, span].T
            out[: len(part)] = part
            log[f"log_{k}"] = out
        cut = {k: v[: t + 1].copy() for k, v in self._rec.items()}
        return Rollout(**cut, **log, controlled=np.isin(self.role, (ROLE_POLICY, ROLE_EXPERT)),
                       done_step=self.done_step.copy(), world_of=w.world_of.copy(),
                       agent_type=w.agent_type.copy(), is_sdc=w.is_sdc.copy(),
                       scenario_ids=list(w.scenario_ids))
