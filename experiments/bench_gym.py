"""`spiced bench gym`: the Gymnasium vector env's stepping cost against the training env it wraps.

Both run the same self-play worlds (same store, seeds and actions, so the same trajectories),
interleaved repeat by repeat with the order alternating, so a change in machine load reaches
both alike. Only `step` is timed; agent-steps count the slots live before each step, as
`bench sim` counts agents still running. `cost_ratio` = native agent-steps/s over the adapter's
(1.0: free; the issue's target is <= 1.15), from wall time and from CPU time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.bench.harness import Stopwatch, machine, median, peak_rss_mib, tick


def _native_run(env, actions: np.ndarray, seed: int) -> tuple[int, float, float]:
    env.reset(seed)
    count, watch = 0, Stopwatch()
    for a in actions:
        count += int((~env.done).sum())
        with watch:
            env.step(a)
    return count, watch.wall_s, watch.cpu_s


def _adapter_run(env, actions: np.ndarray, seed: int) -> tuple[int, float, float]:
    _, infos = env.reset(seed=seed)
    live = infos["live"]
    count, watch = 0, Stopwatch()
    for a in actions:
        count += int(live.sum())
        with watch:
            infos = env.step(a)[4]
        live = infos["live"]
    return count, watch.wall_s, watch.cpu_s


def bench_gym(store_path: str | Path, agents: int = 1024, steps: int = 90, repeats: int = 3,
              phases: int = 1, max_scenarios: int | None = None, seed: int = 0,
              on_progress=None) -> dict:
    """Agent-steps/s of `TrainingEnv.step` and `SpicedVectorEnv.step` (module docstring)."""
    from experiments.envs import TrainingEnv
    from experiments.gym_vector import SpicedVectorEnv
    from sim.core.env import SimSettings
    from sim.data.store import ScenarioStore

    store = ScenarioStore(store_path)
    ids = store.ids()
    scenarios = store.read(ids[:max_scenarios] if max_scenarios else ids)
    settings = SimSettings(mode="self-play")
    native = TrainingEnv(scenarios, settings, agents, phases)
    adapter = SpicedVectorEnv(scenarios, agents, settings, phases)
    bins = np.asarray(native.env.grid.bins)
    rng = np.random.default_rng(seed)

    def draw(n: int) -> np.ndarray:
        return np.stack([rng.integers(0, b, (n, agents)) for b in bins], axis=-1)

    # Warm-up: numba compilation or cache load, for both.
    warm = draw(5)
    _native_run(native, warm, seed)
    _adapter_run(adapter, warm, int(np.random.default_rng(seed).integers(2**31)))
    tick(on_progress, 1, repeats + 1)
    rates = {"native": [], "adapter": []}
    cpu_rates = {"native": [], "adapter": []}
    for r in range(repeats):
        actions = draw(steps)
        # The adapter's reset(seed=s) seeds the training env with the first draw of rng(s).
        runs = {"native": lambda a=actions, s=seed + r: _native_run(
                    native, a, int(np.random.default_rng(s).integers(2**31))),
                "adapter": lambda a=actions, s=seed + r: _adapter_run(adapter, a, s)}
        for name in (("native", "adapter") if r % 2 == 0 else ("adapter", "native")):
            count, wall, cpu = runs[name]()
            rates[name].append(count / wall)
            cpu_rates[name].append(count / cpu)
        tick(on_progress, r + 2, repeats + 1)
    native_rate, adapter_rate = median(rates["native"]), median(rates["adapter"])
    return {
        "benchmark": "gym", "store": str(store_path), "mode": "self-play", "agents": agents,
        "phases": phases, "steps": steps, "repeats": repeats,
        "native_agent_steps_per_s": native_rate, "adapter_agent_steps_per_s": adapter_rate,
        "native_agent_steps_per_s_all": rates["native"],
        "adapter_agent_steps_per_s_all": rates["adapter"],
        "cost_ratio": native_rate / adapter_rate,
        "cost_ratio_cpu": median(cpu_rates["native"]) / median(cpu_rates["adapter"]),
        "peak_rss_mib": peak_rss_mib(), **machine(),
    }
