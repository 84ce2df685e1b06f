"""WOSAC realism of a policy's own closed-loop rollouts, and of the log and constant-velocity
baselines, with the rollouts written as an official `SimAgentsChallengeSubmission`.

Rollouts (the Waymo Open Sim Agents Challenge's frame): steps 0..current (10) come from the log;
then, for the 80 future steps, the policy drives the sim agents (each object valid at the
current step), all at once in one joint scene, and every other object follows its log. R
rollouts (32 in the challenge) of a scene are R worlds of one batched environment, sampled
independently. The challenge needs a state for every sim agent at every step; no agent is ever
removed, and collisions and off-road events change nothing. What happens at goals is the
protocol (`--protocol`; the paper names the challenge and no protocol):

  stop-at-goal (default; PufferDrive's WOSAC evaluation stops an agent at its goal)
        an agent within `GOAL_RADIUS_M` (2 m) of its goal holds its position and heading from
        then on; an agent that starts within it is parked and holds its current (step-10) state
        for all 80 steps. In training the policy never drove an agent that starts at its goal and
        was taken out at its goal, so this is the closest to what it learnt.
  drive-on
        agents drive on past their goals for all 80 steps (a stage record naming no
        protocol was scored this way).

Pedestrians and cyclists (`--pedestrians-cyclists`): driven by the policy like every sim agent,
or moved at constant velocity from the current step (no future information), for a policy
trained on vehicles only; the README's realism table measures both.

Baselines: `log` is the official converter's joint scene, the logged future copied as stored
(invalid steps included) into every rollout; `constant-velocity` keeps every sim agent's velocity
and heading from the current step (`sim.realism.constant_velocity_rollouts`, without noise).
Under stop-at-goal both hold each sim agent from the first future step within the goal radius
(`hold_at_goal`), the same rule the simulator applies to the policy.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from experiments.evaluation.eval_records import check_out_dir
from experiments.evaluation.evaluate import load_actor
from experiments.pipeline.directories import REALISM_RESULTS, SUBMISSION
from experiments.pipeline.specs import RealismSpec
from experiments.pipeline.vocabulary import (
    PEDESTRIAN_CYCLIST_DRIVERS,
    REALISM_BASELINES,
    REALISM_PROTOCOLS,
    PedestrianCyclistDriver,
    RealismProtocol,
)
from sim.core.env import ROLE_POLICY, SimSettings, VecEnv
from sim.core.events import EventSettings
from sim.core.world import WorldSettings
from sim.data.scenario import Scenario
from sim.data.store import ScenarioStore
from sim.errors import SpicedError
from sim.files import atomic_path, made_directory
from sim.realism import (
    SceneMaps,
    aggregate_results,
    constant_velocity_rollouts,
    get_config,
    realism_metrics,
)
from sim.realism.metric import evaluated_agent_indices
from sim.realism.submission import load_scenarios, scenario_rollouts, write_submission

BASELINES = REALISM_BASELINES
ALL_TYPES = (0, 1, 2, 3, 4)
VULNERABLE_TYPES = (2, 3)  # pedestrians, cyclists
DEFAULT_PROTOCOL: RealismProtocol = "stop-at-goal"
DEFAULT_PEDESTRIAN_CYCLIST_DRIVER: PedestrianCyclistDriver = "policy"
GOAL_RADIUS_M = 2.0
DEFAULT_REALISM = RealismSpec()  # the challenge's: 32 rollouts of every scene, config 2025


def check_protocol(protocol: str, pedestrians_cyclists: str) -> None:
    """Refuse an unknown protocol or driver of pedestrians and cyclists."""
    if protocol not in REALISM_PROTOCOLS:
        raise SpicedError(f"--protocol must be one of {', '.join(REALISM_PROTOCOLS)}, got "
                          f"{protocol!r}")
    if pedestrians_cyclists not in PEDESTRIAN_CYCLIST_DRIVERS:
        raise SpicedError("--pedestrians-cyclists must be one of "
                          f"{', '.join(PEDESTRIAN_CYCLIST_DRIVERS)}, got {pedestrians_cyclists!r}")


def _wosac_settings(scenario: Scenario, kl_coef: float, protocol: str, types: tuple[int, ...]):
    # goal_radius_m < 0: also control agents that start at their goal (parked cars are sim
    # agents too; stop-at-goal parks them after reset); no cap on controlled agents per world.
    world = WorldSettings(init_step=int(scenario.current_time_index), control="all",
                          max_controlled_per_world=1_000_000, controlled_types=types,
                          goal_radius_m=-1.0)
    # Done at the goal but never removed: the agent stands there, as the submission needs.
    events = EventSettings(goal_done=protocol == "stop-at-goal", goal_remove=False,
                           goal_radius_m=GOAL_RADIUS_M)
    future = scenario.num_steps - scenario.current_time_index - 1
    return SimSettings(mode="self-play", world=world, events=events, episode_steps=future,
                       record=True, resample=False, kl_coef=kl_coef)


def _constant_velocity_future(scenario: Scenario, agents: np.ndarray) -> Scenario:
    """`scenario` whose `agents` follow, after the current step, a log that keeps their current
    velocity and heading (so the simulator replays no future information for them)."""
    c = scenario.current_time_index
    line = constant_velocity_rollouts(scenario, 1)
    arrays = {name: getattr(scenario, name).copy() for name in ("x", "y", "heading", "vx", "vy",
                                                                "valid")}
    for name in ("x", "y", "heading"):
        arrays[name][agents, c + 1:] = line[name][0, agents]
    for name in ("vx", "vy"):
        arrays[name][agents, c + 1:] = getattr(scenario, name)[agents, c, None]
    arrays["valid"][agents, c + 1:] = True
    return dataclasses.replace(scenario, **arrays)


def policy_rollouts(actor, scenario: Scenario, n_rollouts: int = 32, seed: int = 0,
                    protocol: str = DEFAULT_PROTOCOL,
                    pedestrians_cyclists: str = DEFAULT_PEDESTRIAN_CYCLIST_DRIVER
                    ) -> dict[str, np.ndarray]:
    """x, y, z (m), heading (rad) float32 [R, A, F] of `actor` driving the sim agents of the
    scene under `protocol` (module docstring). Rows of agents that are not sim agents hold
    their log; pedestrians and cyclists move at constant velocity where
    `pedestrians_cyclists` says so."""
    check_protocol(protocol, pedestrians_cyclists)
    a, c = scenario.num_agents, scenario.current_time_index
    sim = scenario.valid[:, c]
    types, driven = ALL_TYPES, sim
    if pedestrians_cyclists == "constant-velocity":
        types = tuple(t for t in ALL_TYPES if t not in VULNERABLE_TYPES)
        vulnerable = sim & np.isin(scenario.agent_type, VULNERABLE_TYPES)
        scenario = _constant_velocity_future(scenario, np.flatnonzero(vulnerable))
        driven = sim & ~vulnerable
    env = VecEnv([scenario] * n_rollouts, _wosac_settings(scenario, actor.kl_coef, protocol,
                                                          types))
    obs = env.reset(seed)
    if protocol == "stop-at-goal":
        policy_agents = env.policy_agents
        env.hold(policy_agents[env.events.goal_reached[policy_agents]])
    actor.start(env.num_policy_agents, seed)
    done = env.num_policy_agents == 0 or bool(env.done[env.policy_agents].all())
    while not done:
        obs, _, _, _, info = env.step(actor.act(obs))
        done = info["episode_done"]
    while env.t < env.episode_steps:  # every agent parked from the start: the clock runs on
        obs, *_ = env.step(np.zeros((env.num_policy_agents, env.grid.dims), np.int64))
    r = env.rollout()
    policy = (env.role == ROLE_POLICY).reshape(n_rollouts, a)
    if not (policy == driven[None]).all():
        raise SpicedError(f"scenario {scenario.scenario_id!r}: the policy does not drive exactly "
                          "the sim agents")
    out = log_rollouts(scenario, n_rollouts)
    for name in ("x", "y", "heading"):
        sim_values = getattr(r, name)[1:].T.reshape(n_rollouts, a, -1)
        out[name] = np.where(sim[None, :, None], sim_values, out[name]).astype(np.float32)
    return out


def hold_at_goal(scenario: Scenario, arrays: dict[str, np.ndarray],
                 radius_m: float = GOAL_RADIUS_M) -> dict[str, np.ndarray]:
    """Stop-at-goal applied to given rollouts (the baselines): each sim agent holds its state
    from the first future step within `radius_m` of its goal; one that starts within it holds
    its current state throughout. [R, A, F] arrays in, new arrays out."""
    c = scenario.current_time_index
    sim = scenario.valid[:, c]
    current = {name: getattr(scenario, name)[:, c] for name in ("x", "y", "z", "heading")}
    gx, gy = scenario.goal[:, 0], scenario.goal[:, 1]
    # Index 0: the current state, then the F future steps.
    track = {name: np.concatenate([np.broadcast_to(current[name][None, :, None],
                                                   arrays[name].shape[:2] + (1,)),
                                   arrays[name]], axis=2) for name in arrays}
    near = np.hypot(track["x"] - gx[None, :, None], track["y"] - gy[None, :, None]) <= radius_m
    near &= sim[None, :, None]
    first = np.where(near.any(axis=2), np.argmax(near, axis=2), track["x"].shape[2])
    steps = np.arange(track["x"].shape[2])
    held = steps[None, None, :] >= first[..., None]
    source = np.where(held, first[..., None], steps[None, None, :])
    source = np.minimum(source, track["x"].shape[2] - 1)
    out = {}
    for name, values in track.items():
        out[name] = np.take_along_axis(values, source, axis=2)[..., 1:].astype(np.float32)
    return out


def log_rollouts(scenario: Scenario, n_rollouts: int = 32) -> dict[str, np.ndarray]:
    """The logged future as stored, invalid steps included, in every rollout [R, A, F]."""
    c = scenario.current_time_index
    return {name: np.broadcast_to(getattr(scenario, name)[:, c + 1:],
                                  (n_rollouts, scenario.num_agents, scenario.num_steps - c - 1)
                                  ).astype(np.float32) for name in ("x", "y", "z", "heading")}


def _z_from_current(scenario: Scenario, arrays: dict[str, np.ndarray]) -> None:
    # The policy drives in 2-D: sim agents keep their height at the current step.
    c = scenario.current_time_index
    sim = scenario.valid[:, c]
    arrays["z"] = arrays["z"].copy()
    arrays["z"][:, sim] = scenario.z[sim, c, None]


def scene_rollouts(policy: str, actor, scenario: Scenario, n_rollouts: int, seed: int,
                   protocol: str = DEFAULT_PROTOCOL,
                   pedestrians_cyclists: str = DEFAULT_PEDESTRIAN_CYCLIST_DRIVER
                   ) -> dict[str, np.ndarray]:
    """Rollouts of one scene for `policy` ('log', 'constant-velocity' or a checkpoint whose
    loaded `actor` is given) under `protocol`."""
    check_protocol(protocol, pedestrians_cyclists)
    if policy in BASELINES:
        arrays = (log_rollouts(scenario, n_rollouts) if policy == "log"
                  else constant_velocity_rollouts(scenario, n_rollouts))
        return hold_at_goal(scenario, arrays) if protocol == "stop-at-goal" else arrays
    arrays = policy_rollouts(actor, scenario, n_rollouts, seed, protocol, pedestrians_cyclists)
    _z_from_current(scenario, arrays)
    return arrays


def realism_of_policy(policy: str, scenarios_path, spec: RealismSpec = DEFAULT_REALISM,
                      out_dir=None, on_progress: Callable[[int, int], None] | None = None
                      ) -> dict:
    """Roll `policy` out on the scenes of a WOMD TFRecord or store that `spec` names, as it
    says, and score them with the WOSAC metric; -> {'config', 'policy', 'rollouts', 'scenes':
    [per-scene results], 'mean': pooled over scenes, 'seconds': {'rollouts', 'metric'}}. With
    `out_dir`, also writes submission.binproto (the rollouts) and realism.json (this result)
    there. `on_progress(done, total)` is called after each scene. The result names the protocol
    and who moves pedestrians and cyclists, and counts the scenes whose SDC is a stand-in ego
    (`stand_in_sdc_scenes`). Torch runs with the threads the caller set (`set_torch_threads`)."""
    # torch, for a checkpoint policy only: the baselines and the rollout code run without it.

    if out_dir is not None:
        check_out_dir(out_dir)
    cfg = get_config(spec.config)
    actor = None if policy in BASELINES else load_actor(policy, spec.deterministic)
    scenes, read = _realism_scenes(scenarios_path, spec)
    results, protos, seconds = [], [], {"rollouts": 0.0, "metric": 0.0}
    for k, scene in enumerate(scenes):
        t0 = time.perf_counter()
        arrays = scene_rollouts(policy, actor, scene, spec.rollouts, spec.seed + k,
                                spec.protocol, spec.pedestrians_cyclists)
        t1 = time.perf_counter()
        results.append(realism_metrics(scene, **arrays, config=cfg, maps=SceneMaps(scene)))
        seconds["rollouts"] += t1 - t0
        seconds["metric"] += time.perf_counter() - t1
        if out_dir is not None:
            protos.append(scenario_rollouts(scene, **arrays))
        if on_progress:
            on_progress(k + 1, len(scenes))
    result = {"config": spec.config, "policy": str(policy), "rollouts": spec.rollouts,
              "protocol": spec.protocol, "pedestrians_cyclists": spec.pedestrians_cyclists,
              "stand_in_sdc_scenes": sum(s.sdc_source == "stand-in" for s in scenes),
              "scenes": [r.to_dict() for r in results], "mean": aggregate_results(results),
              "seconds": seconds, "skipped_without_targets": read - len(scenes)}
    if out_dir is not None:
        _write_outputs(Path(out_dir), protos, result, str(policy))
    return result


def _realism_scenes(scenarios_path, spec: RealismSpec) -> tuple[list[Scenario], int]:
    """The scenes `spec` names (its split of a store, the first `limit`), without those the
    metric cannot score when `spec.skip_without_targets`; -> (scenes, scenes read)."""
    ids = None
    if spec.split is not None:
        if not Path(scenarios_path).is_dir():
            raise SpicedError(f"{scenarios_path}: a split ({spec.split}) names scenes of a "
                              "scenario store, not of a TFRecord file")
        ids = ScenarioStore(scenarios_path).ids(spec.split)[: spec.limit]
    scenes = list(load_scenarios(scenarios_path, ids).values())[: spec.limit]
    if not scenes:
        raise SpicedError(f"{scenarios_path} holds no scenario")
    if not spec.skip_without_targets:
        return scenes, len(scenes)
    kept = [s for s in scenes if evaluated_agent_indices(s).size > 0]
    if not kept:
        raise SpicedError(f"none of the {len(scenes)} scenes of {scenarios_path} has an SDC or "
                          "tracks_to_predict to score")
    return kept, len(scenes)


def _write_outputs(out_dir: Path, protos, result: dict, policy: str) -> None:
    """submission.binproto, then realism.json; a failed write (a full disk) leaves no empty
    folder that a retry would refuse."""
    with made_directory(out_dir):
        write_submission(out_dir / SUBMISSION, protos,
                         method_name=f"spiced-{Path(policy).stem}",
                         description="spiced closed-loop rollouts (spiced eval realism --policy)")
        with atomic_path(out_dir / REALISM_RESULTS) as tmp:
            tmp.write_text(json.dumps(result, indent=2))
