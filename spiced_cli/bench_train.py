"""`spiced bench train`: PPO steps/s end to end, the network's own limit and the time split."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from experiments.pipeline import limits
from spiced_cli.options import JsonFlag, PresetName, count_option, print_json, require_exists
from spiced_cli.progress import progress_bar


def bench_train_command(
    store: Annotated[Path, typer.Argument(help="Scenario store (its training split is used).")],
    preset: Annotated[PresetName, typer.Option(
        "--preset", help="PPO preset whose network and horizon are timed.")] = "cpu",
    agents: Annotated[int, count_option("--agents", "Controlled agents per step.",
                                        high=limits.AGENTS_MAX)] = 1024,
    repeats: Annotated[int, count_option("--repeats", "Timed PPO updates (medians).")] = 3,
    minibatch: Annotated[int, count_option("--minibatch", "Transitions per minibatch.")] = 4096,
    threads: Annotated[int | None, count_option(
        "--threads", "Torch CPU threads (default: the preset's).",
        high=limits.THREADS_MAX)] = None,
    anchor: Annotated[Path | None, typer.Option(
        "--anchor", help="BC checkpoint: time the anchored trainer (lambda 0.075).")] = None,
    kl_sample: Annotated[float | None, typer.Option(
        "--kl-sample", min=0.0, max=1.0, clamp=False,
        help="Share of each minibatch the anchor sees (default: the preset's).")] = None,
    policy: Annotated[Path | None, typer.Option(
        "--policy", help="PPO checkpoint whose weights drive the rollouts (a trained policy "
                         "keeps more slots live than a fresh one).")] = None,
    world_restarts: Annotated[bool, typer.Option(
        "--world-restarts/--no-world-restarts", metavar="",
        help="Stream worlds through the slots (default), or idle finished slots until the "
             "group's next episode (lock-step worlds).")] = True,
    json_output: JsonFlag = False,
) -> None:
    """Self-play PPO throughput (agent steps/s) and steps/s of the network alone."""
    from experiments.bench.train import TrainerOptions, bench_train

    require_exists(store, "store")
    for path, flag in ((anchor, "anchor"), (policy, "policy")):
        if path is not None:
            require_exists(path, flag)
    with progress_bar("updates, then network alone", quiet=json_output,
                      total=1 + 2 * repeats) as on_progress:
        result = bench_train(store, preset=preset, agents=agents, repeats=repeats,
                             minibatch=minibatch, threads=threads, on_progress=on_progress,
                             trainer=TrainerOptions(anchor=anchor, kl_sample=kl_sample,
                                                    policy=policy,
                                                    world_restarts=world_restarts))
    if json_output:
        print_json(result)
        return
    split = "  ".join(f"{k.removesuffix('_s')} {v:.0%}" for k, v in result["time_share"].items())
    print(f"train ({preset}, {result['params']:,} params, {agents} agents, "
          f"{result['torch_threads']} thread(s)): {result['steps_per_s']:,.0f} steps/s "
          f"({result['live_fraction']:.0%} of {result['slot_steps_per_s']:,.0f} slot-steps/s "
          "live)")
    print(f"  network alone {result['net_limit_steps_per_s']:,.0f} steps/s "
          f"(ratio {result['ratio_to_net_limit']:.2f}); time: {split}")
