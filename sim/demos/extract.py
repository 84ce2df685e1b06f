"""Human-demonstration extraction: logged trajectories -> (observation, action) pairs.

For each chosen agent (the SDC of each scenario, or every fully valid moving vehicle):
  1. infer its actions from the log by inverse dynamics (continuous, clipped to the bounds, and
     snapped to the nearest bin), for every step t with t and t+1 valid;
  2. *teleport* every agent of the scene along its logged states and record the simulator's own
     observation of the demonstrator at each such step t.
Teleporting (rather than replaying the discretised actions) keeps observation and action in
agreement and stops discretisation error from accumulating. The observation at step t is exactly
what `sim.core.env.VecEnv` returns for that agent when an episode starts at step t (the test
checks).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from sim.core.dynamics import ActionGrid, default_grid, infer_log_actions
from sim.core.events import Events, EventSettings, box_radius, world_events
from sim.core.observe import LAYOUT, Observer
from sim.core.world import World, WorldSettings, build_world
from sim.data.scenario import DT_S, AgentType, Scenario
from sim.data.store import ScenarioStore
from sim.demos.store import (
    Demonstrations,
    DemosError,
    budget_order,
    scenarios_for_minutes,
    write_demos,
)

DemoAgents = Literal["sdc", "vehicles"]
# A vehicle counts as moving when its logged path is at least this long.
MIN_MOVING_PATH_M = 2.0
BATCH_SCENARIOS = 32


@dataclass(frozen=True)
class DemoSettings:
    """How demonstrations are extracted."""

    agents: DemoAgents = "sdc"
    grid: ActionGrid | None = None
    events: EventSettings = EventSettings()
    kl_coef: float = 0.0

    def resolved_grid(self) -> ActionGrid:
        return self.grid or default_grid("delta_local")

    def conditioning(self) -> dict[str, float]:
        """The reward-conditioning values written into the demonstrations' observations."""
        e = self.events
        return {"kl_coef": self.kl_coef, "collision_weight": e.collision_weight,
                "offroad_weight": e.offroad_weight, "goal_weight": e.goal_weight}


def demonstrators(s: Scenario, agents: DemoAgents) -> np.ndarray:
    """Agent indices of `s` that give demonstrations (empty when the scene has none)."""
    if agents == "sdc":
        return np.array([s.sdc_index] if s.sdc_index >= 0 else [], np.int64)
    full = s.valid.all(axis=1) & (s.agent_type == AgentType.VEHICLE)
    path = np.hypot(np.diff(s.x, axis=1), np.diff(s.y, axis=1)).sum(axis=1)
    return np.flatnonzero(full & (path >= MIN_MOVING_PATH_M)).astype(np.int64)


def budget_size(minutes: float | None, n_scenarios: int | None) -> int:
    """Scenarios in a budget given in minutes of driving or directly as a count."""
    if (minutes is None) == (n_scenarios is None):
        raise DemosError("give exactly one budget: minutes or a number of scenarios")
    if n_scenarios is not None and n_scenarios < 1:
        raise DemosError(f"a budget must be at least one scenario, got {n_scenarios}")
    return scenarios_for_minutes(minutes) if minutes is not None else int(n_scenarios)


def _first_scenes_reaching(part: Demonstrations, ids: list[str],
                           rows_needed: int) -> tuple[Demonstrations, list[str]]:
    """The rows of the first scenes (in `ids` order) whose rows together reach `rows_needed`
    (whole scenes, so a smaller budget's scenes are a prefix of a larger one's)."""
    per_scene = np.array([np.count_nonzero(part.scenario_id == sid) for sid in ids])
    reached = np.flatnonzero(np.cumsum(per_scene) >= rows_needed)
    keep = ids[: reached[0] + 1] if reached.size else ids
    return part.select(np.isin(part.scenario_id, np.array(keep, dtype=object))), keep


def extract_batch(scenarios: Sequence[Scenario], settings: DemoSettings) -> Demonstrations:
    """Demonstrations of one batch of scenarios (teleported along their logs)."""
    picks = [demonstrators(s, settings.agents) for s in scenarios]
    world = build_world(scenarios, WorldSettings(control="none"))
    agents = np.concatenate([world.agent_start[w] + p for w, p in enumerate(picks)])
    if agents.size == 0:
        return _empty(settings)
    grid = settings.resolved_grid()
    continuous, discrete, ok = infer_log_actions(
        world.log_x[agents], world.log_y[agents], world.log_heading[agents],
        world.log_vx[agents], world.log_vy[agents], world.log_valid[agents], "delta_local", grid)
    obs = _teleported_observations(world, agents, ok, settings)
    rows_a, rows_t = np.nonzero(ok)
    scenario_of = np.array(world.scenario_ids, dtype=object)[world.world_of[agents]]
    return Demonstrations(
        obs=obs, action=discrete[rows_a, rows_t].astype(np.int16),
        action_continuous=continuous[rows_a, rows_t].astype(np.float32),
        scenario_id=scenario_of[rows_a], agent=world.local_index[agents][rows_a].astype(np.int32),
        step=rows_t.astype(np.int32))


