"""`spiced bench ...`: throughput benchmarks with JSON output (medians of several repeats)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spiced_cli.bench_import import bench_import_command
from spiced_cli.bench_realism import bench_realism_command
from spiced_cli.bench_train import bench_train_command
from spiced_cli.options import JsonFlag, print_json
from spiced_cli.progress import progress_bar
from spiced_cli.sim_cmd import bench_sim_cmd

bench_app = typer.Typer(help="Benchmarks (JSON output with --json; memory in MiB).",
                        no_args_is_help=True)


@bench_app.command("generate")
def bench_generate(
    n: Annotated[int, typer.Option(
        "--n", min=1, help="Scenarios to generate per repeat.")] = 200,
    repeats: Annotated[int, typer.Option("--repeats", min=1, help="Timed repeats.")] = 5,
    json_output: JsonFlag = False,
) -> None:
    """Procedural generator throughput (scenarios/s on one core), median over repeats."""
    from sim.bench.generator import bench_generator

    with progress_bar("warm-up, then repeats", quiet=json_output,
                      total=repeats + 1) as on_progress:
        result = bench_generator(n=n, repeats=repeats, on_progress=on_progress)
    if json_output:
        print_json(result)
    else:
        print(f"generator: {result['scenarios_per_s_median']:.1f} scenarios/s "
              f"(median of {repeats} x {n})")


@bench_app.command("digest")
def bench_digest(
    store: Annotated[Path, typer.Argument(help="Scenario store to digest.")],
    repeats: Annotated[int, typer.Option("--repeats", min=1, help="Timed repeats.")] = 3,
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


bench_app.command("import")(bench_import_command)
bench_app.command("sim")(bench_sim_cmd)
bench_app.command("realism")(bench_realism_command)
bench_app.command("train")(bench_train_command)
