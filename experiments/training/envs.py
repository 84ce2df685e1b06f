"""The simulator as a training environment: fixed policy slots, staggered automatic resets.

`sim.core.env.VecEnv` runs one synchronous episode over many worlds and stops at its end. PPO
wants a never-ending stream with a fixed number of rows, so `TrainingEnv`:
  - splits the `num_agents` policy slots into `phases` groups, each its own simulator asking for
    exactly its share of controlled agents (scenarios are drawn until that many, then
    resampled at every episode of the group);
  - staggers the groups: group g's first episode is cut short by g / phases of the episode
    length, so from then on the groups' episodes run at evenly spread phases and every rollout
    mixes early, middle and late steps (phases = 1 is lock-step: every world resets at once);
  - keeps a per-slot `done` flag: a slot acts (`active`) until its agent is done (goal, or a
    collision / off-road with a stopping or removing behaviour), then its rows are zeros and its
    actions ignored until its group's next episode;
  - when a group's episode ends (its time limit, the cut, or every agent done) it reports the
    still-driving slots as `truncated`, hands their last observation out as `final_obs` (so
    the trainer can bootstrap from it), and resets the group with a fresh seed from its own
    generator, flagging `episode_start` so recurrent state is cleared.

With `restart_worlds` (the default) each group is a `sim.core.slots.SlotEnv`:
its worlds stream through its slots on their own clocks (a slot freed by a finished agent goes
to the next waiting world at once; a world out of time truncates its agents, which bootstrap
from `final_obs`, and its slots go to the next world in the same step;
penalties are paid once per event, as in a `VecEnv`), and the group's "episode" above is the period
after which its pool of worlds is redrawn (`period_steps`, two episode lengths; the first one
cut by g / phases as above, so the redraws stay spread). The score must not lean toward short
episodes: worlds whose agents finish fast run more episodes per period, so only each world's
first episode of a period, and only if it started early enough to end before the period does
(a rule on its start step, blind to its outcome), is scored; `info["unscored"]` flags the
others. Every episode is trained on, which weights the data as any autoresetting vector env
does (PufferDrive's, gym's): by time, so a world whose agents finish fast contributes more
episode starts per period than one whose agents drive on (without `restart_worlds` each drawn
world gives one episode per period and its finished slots idle). Value targets are the same
either way (a truncation bootstraps, a termination does not). `info["next_active"]` is the
slots that act next; `world_agents` caps each world's controlled agents (1: one per world
among logged co-players, and no slot ever waits: `sim.core.slots`).

A training curriculum (`experiments.training.curriculum`) sets the scene probabilities with
`set_scene_weights(p)`: each group draws its next pool with them (until then, and without one,
by shuffled cycles through the pool), and from then on `info["scene"]` is, per slot, the pool
index of the scene its agent drove at this step (-1 for a free slot), so the outcome of an
episode that ends at this step is credited to its scene.

With a `co_player_share` above 0, `anchor_driven` ([N] bool, for the observation last
returned) names the slots whose agent the frozen anchor drives rather than the learner: a role
per controlled agent of each group's pool, drawn at the group's every reset from the seed
that reset it (`experiments.training.co_players`); the trainer acts for them with the anchor
and leaves their transitions out of training.

`state_dict()` / `load_state_dict()` save and restore everything an exact continuation needs as
plain arrays and JSON (generator state, each group's episode seed, cut, simulator state and the
scene weights its pool was drawn with): no pickle, so a checkpoint loads with `weights_only`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from experiments.training.co_players import CO_PLAYER_STREAM, co_player_rows
from sim.core.env import SimSettings, VecEnv
from sim.core.events import EVENT_NAMES
from sim.core.slots import SlotEnv
from sim.data.scenario import Scenario
from sim.errors import SpicedError


def group_sizes(num_agents: int, phases: int) -> list[int]:
    """Slots per group: as equal as possible, the larger groups first."""
    if not 1 <= phases <= num_agents:
        raise SpicedError(f"episode phases must be between 1 and the agent count {num_agents}, "
                          f"got {phases}")
    return [num_agents // phases + (g < num_agents % phases) for g in range(phases)]


class TrainingEnv:
    """Autoreset wrapper with `num_agents` fixed slots (see the module docstring)."""

    def __init__(self, scenarios: Sequence[Scenario], settings: SimSettings, num_agents: int,
                 phases: int = 1, restart_worlds: bool = True, fresh_obs: bool = False,
                 world_agents: int | None = None, co_player_share: float = 0.0):
        sizes = group_sizes(num_agents, phases)
        # With fresh_obs every reset and step writes its observations into a new array, which
        # the caller may keep (the Gymnasium adapter's copy=True), at no cost of a second copy.
        self.fresh_obs = fresh_obs
        self.groups: list[VecEnv] = []
        self.restart_worlds = restart_worlds
        for size in sizes:
            if restart_worlds:
                group = SlotEnv(scenarios, settings, size, world_agents=world_agents)
            else:
                group = VecEnv(scenarios, dataclasses.replace(settings, target_agents=size,
                                                              resample=True))
            if self.groups:
                # One road cache for all groups: they draw from the same pool.
                group._road_cache = self.groups[0]._road_cache
            self.groups.append(group)
        self.bounds = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.num_agents, self.phases = num_agents, phases
        self.rng = np.random.default_rng(0)
        self.done = np.zeros(num_agents, bool)
        self.scored = np.ones(num_agents, bool)
        self.episodes = 0
        self.seeds = np.zeros(phases, np.int64)
        self.cut = np.zeros(phases, np.int64)
        self.scene_weights: np.ndarray | None = None
        dim = self.groups[0].obs_dim
        self._obs = np.zeros((num_agents, dim), np.float32)
        self._final = np.zeros((num_agents, dim), np.float32)
        self.co_player_share = co_player_share
        # Per group, bool over its pool's policy rows: those the anchor drives.
        self._anchor_rows = [np.zeros(0, bool) for _ in sizes]

    @property
    def env(self) -> VecEnv:
        """The first group's simulator (for its action grid and observation layout)."""
        return self.groups[0]

    @property
    def obs_dim(self) -> int:
        return self.groups[0].obs_dim

    @property
    def num_scenes(self) -> int:
        """Scenarios in the pool the groups draw from."""
        return len(self.groups[0].pool)

    def set_scene_weights(self, weights: np.ndarray) -> None:
        """Scene probabilities [num_scenes] for each group's next draw of its pool."""
        weights = np.asarray(weights, np.float64)
        if weights.shape != (self.num_scenes,):
            raise SpicedError(f"scene weights must have one value per scene of the pool "
                              f"({self.num_scenes}), got shape {weights.shape}")
        self.scene_weights = weights.copy()

    def slot_scenes(self) -> np.ndarray:
        """[N] int64: the pool index of the scene each slot's agent drives (-1: free slot)."""
        out = np.full(self.num_agents, -1, np.int64)
        for g, group in enumerate(self.groups):
            scenes = group.world_scenes[group.world.world_of[group.policy_agents]]
            if self.restart_worlds:
                rows = group.agent_of
                scenes = np.where(rows >= 0, scenes[np.maximum(rows, 0)], -1)
            out[self._slots(g)] = scenes
        return out

    def _slots(self, g: int) -> slice:
        return slice(int(self.bounds[g]), int(self.bounds[g + 1]))

    def _new_episode(self, g: int) -> None:
        seed = int(self.rng.integers(2**31))
        self.groups[g].scene_weights = self.scene_weights
        obs = self.groups[g].reset(seed)
        slots = self._slots(g)
        if obs.shape[0] != slots.stop - slots.start:
            raise SpicedError(f"the simulator gave {obs.shape[0]} policy agents, expected "
                              f"{slots.stop - slots.start}")
        self.seeds[g] = seed
        self._draw_co_players(g)
        self.done[slots] = False
        if self.restart_worlds:
            self.done[slots] = ~self.groups[g].live_slots
            self._score_started(g, self.groups[g].slot_info())
        self._obs[slots] = obs
        self.episodes += 1

    def _draw_co_players(self, g: int) -> None:
        group = self.groups[g]
        agents = group.policy_agents
        rng = np.random.default_rng([int(self.seeds[g]), CO_PLAYER_STREAM])
        self._anchor_rows[g] = co_player_rows(group.world.world_of[agents],
                                              group.world.is_sdc[agents],
                                              self.co_player_share, rng)

    @property
    def anchor_driven(self) -> np.ndarray:
        """[N] bool: the slots whose current agent the anchor drives (see the docstring)."""
        out = np.zeros(self.num_agents, bool)
        if self.co_player_share <= 0:
            return out
        for g, group in enumerate(self.groups):
            roles, slots = self._anchor_rows[g], out[self._slots(g)]
            if self.restart_worlds:
                mapped = group.agent_of >= 0
                slots[mapped] = roles[group.agent_of[mapped]]
            else:
                slots[:] = roles
        return out

    def _period_end(self, g: int) -> int:
        group = self.groups[g]
        return int(self.cut[g]) if self.cut[g] > 0 else group.period_steps

    def _score_started(self, g: int, slot_info: dict) -> None:
        """Scored: a world's first episode of the period that can end before the period."""
        group, slots = self.groups[g], self._slots(g)
        started = slot_info["started"]
        fits = group.t + group.episode_steps <= self._period_end(g)
        self.scored[slots][started] = slot_info["first_of_world"][started] & fits

    def _renew_obs(self) -> None:
        if self.fresh_obs:
            # Every slot's row is written below (each group returns all of its slots).
            self._obs = np.empty_like(self._obs)

    def reset(self, seed: int) -> np.ndarray:
        self._renew_obs()
        self.rng = np.random.default_rng(seed)
        self.episodes = 0
        self.cut[:] = 0
        for g, group in enumerate(self.groups):
            self._new_episode(g)
            length = group.period_steps if self.restart_worlds else group.episode_steps
            self.cut[g] = length - round(g * length / self.phases) if g else 0
            if self.restart_worlds:
                self._score_started(g, group.slot_info())
        return self._obs

    def step(self, actions: np.ndarray):
        self._renew_obs()
        n = self.num_agents
        active = ~self.done
        reward = np.zeros(n)
        terminated, truncated = np.zeros(n, bool), np.zeros(n, bool)
        out = {"active": active, "episode_start": np.zeros(n, bool), "final_obs": self._final,
               "unscored": ~self.scored}
        events = {name: np.zeros(n, bool) for name in EVENT_NAMES}
        if self.scene_weights is not None:
            # Before the step: a slot freed at it may already hold the next world's agent.
            out["scene"] = self.slot_scenes()
        for g, group in enumerate(self.groups):
            if self.restart_worlds:
                self._step_slots(g, actions, active, reward, terminated, truncated, out | events)
                continue
            slots = self._slots(g)
            here = active[slots]
            obs, r, term, trunc, info = group.step(actions[slots])
            self._obs[slots] = obs
            reward[slots] = np.where(here, r, 0.0)
            terminated[slots] = term & here
            self.done[slots] |= terminated[slots]
            for name in EVENT_NAMES:
                events[name][slots] = info[name] & here
            truncated[slots] = trunc & ~self.done[slots]
            cut_now = self.cut[g] > 0 and group.t >= self.cut[g]
            if info["episode_done"] or cut_now:
                truncated[slots] = ~self.done[slots]
                # Kept before the reset overwrites the simulator's buffer: truncated slots
                # bootstrap from the value of this last observation.
                self._final[slots] = obs
                self.cut[g] = 0
                self._new_episode(g)
                out["episode_start"][slots] = True
        out["next_active"] = ~self.done
        return self._obs, reward, terminated, truncated, out | events

    def _step_slots(self, g: int, actions, active, reward, terminated, truncated,
                    out: dict) -> None:
        """One step of a `SlotEnv` group (see the module docstring)."""
        group, slots = self.groups[g], self._slots(g)
        here = active[slots]
        obs, r, term, trunc, info = group.step(actions[slots])
        self._obs[slots] = obs
        reward[slots] = np.where(here, r, 0.0)
        terminated[slots] = term & here
        truncated[slots] = trunc & here
        for name in EVENT_NAMES:
            out[name][slots] = info[name] & here
        cut_now = self.cut[g] > 0 and group.t >= self.cut[g]
        if info["episode_done"] or cut_now:
            truncated[slots] = here & ~terminated[slots]
            self._final[slots] = obs
        ended = term | trunc
        self._final[slots][ended] = info["final_obs"][ended]
        if info["episode_done"] or cut_now:
            self.cut[g] = 0
            self._new_episode(g)
            out["episode_start"][slots] = group.slot_info()["started"]
            return
        out["episode_start"][slots] = info["started"]
        self.done[slots] = ~info["live"]
        self._score_started(g, info)

    def state_dict(self) -> dict:
        """{"meta": JSON-able dict, "arrays": {name: ndarray}}: see the module docstring."""
        meta = {"rng": self.rng.bit_generator.state, "episodes": self.episodes,
                "seeds": self.seeds.tolist(), "cut": self.cut.tolist(),
                "phases": self.phases, "num_agents": self.num_agents}
        arrays = {"done": self.done.copy(), "scored": self.scored.copy()}
        if self.scene_weights is not None:
            arrays["scene_weights"] = self.scene_weights.copy()
        for g, group in enumerate(self.groups):
            arrays |= {f"group{g}.{k}": v for k, v in group.episode_state().items()}
            if group.scene_weights is not None:
                arrays[f"weights{g}"] = group.scene_weights.copy()
        return {"meta": meta, "arrays": arrays}

    def load_state_dict(self, state: dict) -> None:
        meta, arrays = state["meta"], state["arrays"]
        if (meta["phases"], meta["num_agents"]) != (self.phases, self.num_agents):
            raise SpicedError(f"the saved environment has {meta['num_agents']} slots in "
                              f"{meta['phases']} phases, this one {self.num_agents} in "
                              f"{self.phases}")
        for g, group in enumerate(self.groups):
            prefix = f"group{g}."
            # The pool is redrawn from its seed with the weights it was first drawn with.
            group.scene_weights = _array_or_none(arrays, f"weights{g}")
            group.reset(int(meta["seeds"][g]))
            group.load_episode_state({k[len(prefix):]: np.asarray(v) for k, v in arrays.items()
                                      if k.startswith(prefix)})
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = meta["rng"]
        self.episodes = int(meta["episodes"])
        self.seeds[:] = meta["seeds"]
        for g in range(self.phases):
            self._draw_co_players(g)
        self.cut[:] = meta["cut"]
        self.done[:] = np.asarray(arrays["done"])
        self.scored[:] = np.asarray(arrays["scored"]) if "scored" in arrays else True
        self.scene_weights = _array_or_none(arrays, "scene_weights")


def _array_or_none(arrays: dict, name: str) -> np.ndarray | None:
    return np.asarray(arrays[name], np.float64).copy() if name in arrays else None
