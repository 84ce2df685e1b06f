"""`spiced data import`: real scenario files (WOMD TFRecords, GPUDrive / Nocturne JSON) -> store."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from spiced_cli.options import JsonFlag, Overwrite, print_json
from spiced_cli.progress import progress_bar


def import_command(
    paths: Annotated[list[str], typer.Argument(
        help="Source files, directories or glob patterns, then the output store directory.",
        metavar="SRC... OUT")],
    fmt: Annotated[str, typer.Option(
        "--format", help="Source format: auto, womd or gpudrive-json (both JSON generations).")]
    = "auto",
    min_steps: Annotated[int, typer.Option(
        "--min-steps", min=1, help="Skip scenarios with fewer steps (WOMD has 91).")] = 91,
    strict: Annotated[bool, typer.Option(
        "--strict", help="Any bad file or scenario is an error; nothing is written.")] = False,
    workers: Annotated[int, typer.Option(
        "--workers", min=1, help="Worker processes converting files.")] = 1,
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Import real scenarios into a new store; bad inputs are reported and skipped."""
    from sim.data.importer import import_scenarios
    from sim.errors import SpicedError

    if len(paths) < 2:
        raise SpicedError("give at least one source and the output store: SRC... OUT")
    *sources, out = paths
    with progress_bar("importing", quiet=json_output) as on_progress:
        summary = import_scenarios(sources, Path(out), fmt=fmt, min_steps=min_steps,
                                   strict=strict, workers=workers, overwrite=overwrite,
                                   on_progress=on_progress)
    if json_output:
        print_json(summary.to_dict())
        return
    _print_summary(summary)


def _print_summary(summary) -> None:
    for problem in summary.problems:
        print(f"skipped: {problem.message}", file=sys.stderr)
    sources = ", ".join(f"{k}: {v}" for k, v in summary.sources.items())
    skipped = ", ".join(f"{k}: {v}" for k, v in summary.skipped.items()) or "none"
    print(f"read {summary.files} file(s); wrote {summary.scenarios_written} scenario(s) "
          f"({sources}) to {summary.out} in {summary.seconds:.1f} s; "
          f"skipped {len(summary.problems)} ({skipped})")
