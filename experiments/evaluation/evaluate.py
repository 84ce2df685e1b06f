"""Closed-loop evaluation: roll a policy out in the simulator and report episode metrics.

One rollout loop for every policy (BC anchor, PPO policy, uniform random) and every mode:
  self-play     the policy drives every controllable agent of each scene
  human-replay  the policy drives the SDC, everyone else follows the log
  idm           the policy drives the SDC, everyone else follows its logged path with IDM
Each scenario is rolled out `rollouts` times with different seeds. At its first collision
(off-road event) a policy agent is removed from the scene by default (`collision`, `offroad`:
remove, stop or continue, as in training), so an agent episode holds at most one of each and
severity counts one event per at-fault collision episode. Every (scenario, rollout,
policy-driven agent) episode gives one record (`experiments.evaluation.eval_records`): the
simulator's per-agent episode metrics (`sim.core.metrics`), the delta-v of each at-fault collision
event (`sim.core.severity`) and, with an anchor, the mean KL(anchor || policy) over the agent's
visited states. Summaries pool agent episodes (or average scene means) with scenarios as clusters
(`experiments.evaluation.eval_stats`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from experiments.evaluation.driving_sides import DrivingSides
from experiments.evaluation.eval_records import REPORTED as REPORTED
from experiments.evaluation.eval_records import (
    EpisodeRecords,
    batch_records,
    check_out_dir,
    summarise_records,
    write_records,
)
from experiments.evaluation.eval_stats import check_weighting
from experiments.pipeline.checkpoints import load_checkpoint
from experiments.pipeline.scene_sources import either_way_scenes
from experiments.pipeline.specs import EvalSpec, ExpertEvalSpec
from experiments.pipeline.vocabulary import (
    RANDOM_POLICY,
    SDC_MODES,
    EvalMode,
    Weighting,
)
from experiments.training.bc import load_anchor
from experiments.training.policy import ObsSlices, RecurrentActorCritic
from sim.core.dynamics import DELTA_LOCAL_GRID
from sim.core.env import ROLE_POLICY, SimSettings, VecEnv
from sim.core.events import EventSettings
from sim.core.observe import LAYOUT
from sim.core.world import WorldSettings
from sim.data.store import ScenarioStore
from sim.errors import SpicedError

DEFAULT_EVAL = EvalSpec()  # the paper's: human-replay on the test split, one rollout
DEFAULT_EXPERT_EVAL = ExpertEvalSpec()
BATCH_SCENARIOS = 64
# on_progress(done, total): scenario rollouts done of the evaluation's total, after each batch.
Progress = Callable[[int, int], None]


class Actor(Protocol):
    """Maps observations of the policy agents to discrete actions, keeping its own memory.
    Network actors also keep `last_logits` (per head [K, bins]) of their last `act`, which the
    KL to the anchor reads."""

    kl_coef: float

    def start(self, n: int, seed: int) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray: ...


def _sample(logits: Sequence[torch.Tensor], generator: torch.Generator,
            deterministic: bool) -> np.ndarray:
    if deterministic:
        return torch.stack([h.argmax(-1) for h in logits], -1).numpy()
    picks = [torch.multinomial(torch.softmax(h, -1), 1, generator=generator)[:, 0]
             for h in logits]
    return torch.stack(picks, -1).numpy()


@dataclass
class BCActor:
    """The anchor as a closed-loop policy (stateless)."""

    net: torch.nn.Module
    deterministic: bool = False
    kl_coef: float = 0.0

    def start(self, n: int, seed: int) -> None:
        self.generator = torch.Generator().manual_seed(seed)

    @torch.inference_mode()
    def act(self, obs: np.ndarray) -> np.ndarray:
        self.last_logits = self.net(torch.from_numpy(obs))
        return _sample(self.last_logits, self.generator, self.deterministic)


@dataclass
class RecurrentActor:
    """A PPO policy with its LSTM state carried over the episode."""

    net: torch.nn.Module
    deterministic: bool = False
    kl_coef: float = 0.0

    def start(self, n: int, seed: int) -> None:
        self.generator = torch.Generator().manual_seed(seed)
        self.state = self.net.initial_state(n)
        self.first = torch.ones(n)

    @torch.inference_mode()
    def act(self, obs: np.ndarray) -> np.ndarray:
        self.last_logits, _, self.state = self.net.step(torch.from_numpy(obs), self.state,
                                                        self.first)
        self.first = torch.zeros_like(self.first)
        return _sample(self.last_logits, self.generator, self.deterministic)


@dataclass
class RandomActor:
    """Uniform random bins on every axis: the floor any learnt policy must clear."""

    bins: Sequence[int]
    kl_coef: float = 0.0

    def start(self, n: int, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.stack([self.rng.integers(0, b, obs.shape[0]) for b in self.bins], -1)


def set_torch_threads(threads: int | None) -> None:
    """Torch CPU threads for policy inference (None: leave torch's setting). Evaluation runs
    small matmuls step by step; on a shared 2-core CPU two threads spent 10x the CPU time of
    one on the same rollouts (spinning while waiting for each other), so `spiced eval` and the
    sweep's eval stages (one CPU each) run with one."""
    if threads is not None:
        if threads < 1:
            raise SpicedError(f"--threads must be >= 1, got {threads}")
        torch.set_num_threads(threads)


def load_actor(checkpoint, deterministic: bool = False) -> Actor:
    """An actor from a BC or PPO checkpoint, or uniform random for the literal 'random'."""
    if str(checkpoint) == RANDOM_POLICY:
        return RandomActor(DELTA_LOCAL_GRID.bins)
    ckpt = load_checkpoint(checkpoint, obs_layout=LAYOUT.describe())
    if ckpt.kind == "bc":
        return BCActor(load_anchor(checkpoint), deterministic)
    if ckpt.kind != "ppo":
        raise SpicedError(f"{checkpoint}: cannot evaluate a {ckpt.kind!r} checkpoint")
    net = RecurrentActorCritic(ObsSlices.from_layout(LAYOUT), ckpt.action_grid["bins"],
                               ckpt.spec["network"])
    net.load_state_dict(ckpt.state_dict)
    return RecurrentActor(net.eval(), deterministic, float(ckpt.spec["kl_coef"]))


def load_kl_anchor(path) -> torch.nn.Module:
    """The BC anchor of `--anchor` (refusing any other kind of checkpoint)."""
    kind = load_checkpoint(path).kind
    if kind != "bc":
        raise SpicedError(f"{path} is a {kind!r} checkpoint; --anchor needs a BC anchor")
    return load_anchor(path)


@dataclass
class BatchRollout:
    """One episode of a batch of scenarios: the recorded rollout, the policy agents (bool [N])
    and each agent's mean KL(anchor || policy) over its visited states ([N], NaN where none;
    None without an anchor)."""

    rollout: object
    policy: np.ndarray
    kl_to_anchor: np.ndarray | None


def _head_kl(anchor: torch.nn.Module, obs: np.ndarray, logits) -> np.ndarray:
    """KL(anchor(.|o) || pi(.|o)) [K] summed over action heads."""
    with torch.inference_mode():
        total = torch.zeros(obs.shape[0])
        for a, p in zip(anchor(torch.from_numpy(obs)), logits, strict=True):
            log_a, log_p = torch.log_softmax(a, -1), torch.log_softmax(p, -1)
            total += (log_a.exp() * (log_a - log_p)).sum(-1)
    return total.numpy().astype(np.float64)


def rollout_batch(actor: Actor, scenarios, spec: EvalSpec, seed: int,
                  anchor: torch.nn.Module | None = None) -> BatchRollout:
    """One episode of every scenario in `scenarios` with seed `seed`, in `spec.mode` and
    `spec.episode_steps` long (None: to the end of the logs), policy agents treated at
    collisions and off-road events as `spec.collision` and `spec.offroad` say; with an
    `anchor`, the KL on the states each policy agent visits. (The other fields of `spec` choose
    scenes and rollouts, which the caller has done.)"""
    events = EventSettings(collision_behaviour=spec.collision, offroad_behaviour=spec.offroad)
    env = VecEnv(scenarios, SimSettings(mode=spec.mode, record=True, resample=False,
                                        kl_coef=actor.kl_coef, episode_steps=spec.episode_steps,
                                        events=events))
    obs = env.reset(seed)
    actor.start(env.num_policy_agents, seed)
    kl_sum = np.zeros(env.num_policy_agents)
    visits = np.zeros(env.num_policy_agents)
    while True:
        # Rows of done or absent agents are zero observations, not visited states.
        live = env.world.present[env.policy_agents] & ~env.done[env.policy_agents]
        actions = actor.act(obs)
        if anchor is not None and live.any():
            kl_sum[live] += _head_kl(anchor, obs[live], [h[live] for h in actor.last_logits])
            visits[live] += 1
        obs, _, _, _, info = env.step(actions)
        if info["episode_done"]:
            break
    kl = None
    if anchor is not None:
        kl = np.full(env.world.num_agents, np.nan)
        with np.errstate(invalid="ignore", divide="ignore"):
            kl[env.policy_agents] = np.where(visits > 0, kl_sum / visits, np.nan)
    return BatchRollout(env.rollout(), env.role == ROLE_POLICY, kl)


def has_valid_sdc(scenario) -> bool:
    """Whether the scenario flags an SDC that is valid at the first step."""
    return scenario.sdc_index >= 0 and bool(scenario.valid[scenario.sdc_index, 0])


def check_evaluable(scenarios, mode: EvalMode, rollouts: int) -> None:
    """Refuse what cannot give a meaningful evaluation, before any rollout."""
    if not scenarios:
        raise SpicedError("no scenarios to evaluate")
    if rollouts < 1:
        raise SpicedError(f"--rollouts must be >= 1, got {rollouts}")
    if mode in SDC_MODES:
        missing = [s.scenario_id for s in scenarios if not has_valid_sdc(s)]
        if missing:
            raise SpicedError(f"{len(missing)} of {len(scenarios)} scenarios have no SDC valid at "
                              f"the start (first: {missing[0]!r}); mode {mode} drives the SDC, "
                              "use --mode self-play")


def collect_episodes(actor: Actor, scenarios, spec: EvalSpec = DEFAULT_EVAL,
                     anchor: torch.nn.Module | None = None,
                     on_progress: Progress | None = None,
                     on_batch: Callable[[BatchRollout, list, int], None] | None = None,
                     ) -> EpisodeRecords:
    """Roll every scenario out `spec.rollouts` times in `spec.mode` under its event rules; one
    record per policy-driven agent episode. Batch b of rollout k runs with seed `spec.seed +
    1000 k + first scenario index of b`. `on_progress(done, total)` follows the scenario
    rollouts after each batch; `on_batch(out, batch's scenarios, k)` sees each batch's
    rollout. (`spec.split`, `limit` and `sdc_scenes_only` choose scenes, which the caller has
    done.)"""
    check_evaluable(scenarios, spec.mode, spec.rollouts)
    if anchor is not None and not hasattr(actor, "net"):
        raise SpicedError("KL to the anchor needs a policy network, not a fixed baseline")
    parts = []
    for k in range(spec.rollouts):
        for lo in range(0, len(scenarios), BATCH_SCENARIOS):
            batch_seed = spec.seed + 1000 * k + lo
            batch = scenarios[lo : lo + BATCH_SCENARIOS]
            out = rollout_batch(actor, batch, spec, batch_seed, anchor)
            if on_batch:
                on_batch(out, batch, k)
            chosen = out.policy & out.rollout.present[0]
            parts.append(batch_records(out.rollout, chosen, out.kl_to_anchor, spec.mode,
                                       batch_seed, k))
            if on_progress:
                done = k * len(scenarios) + min(lo + BATCH_SCENARIOS, len(scenarios))
                on_progress(done, spec.rollouts * len(scenarios))
    return EpisodeRecords.concat(parts)


def evaluate(actor: Actor, scenarios, spec: EvalSpec = DEFAULT_EVAL,
             anchor: torch.nn.Module | None = None,
             on_progress: Progress | None = None) -> dict:
    """Every reported metric over policy agents and rollouts under `spec.weighting`, clustered
    by scenario (`experiments.evaluation.eval_stats`), and the at-fault collision severity
    summary."""
    check_weighting(spec.weighting)
    records = collect_episodes(actor, scenarios, spec, anchor, on_progress)
    return _result(records, spec.mode, scenarios, spec.rollouts, spec.episode_steps,
                   anchor is not None, spec.weighting, (spec.collision, spec.offroad))


def _result(records: EpisodeRecords, mode: str, scenarios, rollouts: int,
            episode_steps: int | None, with_kl: bool, weighting: Weighting,
            behaviours: tuple[str, str]) -> dict:
    summary = summarise_records(records, with_kl, weighting)
    drives_sdc = mode in SDC_MODES or mode.startswith("expert")
    stand_ins = sum(s.sdc_source == "stand-in" for s in scenarios) if drives_sdc else 0
    return {"mode": mode, "scenarios": len(scenarios), "rollouts": rollouts,
            "episode_steps": episode_steps, "collision_behaviour": behaviours[0],
            "offroad_behaviour": behaviours[1], "stand_in_sdc_scenes": int(stand_ins),
            **summary}


def mean_se(samples: np.ndarray) -> dict:
    """{'mean', 'se', 'n'} treating samples as independent: se = std / sqrt(n) (None below two
    samples). Evaluation summaries use the clustered `eval_stats.summarise` instead."""
    n = int(samples.size)
    if n == 0:
        return {"mean": None, "se": None, "n": 0}
    se = float(samples.std(ddof=1) / math.sqrt(n)) if n > 1 else None
    return {"mean": float(samples.mean()), "se": se, "n": n}


def evaluate_checkpoint(checkpoint, store_path, spec: EvalSpec = DEFAULT_EVAL, out_dir=None,
                        anchor=None, on_progress: Progress | None = None) -> dict:
    """Load a policy and the scenes of a store that `spec` names, evaluate them as it says;
    the `spiced eval` payload. `stand_in_sdc_scenes` counts the evaluated scenes whose SDC is a
    stand-in ego (`sim.data.stand_in`) in the modes that drive it.

    `anchor`: a BC checkpoint; adds `kl_to_anchor` (mean KL(anchor || policy) over each policy
    agent's visited states) and needs a PPO policy. `out_dir`: also write episodes.parquet and
    summary.json there (the format of experiments.evaluation.eval_records), atomically. Torch runs
    with the threads the caller set (`set_torch_threads`). `on_progress(done, total)` follows
    the scenario rollouts.
    """
    if out_dir is not None:
        check_out_dir(out_dir)
    check_weighting(spec.weighting)
    actor = load_actor(checkpoint, spec.deterministic)
    kl_anchor = None
    if anchor is not None:
        kl_anchor = load_kl_anchor(anchor)
        if not isinstance(actor, RecurrentActor):
            raise SpicedError(f"{checkpoint} is not a PPO policy; the KL to the anchor is "
                              "measured on a (recurrent) self-play policy's states")
    scenarios, read = _evaluated_scenes(store_path, spec)
    sides = DrivingSides() if spec.scenes == "either-way" else None
    records = collect_episodes(actor, scenarios, spec, kl_anchor, on_progress,
                               on_batch=sides.add if sides else None)
    result = _result(records, spec.mode, scenarios, spec.rollouts, spec.episode_steps,
                     anchor is not None, spec.weighting, (spec.collision, spec.offroad))
    if sides is not None:
        result.update({"scenes": spec.scenes, "driving_side": sides.summary()})
    result.update({"skipped_without_sdc": read - len(scenarios),
                   "split": spec.split, "checkpoint": str(checkpoint),
                   "store": str(store_path), "deterministic": spec.deterministic,
                   "anchor": None if anchor is None else str(anchor)})
    if out_dir is not None:
        write_records(out_dir, records, result)
        result["out_dir"] = str(out_dir)
    return result


def _evaluated_scenes(store_path, spec: EvalSpec) -> tuple[list, int]:
    """The first `spec.limit` scenes of the split, without those lacking an SDC valid at the
    start when `spec.sdc_scenes_only` and the mode drives the SDC; -> (scenes, scenes read).
    Either-way scenes are made, not read (`spec.scenes`)."""
    if spec.scenes == "either-way":
        scenarios = either_way_scenes(spec.split, spec.limit)
        return scenarios, len(scenarios)
    scenarios = ScenarioStore(store_path).read_split(spec.split, spec.limit)
    if not scenarios:
        raise SpicedError(f"split {spec.split!r} of {store_path} is empty")
    if not (spec.sdc_scenes_only and spec.mode in SDC_MODES):
        return scenarios, len(scenarios)
    kept = [s for s in scenarios if has_valid_sdc(s)]
    if not kept:
        raise SpicedError(f"none of the {len(scenarios)} scenarios of split {spec.split!r} of "
                          f"{store_path} has an SDC valid at the start; mode {spec.mode} "
                          "drives the SDC")
    return kept, len(scenarios)


def evaluate_expert(store_path, spec: ExpertEvalSpec = DEFAULT_EXPERT_EVAL,
                    out_dir=None) -> dict:
    """Inferred-expert replay (DESIGN section 5, the paper's demonstration-quality table) as
    an evaluation: the SDC of each scene (of the first `spec.limit` of the split) valid at the start
    is driven by its inferred actions (discrete: snapped to the bins; continuous), every other
    agent replays its log, for the whole log (goals do not end the episode, as in `spiced sim
    replay`); one record per SDC episode, in the format of `evaluate_checkpoint` (scenes without
    an SDC are counted in `skipped_without_sdc`)."""
    mode, split = spec.mode, spec.split
    if out_dir is not None:
        check_out_dir(out_dir)
    read = ScenarioStore(store_path).read_split(split, spec.limit)
    scenarios = [s for s in read if has_valid_sdc(s)]
    if not scenarios:
        raise SpicedError(f"none of the {len(read)} scenarios of split {split!r} of {store_path} "
                          "has an SDC valid at the start")
    settings = SimSettings(mode="expert", expert_agents="sdc", record=True, resample=False,
                           expert_actions=mode.removeprefix("expert-"),
                           world=WorldSettings(max_controlled_per_world=1_000_000),
                           events=EventSettings(goal_done=False))
    parts = []
    for lo in range(0, len(scenarios), BATCH_SCENARIOS):
        env = VecEnv(scenarios[lo : lo + BATCH_SCENARIOS], settings)
        env.reset(0)
        while not env.step(None)[4]["episode_done"]:
            pass
        r = env.rollout()
        parts.append(batch_records(r, r.controlled & r.present[0], None, mode, 0, 0))
    records = EpisodeRecords.concat(parts)
    result = _result(records, mode, scenarios, 1, None, False, spec.weighting,
                     ("continue", "continue"))
    result.update({"skipped_without_sdc": len(read) - len(scenarios), "split": split,
                   "checkpoint": None, "store": str(store_path), "deterministic": True,
                   "anchor": None})
    if out_dir is not None:
        write_records(out_dir, records, result)
        result["out_dir"] = str(out_dir)
    return result
