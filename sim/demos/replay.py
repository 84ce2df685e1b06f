"""Replay reports: scenarios replayed on their logs or on their inferred expert actions.

Pooled and per-scenario events and displacement of the replay: the paper's table of how well
inferred expert actions reproduce the logs (DESIGN section 5), behind `spiced sim replay`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

from sim.core.env import SimSettings, VecEnv
from sim.core.events import EventSettings
from sim.core.metrics import Rollout, episode_metrics
from sim.core.world import WorldSettings
from sim.data.scenario import Scenario

ReplayMode = Literal["log", "expert-discrete", "expert-continuous"]
ReplayAgents = Literal["sdc", "vehicles", "all"]
_REPORTED = ("collision", "offroad", "at_fault_collision", "goal_reached", "route_progress",
             "ade", "lateral_deviation", "longitudinal_deviation")


def replay_report(scenarios: Sequence[Scenario], mode: ReplayMode = "expert-discrete",
                  agents: ReplayAgents | None = None, box_scale: float = 1.0,
                  batch_scenarios: int = 64, on_progress=None) -> dict:
    """Replay scenarios on their logs or their inferred expert actions; pooled and per-scenario
    events and displacement (the paper's inferred-expert-action table).

    agents: who is evaluated (expert mode: also who the expert drives); default the SDC for the
    expert modes and every agent for log replay. Agents count when present at the start step.
    `on_progress(done, total)` counts replayed scenarios, after each batch.
    """
    agents = agents or ("all" if mode == "log" else "sdc")
    world = WorldSettings(box_scale=box_scale, max_controlled_per_world=1_000_000)
    # Whole logs are replayed: the goal is recorded but does not end an agent's episode.
    events = EventSettings(goal_done=False)
    if mode == "log":
        settings = SimSettings(mode="log-replay", record=True, world=world, events=events)
    else:
        settings = SimSettings(mode="expert", expert_agents=agents, record=True, world=world,
                               expert_actions=mode.removeprefix("expert-"), events=events)
    values: dict[str, list[np.ndarray]] = {name: [] for name in _REPORTED}
    valid: dict[str, list[np.ndarray]] = {name: [] for name in _REPORTED}
    per_scenario = []
    for lo in range(0, len(scenarios), batch_scenarios):
        rollout = _replay_batch(scenarios[lo:lo + batch_scenarios], settings)
        metrics = episode_metrics(rollout, list(_REPORTED))
        chosen = _evaluated(rollout, mode, agents)
        for name in _REPORTED:
            v, ok = metrics[name]
            values[name].append(v[chosen])
            valid[name].append(ok[chosen])
        per_scenario += _per_scenario(rollout, metrics, chosen)
        if on_progress is not None:
            on_progress(min(lo + batch_scenarios, len(scenarios)), len(scenarios))
    pooled_values = {}
    for name in _REPORTED:
        v, ok = np.concatenate(values[name]), np.concatenate(valid[name])
        pooled_values[name] = float(v[ok].mean()) if ok.any() else None
    count = int(np.concatenate(valid["collision"]).sum())
    return {
        "mode": mode, "agents_evaluated": agents, "box_scale": box_scale,
        "scenarios": len(scenarios), "agents": count,
        "collision_rate": pooled_values["collision"], "offroad_rate": pooled_values["offroad"],
        "at_fault_collision_rate": pooled_values["at_fault_collision"],
        "goal_rate": pooled_values["goal_reached"],
        "route_progress": pooled_values["route_progress"], "ade": pooled_values["ade"],
        "lateral_deviation": pooled_values["lateral_deviation"],
        "longitudinal_deviation": pooled_values["longitudinal_deviation"],
        "per_scenario": per_scenario,
    }


def _replay_batch(scenarios: Sequence[Scenario], settings: SimSettings) -> Rollout:
    env = VecEnv(scenarios, settings)
    env.reset(0)
    while not env.step(None)[4]["episode_done"]:
        pass
    return env.rollout()


def _evaluated(r: Rollout, mode: str, agents: str) -> np.ndarray:
    if mode != "log":
        return r.controlled & r.present[0]
    chosen = r.present[0].copy()
    if agents == "sdc":
        chosen &= r.is_sdc
    elif agents == "vehicles":
        chosen &= r.agent_type == 1
    return chosen


def _per_scenario(r: Rollout, metrics: dict, chosen: np.ndarray) -> list[dict]:
    out = []
    for w, scenario_id in enumerate(r.scenario_ids):
        sel = chosen & (r.world_of == w)
        row = {"scenario_id": scenario_id, "agents": int(sel.sum())}
        for name, key in (("collision", "collision_rate"), ("offroad", "offroad_rate"),
                          ("ade", "ade")):
            v, ok = metrics[name]
            keep = sel & ok
            row[key] = float(v[keep].mean()) if keep.any() else None
        out.append(row)
    return out
