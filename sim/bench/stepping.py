"""`spiced bench sim`: self-play stepping throughput with random actions and observations."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.bench.harness import Stopwatch, machine, median, peak_rss_mib, tick
from sim.core.env import SimSettings, VecEnv
from sim.data.store import ScenarioStore


def _threads() -> int:
    import numba

    return int(numba.get_num_threads())


def _threading_layer() -> str:
    import numba

    try:
        return str(numba.threading_layer())
    except ValueError:
        return "none"


def bench_sim(store_path: str | Path, agents: int = 1024, steps: int = 90, repeats: int = 3,
              split: str | None = None, max_scenarios: int | None = None, seed: int = 0,
              on_progress=None) -> dict:
    """Agent-steps/s of self-play with random discrete actions, observations every step.

    Each repeat resets (new scenarios, drawn until `agents` controlled agents) and runs `steps`
    steps, or until the episode ends; only `env.step` is timed (not drawing the actions). The
    median over repeats is reported, with the split of the time between dynamics (incl.
    co-players), events (incl. rewards) and observations.
    A warm-up episode (numba compilation or cache load) is excluded. `on_progress(done,
    repeats + 1)` is called after the warm-up and after each repeat.
    """
    store = ScenarioStore(store_path)
    ids = store.ids(split)
    scenarios = store.read(ids[:max_scenarios] if max_scenarios else ids)
    env = VecEnv(scenarios, SimSettings(mode="self-play", target_agents=agents,
                                        episode_steps=steps))
    rng = np.random.default_rng(seed)
    bins = np.asarray(env.grid.bins)
    _run(env, rng, bins, seed=seed + 1000, steps=5)
    tick(on_progress, 1, repeats + 1)
    rates, cpu_rates, splits, worlds, total = [], [], [], [], 0
    for r in range(repeats):
        count, elapsed, cpu = _run(env, rng, bins, seed=seed + r, steps=steps)
        rates.append(count / elapsed)
        cpu_rates.append(count / cpu)
        t = env.times
        spent = t.dynamics_s + t.events_s + t.observations_s
        splits.append((t.dynamics_s / spent, t.events_s / spent, t.observations_s / spent))
        worlds.append(env.world.num_worlds)
        total = env.world.num_agents
        tick(on_progress, r + 2, repeats + 1)
    split_median = [median([s[k] for s in splits]) for k in range(3)]
    return {
        "benchmark": "sim", "store": str(store_path), "mode": "self-play",
        "agents": env.num_policy_agents, "worlds": int(median(worlds)),
        "scene_agents_total": int(total), "steps": steps, "repeats": repeats,
        "obs_dim": env.obs_dim, "threads": _threads(),
        "threading_layer": _threading_layer(),
        "agent_steps_per_s": median(rates), "agent_steps_per_s_all": rates,
        # Per second of process CPU time summed over threads: the work itself, less sensitive
        # than wall time to other processes competing for the cores.
        "agent_steps_per_cpu_s": median(cpu_rates),
        "time_split": {"dynamics": split_median[0], "events": split_median[1],
                       "observations": split_median[2]},
        "peak_rss_mib": peak_rss_mib(),
        **machine(),
    }


def _run(env, rng: np.random.Generator, bins: np.ndarray, seed: int, steps: int
         ) -> tuple[int, float, float]:
    env.reset(seed)
    k = env.num_policy_agents
    actions = np.empty((k, len(bins)), np.int64)
    count, watch = 0, Stopwatch()
    for _ in range(steps):
        for d, n in enumerate(bins):
            actions[:, d] = rng.integers(0, n, k)
        # Only agents still running count as stepped (done agents cost nothing).
        count += int((~env.done[env.policy_agents]).sum())
        with watch:
            _, _, _, _, info = env.step(actions)
        if info["episode_done"]:
            break
    return count, watch.wall_s, watch.cpu_s
