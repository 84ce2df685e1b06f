"""One episode of one scenario for a video: a policy checkpoint in a mode, or the log."""

from __future__ import annotations

import numpy as np

from experiments.evaluation.evaluate import (
    check_evaluable,
    load_actor,
    rollout_batch,
    set_torch_threads,
)
from experiments.pipeline.specs import EvalSpec, build_spec
from sim.core.env import SimSettings, VecEnv
from sim.core.events import EventSettings
from sim.errors import SpicedError


def video_episode(policy: str, scenario, mode: str = "self-play", seed: int = 0,
                  episode_steps: int | None = None, deterministic: bool = False,
                  threads: int | None = 1):
    """-> (sim.core.metrics.Rollout, policy-driven agents bool [N]) of one episode of `scenario`:
    `policy` a BC or PPO checkpoint ('random': uniform bins) driving in `mode`, or 'log'
    (every agent replayed; no policy agent)."""
    if policy == "log":
        return _log_episode(scenario, episode_steps)
    check_evaluable([scenario], mode, 1)
    set_torch_threads(threads)
    # Videos show what happens after a collision (the box stays, outlined red), so agents drive
    # on through events instead of evaluation's default removal.
    spec = build_spec(EvalSpec, {"mode": mode, "episode_steps": episode_steps,
                                 "collision": "continue", "offroad": "continue"})
    out = rollout_batch(load_actor(policy, deterministic), [scenario], spec, seed)
    return out.rollout, out.policy


def _log_episode(scenario, episode_steps: int | None):
    # The whole log is shown: reaching the goal does not take an agent out of the picture.
    env = VecEnv([scenario], SimSettings(mode="log-replay", record=True, resample=False,
                                         episode_steps=episode_steps,
                                         events=EventSettings(goal_done=False)))
    env.reset(0)
    while not env.step(None)[4]["episode_done"]:
        pass
    r = env.rollout()
    if r.x.shape[1] != scenario.num_agents:
        raise SpicedError("log replay changed the agent count")
    return r, np.zeros(scenario.num_agents, bool)
