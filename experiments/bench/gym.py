"""`spiced bench gym`: the Gymnasium vector env's stepping cost against the training env it wraps.

The training env and the adapter (copying observations, the default, and `copy=False`) run the
same self-play worlds (the adapter with `shared_worlds`, the training env's own set-up; same
store, seeds and actions, so the same trajectories) in lock-step: each step of the repeat steps
all three, in an order that rotates from step to step, so a change in machine load reaches them
alike. Only `step` is timed; agent-steps count the slots live before each step, as `bench sim`
counts agents still running. `cost_ratio` = the training env's agent-steps/s over the adapter's
(1.0: free; the issue's target is <= 1.15), from wall time and from CPU time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.interop.gym_vector import SpicedVectorEnv
from experiments.training.envs import TrainingEnv
from sim.bench.harness import Stopwatch, machine, median, peak_rss_mib, tick
from sim.core.env import SimSettings
from sim.data.store import ScenarioStore

NAMES = ("native", "adapter", "adapter_no_copy")


def _live(name: str, env, result) -> np.ndarray:
    return ~env.done if name == "native" else result[4]["live"]


def _repeat(envs: dict, actions: np.ndarray, seed: int) -> dict[str, tuple[int, float, float]]:
    training_seed = int(np.random.default_rng(seed).integers(2**31))
    live = {}
    for name, env in envs.items():
        # The adapter's reset(seed=s) seeds the training env with the first draw of rng(s).
        if name == "native":
            env.reset(training_seed)
            live[name] = ~env.done
        else:
            live[name] = env.reset(seed=seed)[1]["live"]
    counts = dict.fromkeys(envs, 0)
    watches = {name: Stopwatch() for name in envs}
    for k, a in enumerate(actions):
        for name in NAMES[k % 3:] + NAMES[:k % 3]:
            counts[name] += int(live[name].sum())
            with watches[name]:
                result = envs[name].step(a)
            live[name] = _live(name, envs[name], result)
    return {name: (counts[name], watches[name].wall_s, watches[name].cpu_s) for name in envs}


def bench_gym(store_path: str | Path, agents: int = 1024, steps: int = 90, repeats: int = 3,
              phases: int = 1, max_scenarios: int | None = None, seed: int = 0,
              on_progress=None) -> dict:
    """Agent-steps/s of `TrainingEnv.step` and `SpicedVectorEnv.step` (module docstring)."""
    store = ScenarioStore(store_path)
    ids = store.ids()
    scenarios = store.read(ids[:max_scenarios] if max_scenarios else ids)
    settings = SimSettings(mode="self-play")
    envs = {"native": TrainingEnv(scenarios, settings, agents, phases),
            "adapter": SpicedVectorEnv(scenarios, agents, settings, phases, shared_worlds=True),
            "adapter_no_copy": SpicedVectorEnv(scenarios, agents, settings, phases, copy=False,
                                               shared_worlds=True)}
    bins = np.asarray(envs["native"].env.grid.bins)
    rng = np.random.default_rng(seed)

    def draw(n: int) -> np.ndarray:
        return np.stack([rng.integers(0, b, (n, agents)) for b in bins], axis=-1)

    _repeat(envs, draw(5), seed)  # warm-up: numba compilation or cache load
    tick(on_progress, 1, repeats + 1)
    rates = {name: [] for name in envs}
    cpu_rates = {name: [] for name in envs}
    for r in range(repeats):
        for name, (count, wall, cpu) in _repeat(envs, draw(steps), seed + r).items():
            rates[name].append(count / wall)
            cpu_rates[name].append(count / cpu)
        tick(on_progress, r + 2, repeats + 1)
    out = {"benchmark": "gym", "store": str(store_path), "mode": "self-play", "agents": agents,
           "phases": phases, "steps": steps, "repeats": repeats}
    for name in envs:
        out[f"{name}_agent_steps_per_s"] = median(rates[name])
        out[f"{name}_agent_steps_per_s_all"] = rates[name]
    for name in ("adapter", "adapter_no_copy"):
        suffix = "" if name == "adapter" else "_no_copy"
        out[f"cost_ratio{suffix}"] = median(rates["native"]) / median(rates[name])
        out[f"cost_ratio{suffix}_cpu"] = median(cpu_rates["native"]) / median(cpu_rates[name])
    return out | {"peak_rss_mib": peak_rss_mib(), **machine()}
