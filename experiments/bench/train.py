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

`steps_per_s` counts active transitions (what is learned), `slot_steps_per_s` every slot-step
of the rollout, `live_fraction` their ratio (`minibatch_live_fraction`: the live share of the
update's minibatches). With `anchor` the trainer adds the KL term (lambda `kl_coef`, default
the paper's 0.075) on a `kl_sample` share of each minibatch; with `policy` the rollouts are
those of a trained PPO checkpoint (whose live share is higher than a fresh policy's).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from experiments.pipeline.limits import TOTAL_STEPS_MAX
from experiments.pipeline.specs import ppo_preset
from experiments.training import ppo
from experiments.training.bc import load_anchor
from experiments.training.policy import ObsSlices, parameter_count
from experiments.training.ppo_state import load_ppo_checkpoint
from experiments.training.rl_run import make_training_env, training_scenarios
from sim.bench.harness import Stopwatch, machine, median, tick
from sim.core.observe import LAYOUT

PHASES = ("env_s", "rollout_forward_s", "rollout_other_s", "update_s")


@dataclass(frozen=True)
class TrainerOptions:
    """What the timed trainer runs beyond the preset (see the module docstring)."""

    anchor: Path | None = None        # BC checkpoint: add the KL term
    kl_sample: float | None = None    # the anchor's share of each minibatch (None: preset's)
    policy: Path | None = None        # PPO checkpoint whose weights drive the rollouts
    kl_coef: float = 0.075            # lambda when anchored
    world_restarts: bool = True       # stream worlds through the slots (training/envs.py)


def bench_train(store, preset: str = "cpu", agents: int = 1024, repeats: int = 3,
                warmup: int = 1, minibatch: int = 4096, threads: int | None = None,
                seed: int = 0, on_progress=None,
                trainer: TrainerOptions | None = None) -> dict:
    """The benchmark's JSON-ready result; `on_progress(done, total)` counts the updates
    (warm-up ones first) and the network-alone repeats."""
    import torch


    options = trainer or TrainerOptions()
    anchor, policy = options.anchor, options.policy
    trained = _trained_policy(policy)
    overrides = {"kl_coef": options.kl_coef if anchor is not None else 0.0,
                 "world_restarts": options.world_restarts}
    if options.kl_sample is not None:
        overrides["kl_sample_fraction"] = options.kl_sample
    if trained is not None:
        overrides["network"] = trained.spec["network"]
    spec = ppo_preset(preset, num_agents=agents, minibatch_size=minibatch,
                      total_steps=TOTAL_STEPS_MAX,
                      device="cpu", seed=seed, torch_threads=threads, **overrides)
    threads = spec.torch_threads or os.cpu_count()
    torch.set_num_threads(threads)
    anchor_net = None if anchor is None else load_anchor(anchor).eval().requires_grad_(False)
    env = make_training_env(training_scenarios(store, None), spec)
    slices = ObsSlices.from_layout(LAYOUT)
    bins = env.env.grid.bins
    state = ppo._initial_state(env, spec, slices, bins, torch.device("cpu"))
    if trained is not None:
        state.policy.load_state_dict(trained.state_dict)
    buf = ppo.RolloutBuffer.allocate(spec.horizon, agents, slices.obs_dim, len(bins), "cpu")
    generator = torch.Generator().manual_seed(seed)
    rows = []
    for i in range(warmup + repeats):
        before = state.global_step
        with Stopwatch() as watch:
            row = ppo._one_update(env, state, anchor_net, buf, spec, generator)
        row["steps"] = state.global_step - before
        row["cpu_s"] = watch.cpu_s
        if i >= warmup:
            rows.append(row)
        tick(on_progress, i + 1, warmup + 2 * repeats)
    net = []
    for r in range(repeats):
        net.append(network_alone(state, buf, spec, generator, rows[-1]["steps"], anchor_net))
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
        "anchor": None if anchor is None else str(anchor),
        "kl_coef": spec.kl_coef,
        "kl_sample_fraction": spec.kl_sample_fraction,
        "policy": None if policy is None else str(policy),
        "world_restarts": spec.world_restarts,
        "steps_per_update_median": median([r["steps"] for r in rows]),
        "steps_per_s": steps_per_s,
        "slot_steps_per_s": median([r["slot_steps_per_s"] for r in rows]),
        "live_fraction": median([r["live_fraction"] for r in rows]),
        "minibatch_live_fraction": median([r["minibatch_live_fraction"] for r in rows]),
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


def _trained_policy(path):
    if path is None:
        return None

    return load_ppo_checkpoint(path)


def network_alone(state, buf, spec, generator, steps: int, anchor=None) -> tuple[float, float]:
    """Steps per wall second and per CPU second of the rollout's forward passes (on the live
    rows, as the trainer runs them) plus the update on `buf`, without the env."""
    import torch


    policy = state.policy
    with Stopwatch() as watch:
        with torch.inference_mode():
            h, c = (t.clone() for t in state.lstm_state)
            for t in range(buf.obs.shape[0]):
                rows = (buf.active[t] > 0).nonzero().squeeze(1)
                policy.step(buf.obs[t].index_select(0, rows),
                            (h.index_select(0, rows), c.index_select(0, rows)),
                            buf.starts[t].index_select(0, rows))
        initial = (state.lstm_state[0].clone(), state.lstm_state[1].clone())
        ppo.update_policy(state, anchor, buf, initial, spec, generator)
    return steps / watch.wall_s, steps / watch.cpu_s
