"""`spiced bench train`: end-to-end PPO throughput on a store, and the network's own limit.

One timed repeat is one PPO update (a rollout of `horizon` steps of `agents` slots, then the
minibatch update), preceded by untimed warm-up updates (numba compilation, allocator warm-up).
After the end-to-end repeats, the same network is timed alone on the last rollout's real
observations with the same shapes: `horizon` forward steps on [agents, D] (as in the rollout)
plus the update's forward + backward + optimiser steps on the same minibatches. Both rates
count the same steps (the rollout's active agent transitions), so

    steps_per_s / net_limit_steps_per_s

is the share of time the trainer spends in the network; the rest is the simulator, action
sampling, buffer copies and bookkeeping. Medians over repeats (the CPU is shared: noisy).
"""

from __future__ import annotations

import os

from sim.bench.harness import Stopwatch, machine, median, tick

PHASES = ("env_s", "rollout_forward_s", "rollout_other_s", "update_s")


def bench_train(store, preset: str = "cpu", agents: int = 1024, repeats: int = 3,
                warmup: int = 1, minibatch: int = 4096, threads: int | None = None,
                seed: int = 0, on_progress=None) -> dict:
    """The benchmark's JSON-ready result; `on_progress(done, total)` counts the updates
    (warm-up ones first) and the network-alone repeats."""
    import torch

    from experiments import ppo
    from experiments.policy import ObsSlices, parameter_count
    from experiments.rl_run import make_training_env, training_scenarios
    from experiments.specs import ppo_preset
    from sim.core.observe import LAYOUT

    spec = ppo_preset(preset, num_agents=agents, minibatch_size=minibatch, total_steps=10**15,
                      device="cpu", seed=seed, torch_threads=threads)
    threads = spec.torch_threads or os.cpu_count()
    torch.set_num_threads(threads)
    env = make_training_env(training_scenarios(store, None), spec)
    slices = ObsSlices.from_layout(LAYOUT)
    bins = env.env.grid.bins
    state = ppo._initial_state(env, spec, slices, bins, torch.device("cpu"))
    buf = ppo.Rollout.allocate(spec.horizon, agents, slices.obs_dim, len(bins), "cpu")
    generator = torch.Generator().manual_seed(seed)
    rows = []
    for i in range(warmup + repeats):
        before = state.global_step
        with Stopwatch() as watch:
            row = ppo._one_update(env, state, None, buf, spec, generator)
        row["steps"] = state.global_step - before
        row["cpu_s"] = watch.cpu_s
        if i >= warmup:
            rows.append(row)
        tick(on_progress, i + 1, warmup + 2 * repeats)
    net = []
    for r in range(repeats):
        net.append(network_alone(state, buf, spec, generator, rows[-1]["steps"]))
        tick(on_progress, warmup + repeats + r + 1, warmup + 2 * repeats)
    steps_per_s = median([r["steps_per_s"] for r in rows])
    net_limit = median([rate for rate, _ in net])
    split = {k: median([r[k] for r in rows]) for k in PHASES}
    total = sum(split.values())
    return {
        "benchmark": "train",
        "preset": preset,
        "network": spec.network,
        "params": parameter_count(state.policy),
        "agents": agents,
        "horizon": spec.horizon,
        "minibatch_size": spec.minibatch_size,
        "torch_threads": threads,
        "repeats": repeats,
        "steps_per_update_median": median([r["steps"] for r in rows]),
        "steps_per_s": steps_per_s,
        "net_limit_steps_per_s": net_limit,
        "ratio_to_net_limit": steps_per_s / net_limit,
        "seconds_per_update": split,
        "time_share": {k: v / total for k, v in split.items()},
        "env_steps_per_s": median([r["steps"] / r["env_s"] for r in rows]),
        # Per second of this process's CPU time (all its threads): the rate a core gives when
        # other jobs share the machine and wall-clock rates fall with their load.
        "steps_per_cpu_s": median([r["steps"] / r["cpu_s"] for r in rows]),
        "net_limit_steps_per_cpu_s": median([rate for _, rate in net]),
        "steps_per_s_all": [r["steps_per_s"] for r in rows],
        "net_limit_steps_per_s_all": [rate for rate, _ in net],
        **machine(),
    }


def network_alone(state, buf, spec, generator, steps: int) -> tuple[float, float]:
    """Steps per wall second and per CPU second of the rollout's forward passes plus the
    update on `buf`, without the env."""
    import torch

    from experiments import ppo

    policy = state.policy
    with Stopwatch() as watch:
        with torch.inference_mode():
            h, c = (t.clone() for t in state.lstm_state)
            for t in range(buf.obs.shape[0]):
                _, _, (h, c) = policy.step(buf.obs[t], (h, c), buf.starts[t])
        initial = (state.lstm_state[0].clone(), state.lstm_state[1].clone())
        ppo.update_policy(state, None, buf, initial, spec, generator)
    return steps / watch.wall_s, steps / watch.cpu_s
