"""`spiced bench ...`: throughput benchmarks with JSON output (medians of several repeats)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from experiments.pipeline import limits
from spiced_cli.bench_import import bench_import_command
from spiced_cli.bench_realism import bench_realism_command
from spiced_cli.bench_train import bench_train_command
from spiced_cli.options import (
    JsonFlag,
    LimitOpt,
    StorePath,
    count_option,
    print_json,
    require_exists,
)
from spiced_cli.progress import progress_bar
from spiced_cli.sim_cmd import bench_sim_cmd

bench_app = typer.Typer(help="Benchmarks (JSON output with --json; memory in MiB).",
                        no_args_is_help=True)


@bench_app.command("generate")
def bench_generate(
    n: Annotated[int, count_option(
        "--n", "Scenarios to generate per repeat.")] = 200,
    repeats: Annotated[int, count_option("--repeats", "Timed repeats.")] = 5,
    workers: Annotated[int, count_option(
        "--workers", "Worker processes generating scenes (1: this process).",
        high=limits.THREADS_MAX)] = 1,
    json_output: JsonFlag = False,
) -> None:
    """Procedural generator throughput (scenarios/s, wall clock, with one process or
    --workers), median over repeats."""
    from sim.bench.generator import bench_generator

    with progress_bar("warm-up, then repeats", quiet=json_output,
                      total=repeats + 1) as on_progress:
        result = bench_generator(n=n, repeats=repeats, on_progress=on_progress,
                                 workers=workers)
    if json_output:
        print_json(result)
    else:
        print(f"generator: {result['scenarios_per_s_median']:.1f} scenarios/s with "
              f"{workers} worker(s) (median of {repeats} x {n})")


@bench_app.command("digest")
def bench_digest(
    store: Annotated[Path, typer.Argument(help="Scenario store to digest.")],
    repeats: Annotated[int, count_option("--repeats", "Timed repeats.")] = 3,
    json_output: JsonFlag = False,
) -> None:
    """Seconds to compute a store's content digest (every row group read and hashed), median
    over repeats after a warm-up."""
    from sim.bench.digest import bench_digest as run

    with progress_bar("warm-up, then repeats", quiet=json_output,
                      total=repeats + 1) as on_progress:
        result = run(store, repeats=repeats, on_progress=on_progress)
    if json_output:
        print_json(result)
    else:
        print(f"content digest of {result['scenarios']:,} scenarios: "
              f"{result['seconds_median']:.2f} s (median of {repeats}; "
              f"{result['cpu_seconds_median']:.2f} CPU s)")


@bench_app.command("gym")
def bench_gym_cmd(
    store: StorePath,
    agents: Annotated[int, count_option("--agents", "Agent slots (num_envs).",
                                        high=limits.AGENTS_MAX)] = 1024,
    steps: Annotated[int, count_option("--steps", "Steps per repeat.",
                                       high=limits.EPISODE_STEPS_MAX)] = 90,
    repeats: Annotated[int, count_option("--repeats", "Timed repeats.")] = 3,
    phases: Annotated[int, count_option("--phases", "Episode phases of the training env.")] = 1,
    limit: LimitOpt = None,
    json_output: JsonFlag = False,
) -> None:
    """Gymnasium vector env against the training env it wraps: agent-steps/s and cost ratio."""
    from experiments.bench.gym import bench_gym

    require_exists(store, "store")
    with progress_bar("warm-up, then repeats", quiet=json_output,
                      total=repeats + 1) as on_progress:
        result = bench_gym(store, agents=agents, steps=steps, repeats=repeats, phases=phases,
                           max_scenarios=limit, on_progress=on_progress)
    if json_output:
        print_json(result)
        return
    print(f"gym: native {result['native_agent_steps_per_s']:,.0f}, adapter "
          f"{result['adapter_agent_steps_per_s']:,.0f} agent-steps/s; cost ratio "
          f"{result['cost_ratio']:.3f} (CPU time {result['cost_ratio_cpu']:.3f}; copy=False "
          f"{result['cost_ratio_no_copy']:.3f})")


bench_app.command("import")(bench_import_command)
bench_app.command("sim")(bench_sim_cmd)
bench_app.command("realism")(bench_realism_command)
bench_app.command("train")(bench_train_command)
