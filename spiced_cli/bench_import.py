"""`spiced bench import`: end-to-end import throughput of real scenario files (JSON output)."""

from __future__ import annotations

from typing import Annotated

import typer

from experiments.pipeline import limits
from spiced_cli.data_import import FORMAT_HELP, SourceFormat
from spiced_cli.options import JsonFlag, count_option, print_json
from spiced_cli.progress import progress_bar


def bench_import_command(
    sources: Annotated[list[str], typer.Argument(help="Source files, directories or globs.")],
    fmt: Annotated[SourceFormat, typer.Option("--format", help=FORMAT_HELP)] = "auto",
    min_steps: Annotated[int, count_option(
        "--min-steps", "Skip scenarios with fewer steps (WOMD has 91).")] = 91,
    workers: Annotated[int, count_option(
        "--workers", "Worker processes converting files.", high=limits.THREADS_MAX)] = 1,
    repeats: Annotated[int, count_option("--repeats", "Timed repeats.")] = 3,
    json_output: JsonFlag = False,
) -> None:
    """Scenarios/s of `spiced data import` (into a temporary store) and peak memory (MiB)."""
    from sim.bench.importing import bench_import

    with progress_bar("warm-up, then repeats", quiet=json_output,
                      total=repeats + 1) as on_progress:
        result = bench_import(sources, fmt=fmt, min_steps=min_steps, workers=workers,
                              repeats=repeats, on_progress=on_progress)
    if json_output:
        print_json(result)
        return
    print(f"import: {result['scenarios_per_s_median']:.1f} scenarios/s with {workers} worker(s) "
          f"({result['scenarios_per_s_per_worker']:.1f} per worker, "
          f"{result['scenarios_per_cpu_s_median']:.1f} per CPU-second; median of {repeats} x "
          f"{result['scenarios_per_repeat']})")
    print(f"  peak RSS {result['peak_rss_mib']:.0f} MiB, largest worker "
          f"{result['peak_worker_rss_mib']:.0f} MiB")
