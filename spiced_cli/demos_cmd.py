"""`spiced demos extract`: SDC (or vehicle) demonstrations of a store for the BC anchor."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spiced_cli.options import JsonFlag, Overwrite, StorePath, print_json

demos_app = typer.Typer(help="Human demonstrations: extract SDC trajectories for BC.",
                        no_args_is_help=True)


@demos_app.command("extract")
def extract(
    store: StorePath,
    out: Annotated[Path, typer.Argument(help="Output demonstration set (directory).")],
    minutes: Annotated[float | None, typer.Option(
        "--minutes", help="Budget in minutes of human driving (10, 30, 180, 1800 ...).")] = None,
    scenarios: Annotated[int | None, typer.Option(
        "--scenarios", help="Budget as a number of scenarios instead of minutes.")] = None,
    split: Annotated[str, typer.Option("--split", help="train, val or test.")] = "train",
    agents: Annotated[str, typer.Option(
        "--agents", help="sdc (one trajectory per scene) or vehicles (every fully valid "
        "moving vehicle).")] = "sdc",
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Infer actions by inverse dynamics and record teleported observations (Parquet)."""
    from sim.demos.extract import extract_from_store
    from sim.demos.store import DemosError

    if agents not in ("sdc", "vehicles"):
        raise DemosError(f"--agents must be sdc or vehicles, got {agents!r}")
    manifest = extract_from_store(store, out, minutes=minutes, n_scenarios=scenarios,
                                  split=split, agents=agents, overwrite=overwrite)
    summary = {k: manifest[k] for k in ("rows", "scenarios_used", "budget", "budget_met",
                                        "minutes_covered", "skipped_without_demonstrator")}
    if json_output:
        print_json(summary)
        return
    note = "" if manifest["budget_met"] else " (the split has fewer scenarios than the budget)"
    print(f"wrote {out}: {manifest['rows']} rows from {manifest['scenarios_used']} scenarios, "
          f"{manifest['minutes_covered']:.1f} min of driving{note}")
