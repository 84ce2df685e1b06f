"""`spiced demos extract`: SDC (or vehicle) demonstrations of a store for the BC anchor."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from experiments.pipeline import limits
from experiments.pipeline.vocabulary import DemoAgents
from sim.data.store_places import refuse_overlapping_output
from sim.errors import SpicedError
from spiced_cli.options import (
    JsonFlag,
    Overwrite,
    SplitName,
    StorePath,
    check_output,
    count_option,
    plural,
    print_json,
    renamed_flag,
    require_exists,
)
from spiced_cli.progress import progress_bar

demos_app = typer.Typer(help="Human demonstrations: extract SDC trajectories for BC.",
                        no_args_is_help=True)


@demos_app.command("extract")
def extract(
    store: StorePath,
    out: Annotated[Path, typer.Argument(help="Output demonstration set (directory).")],
    minutes: Annotated[float | None, typer.Option(
        "--minutes", min=0.0, max=limits.MINUTES_MAX,
        help="Budget in minutes of human driving (10, 30, 180, 1800 ...).")] = None,
    limit: Annotated[int | None, count_option(
        "--limit", "Budget as a number of scenarios instead of minutes: the first N with a "
                   "demonstrator, in the nested budget order (so a smaller set is inside a "
                   "larger one).")] = None,
    scenarios: Annotated[int | None, count_option("--scenarios", None, hidden=True)] = None,
    split: Annotated[SplitName, typer.Option("--split", help="Split of the store to use.")]
    = "train",
    agents: Annotated[DemoAgents, typer.Option(
        "--agents", help="sdc: one trajectory per scene; vehicles: every fully valid "
                         "moving vehicle.")] = "sdc",
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Infer actions by inverse dynamics and record teleported observations (Parquet)."""
    limit = renamed_flag(limit, scenarios, "--limit", "--scenarios")
    if minutes is not None and not minutes > 0:
        raise SpicedError(f"--minutes: a budget must be a positive number of minutes, got "
                          f"{minutes}")
    if (minutes is None) == (limit is None):
        raise SpicedError("give exactly one budget: --minutes M or --limit N")
    require_exists(store, "store")
    refuse_overlapping_output(out, [store], "OUT")
    check_output(out, overwrite=overwrite, flag="OUT", inputs=[store])
    with progress_bar("extracting scenarios", json_output) as update:
        from sim.demos.extract import extract_from_store

        manifest = extract_from_store(store, out, minutes=minutes, n_scenarios=limit,
                                      split=split, agents=agents, overwrite=overwrite,
                                      on_progress=update)
    summary = {k: manifest[k] for k in ("rows", "scenarios_used", "budget", "budget_met",
                                        "minutes_covered", "skipped_without_demonstrator")}
    if json_output:
        print_json(summary)
        return
    note = "" if manifest["budget_met"] else " (the split has fewer scenarios than the budget)"
    print(f"wrote {out}: {plural(manifest['rows'], 'row')} from "
          f"{plural(manifest['scenarios_used'], 'scenario')}, "
          f"{manifest['minutes_covered']:.1f} min of driving{note}")
