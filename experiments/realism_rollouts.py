"""WOSAC realism of a policy's own closed-loop rollouts, and of the log and constant-velocity
baselines, with the rollouts written as an official `SimAgentsChallengeSubmission`.

Protocol (the Waymo Open Sim Agents Challenge): steps 0..current (10) come from the log; then,
for the 80 future steps, the policy drives every sim agent (each object valid at the current
step, of any type), all at once in one joint scene, and every other object follows its log.
R rollouts (32 in the challenge) of a scene are R worlds of one batched environment, sampled
independently. No sim agent is ever removed or frozen: the challenge needs a state for every
sim agent at every step, and the metric is very sensitive to what stands there (an agent held in
place where its log ends becomes an obstacle), so agents drive on past their goals and through
collisions and off-road events, and their goal is only an observation.

Baselines: `log` is the official converter's joint scene, the logged future copied as stored
(invalid steps included) into every rollout; `constant-velocity` keeps every sim agent's velocity
and heading from the current step (`sim.realism.constant_velocity_rollouts`, without noise).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sim.data.scenario import Scenario
from sim.errors import SpicedError

BASELINES = ("log", "constant-velocity")
ALL_TYPES = (0, 1, 2, 3, 4)
SUBMISSION_FILE, RESULTS_FILE = "submission.binproto", "realism.json"


def _wosac_settings(scenario: Scenario, kl_coef: float):
    from sim.core.env import SimSettings
    from sim.core.events import EventSettings
    from sim.core.world import WorldSettings

    # goal_radius_m < 0: also control agents that start at their goal (parked cars are sim
    # agents too); no cap on controlled agents per world.
    world = WorldSettings(init_step=int(scenario.current_time_index), control="all",
                          max_controlled_per_world=1_000_000, controlled_types=ALL_TYPES,
                          goal_radius_m=-1.0)
    events = EventSettings(goal_done=False, goal_remove=False)
    future = scenario.num_steps - scenario.current_time_index - 1
    return SimSettings(mode="self-play", world=world, events=events, episode_steps=future,
                       record=True, resample=False, kl_coef=kl_coef)


def policy_rollouts(actor, scenario: Scenario, n_rollouts: int = 32,
                    seed: int = 0) -> dict[str, np.ndarray]:
    """x, y, z (m), heading (rad) float32 [R, A, F] of `actor` driving every sim agent of the
    scene (module docstring). Rows of agents that are not sim agents hold their log."""
    from sim.core.env import ROLE_POLICY, VecEnv

    env = VecEnv([scenario] * n_rollouts, _wosac_settings(scenario, actor.kl_coef))
    obs = env.reset(seed)
    actor.start(env.num_policy_agents, seed)
    done = False
    while not done:
        obs, _, _, _, info = env.step(actor.act(obs))
        done = info["episode_done"]
    r, a, c = env.rollout(), scenario.num_agents, scenario.current_time_index
    policy = (env.role == ROLE_POLICY).reshape(n_rollouts, a)
    sim = scenario.valid[:, c]
    if not (policy == sim[None]).all():
        raise SpicedError(f"scenario {scenario.scenario_id!r}: the policy does not drive exactly "
                          "the sim agents")
    out = log_rollouts(scenario, n_rollouts)
    for name in ("x", "y", "heading"):
        sim_values = getattr(r, name)[1:].T.reshape(n_rollouts, a, -1)
        out[name] = np.where(policy[..., None], sim_values, out[name]).astype(np.float32)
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


def scene_rollouts(policy: str, actor, scenario: Scenario, n_rollouts: int,
                   seed: int) -> dict[str, np.ndarray]:
    """Rollouts of one scene for `policy` ('log', 'constant-velocity' or a checkpoint whose
    loaded `actor` is given)."""
    from sim.realism import constant_velocity_rollouts

    if policy == "log":
        return log_rollouts(scenario, n_rollouts)
    if policy == "constant-velocity":
        return constant_velocity_rollouts(scenario, n_rollouts)
    arrays = policy_rollouts(actor, scenario, n_rollouts, seed)
    _z_from_current(scenario, arrays)
    return arrays


def realism_of_policy(policy: str, scenarios_path, n_rollouts: int = 32, config: str = "2025",
                      out_dir=None, seed: int = 0, limit: int | None = None,
                      deterministic: bool = False, threads: int | None = 1,
                      scenario_ids=None, on_progress=None,
                      skip_without_targets: bool = False) -> dict:
    """Roll `policy` out on the scenes of a WOMD TFRecord or store (the first `limit`), score
    them with the WOSAC metric; -> {'config', 'policy', 'rollouts', 'scenes': [per-scene
    results], 'mean': pooled over scenes, 'seconds': {'rollouts', 'metric'}}. With `out_dir`,
    also writes submission.binproto (the rollouts) and realism.json (this result) there.
    `scenario_ids` restricts the scenes to those ids (e.g. one split of a store);
    `on_progress(done, total)` is called after each scene. `skip_without_targets` leaves out
    the scenes with no SDC and no tracks_to_predict (old GPUDrive/Nocturne JSON), which the
    metric cannot score, and counts them in 'skipped_without_targets'; without it such a scene
    is refused."""
    from experiments.eval_records import check_out_dir
    from experiments.evaluate import load_actor, set_torch_threads
    from sim.realism import SceneMaps, aggregate_results, get_config, realism_metrics
    from sim.realism.metric import evaluated_agent_indices
    from sim.realism.submission import load_scenarios, scenario_rollouts

    if n_rollouts < 1:
        raise SpicedError(f"--rollouts must be >= 1, got {n_rollouts}")
    if out_dir is not None:
        check_out_dir(out_dir)
    cfg = get_config(config)
    set_torch_threads(threads)
    actor = None if policy in BASELINES else load_actor(policy, deterministic)
    scenes = list(load_scenarios(scenarios_path, scenario_ids).values())[:limit]
    if not scenes:
        raise SpicedError(f"{scenarios_path} holds no scenario")
    read = len(scenes)
    if skip_without_targets:
        scenes = [s for s in scenes if evaluated_agent_indices(s).size > 0]
        if not scenes:
            raise SpicedError(f"none of the {read} scenes of {scenarios_path} has an SDC or "
                              "tracks_to_predict to score")
    results, protos, seconds = [], [], {"rollouts": 0.0, "metric": 0.0}
    for k, scene in enumerate(scenes):
        t0 = time.perf_counter()
        arrays = scene_rollouts(policy, actor, scene, n_rollouts, seed + k)
        t1 = time.perf_counter()
        results.append(realism_metrics(scene, **arrays, config=cfg, maps=SceneMaps(scene)))
        seconds["rollouts"] += t1 - t0
        seconds["metric"] += time.perf_counter() - t1
        if out_dir is not None:
            protos.append(scenario_rollouts(scene, **arrays))
        if on_progress:
            on_progress(k + 1, len(scenes))
    result = {"config": config, "policy": str(policy), "rollouts": n_rollouts,
              "scenes": [r.to_dict() for r in results], "mean": aggregate_results(results),
              "seconds": seconds, "skipped_without_targets": read - len(scenes)}
    if out_dir is not None:
        _write_outputs(Path(out_dir), protos, result, str(policy))
    return result


def _write_outputs(out_dir: Path, protos, result: dict, policy: str) -> None:
    import json

    from sim.files import atomic_path
    from sim.realism.submission import write_submission

    out_dir.mkdir(exist_ok=True)
    write_submission(out_dir / SUBMISSION_FILE, protos, method_name=f"spiced-{Path(policy).stem}",
                     description="spiced closed-loop rollouts (spiced eval realism --policy)")
    with atomic_path(out_dir / RESULTS_FILE) as tmp:
        tmp.write_text(json.dumps(result, indent=2))