def _teleported_observations(world: World, agents: np.ndarray, ok: np.ndarray,
                             settings: DemoSettings) -> np.ndarray:
    """Observations [rows, D] of `agents` at every ok step, in (agent, step) row order."""
    n, e = world.num_agents, settings.events
    observer = Observer(agents)
    events = Events.zeros(n)
    radius = box_radius(world.box_length, world.box_width)
    offroad_check = np.isin(world.agent_type, e.offroad_types)
    weights = [np.full(n, v) for v in (settings.kl_coef, e.collision_weight, e.offroad_weight,
                                       e.goal_weight)]
    out = np.zeros((int(ok.sum()), LAYOUT.dim), np.float32)
    row_of = np.full(ok.shape, -1, np.int64)
    row_of[ok] = np.arange(out.shape[0])
    for t in range(ok.shape[1]):
        here = ok[:, t]
        if not here.any():
            continue
        world.set_from_log(t)
        world_events(world, agents, events, e, radius, offroad_check)
        frame = observer(world, here, events.collision, *weights)
        out[row_of[here, t]] = frame[here]
    return out


def _empty(settings: DemoSettings) -> Demonstrations:
    dims = settings.resolved_grid().dims
    return Demonstrations(np.zeros((0, LAYOUT.dim), np.float32), np.zeros((0, dims), np.int16),
                          np.zeros((0, dims), np.float32), np.zeros(0, object),
                          np.zeros(0, np.int32), np.zeros(0, np.int32))


def concatenate(parts: Iterable[Demonstrations]) -> Demonstrations:
    parts = list(parts)
    return Demonstrations(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                            ("obs", "action", "action_continuous", "scenario_id", "agent",
                             "step")))


def extract(scenarios: Sequence[Scenario], settings: DemoSettings) -> Demonstrations:
    """Demonstrations of many scenarios, extracted in batches."""
    parts = [extract_batch(scenarios[i : i + BATCH_SCENARIOS], settings)
             for i in range(0, len(scenarios), BATCH_SCENARIOS)]
    return concatenate(parts) if parts else _empty(settings)


def extract_from_store(store_path, out, *, minutes: float | None = None,
                       n_scenarios: int | None = None, split: str = "train",
                       agents: DemoAgents = "sdc", overwrite: bool = False,
                       settings: DemoSettings | None = None,
                       on_progress: Callable[[int, int], None] | None = None) -> dict:
    """Extract a budget of demonstrations from a store's split and write them; -> manifest.

    Scenarios are visited in the nested `budget_order`; those without a demonstrator (no SDC)
    are skipped, so the 10-minute set is always inside the 30-minute set. `on_progress(done,
    total)` is called after each batch with the scenarios extracted and the budget (at most
    the split's size).
    """
    from pathlib import Path


    settings = settings or DemoSettings(agents=agents)
    out = Path(out)
    if out.exists() and not overwrite:
        raise DemosError(f"{out} already exists (use --overwrite to replace it)")
    store = ScenarioStore(store_path)
    wanted = budget_size(minutes, n_scenarios)
    # One SDC trajectory is one scene's ~9 s, so an SDC budget in minutes is a scene count; a
    # vehicle scene holds many trajectories, so a vehicle budget in minutes counts driving rows.
    wanted_rows = (math.ceil(round(minutes * 60.0 / DT_S, 6))
                   if minutes is not None and settings.agents == "vehicles" else None)
    chosen, parts, skipped, rows = [], [], 0, 0
    order = budget_order(store.ids(split))
    for start in range(0, len(order), BATCH_SCENARIOS):
        batch = store.read(order[start : start + BATCH_SCENARIOS])
        usable = [s for s in batch if demonstrators(s, settings.agents).size]
        skipped += len(batch) - len(usable)
        usable = usable[: wanted - len(chosen)] if wanted_rows is None else usable
        if usable:
            part = extract_batch(usable, settings)
            ids = [s.scenario_id for s in usable]
            if wanted_rows is not None:
                part, ids = _first_scenes_reaching(part, ids, wanted_rows - rows)
            parts.append(part)
            chosen += ids
            rows += len(part)
        if on_progress:
            if wanted_rows is None:
                on_progress(len(chosen), min(wanted, len(order) - skipped))
            else:
                on_progress(min(rows, wanted_rows), wanted_rows)
        if len(chosen) >= wanted if wanted_rows is None else rows >= wanted_rows:
            break
    if not chosen:
        raise DemosError(f"no scenario of split {split!r} of {store_path} has a demonstrator "
                         f"({settings.agents})")
    demos = concatenate(parts)
    grid = settings.resolved_grid()
    manifest = {
        "budget": {"minutes": minutes,
                   "scenarios": wanted if wanted_rows is None else None},
        "scenarios_used": len(chosen),
        "budget_met": len(chosen) >= wanted if wanted_rows is None else rows >= wanted_rows,
        "minutes_covered": round(len(demos) * DT_S / 60.0, 3),
        "source_store": str(Path(store_path).resolve()), "split": split,
        "agents": settings.agents, "skipped_without_demonstrator": skipped,
        "obs_layout": LAYOUT.describe(),
        "action_grid": {"low": list(grid.low), "high": list(grid.high),
                        "bins": list(grid.bins)},
        "conditioning": settings.conditioning(),
        "scenario_ids": chosen,
    }
    return write_demos(demos, out, manifest, overwrite=overwrite)
