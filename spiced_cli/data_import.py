"""`spiced data import`: real scenario files (WOMD TFRecords, GPUDrive / Nocturne JSON) -> store."""

from __future__ import annotations

import glob
import sys
from pathlib import Path
from typing import Annotated, Literal

import typer

from experiments.pipeline import limits
from sim.data.store_places import refuse_overlapping_output
from sim.errors import SpicedError
from spiced_cli.options import (
    JsonFlag,
    Overwrite,
    check_store_output,
    count_option,
    plural,
    print_json,
)
from spiced_cli.progress import progress_bar, status

SourceFormat = Literal["auto", "womd", "gpudrive-json"]
FORMAT_HELP = "Source format (auto: by file name, then content; gpudrive-json: both generations)."


def import_command(
    paths: Annotated[list[str], typer.Argument(
        help="Source files, directories or glob patterns, then the output store directory "
             "(a new one, or an existing store with --overwrite).",
        metavar="SRC... OUT")],
    fmt: Annotated[SourceFormat, typer.Option("--format", help=FORMAT_HELP)] = "auto",
    min_steps: Annotated[int, count_option(
        "--min-steps", "Skip scenarios with fewer steps (WOMD has 91).")] = 91,
    strict: Annotated[bool, typer.Option(
        "--strict", metavar="",
        help="Any bad file or scenario is an error; nothing is written.")] = False,
    workers: Annotated[int, count_option(
        "--workers", "Worker processes converting files.", high=limits.THREADS_MAX)] = 1,
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Import real scenarios into a new store; bad inputs are reported and skipped."""
    if len(paths) < 2:
        raise SpicedError("give at least one source and the output store: SRC... OUT")
    *sources, out = paths
    _check_out_name(out)
    from sim.data.importer import find_sources, import_scenarios
    refuse_overlapping_output(out, sources, "OUT")

    with status("finding sources", quiet=json_output):
        files = [f for f in find_sources(sources) if Path(out).resolve() not in f.parents]
    check_store_output(Path(out), overwrite=overwrite, flag="OUT", inputs=files)
    with progress_bar("importing", quiet=json_output, total=len(files)) as on_progress:
        summary = import_scenarios(sources, Path(out), fmt=fmt, min_steps=min_steps,
                                   strict=strict, workers=workers, overwrite=overwrite,
                                   on_progress=on_progress)
    if json_output:
        print_json(summary.to_dict())
        return
    _print_summary(summary)


def _check_out_name(out: str) -> None:
    """OUT is a store directory: a pattern or a source-like file name there is most likely a
    forgotten OUT (the last source taken for the output)."""
    if glob.has_magic(out):
        raise SpicedError(f"OUT {out} is a pattern; the output store directory comes last: "
                          f"SRC... OUT")
    name = Path(out).name
    if name.endswith(".json") or ".tfrecord" in name:
        raise SpicedError(f"OUT {out} looks like a source file, not a store directory; the "
                          f"output store comes last: SRC... OUT")


def _print_summary(summary) -> None:
    for problem in summary.problems:
        print(f"skipped: {problem.message}", file=sys.stderr)
    sources = ", ".join(f"{k}: {v}" for k, v in summary.sources.items())
    skipped = ", ".join(f"{k}: {v}" for k, v in summary.skipped.items()) or "none"
    print(f"wrote {plural(summary.scenarios_written, 'scenario')} ({sources}) to {summary.out}")
    print(f"  read {plural(summary.files, 'file')} in {summary.seconds:.1f} s; skipped "
          f"{len(summary.problems)} ({skipped})")
