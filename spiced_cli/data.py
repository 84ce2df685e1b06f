"""`spiced data ...`: generate, inspect and render scenario stores."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spiced_cli.data_import import import_command
from spiced_cli.options import JsonFlag, Overwrite, Seed, StorePath, print_json

data_app = typer.Typer(help="Scenario stores: generate, import, inspect, render.",
                       no_args_is_help=True)


@data_app.command("generate")
def generate(
    out: Annotated[Path, typer.Argument(help="Output store directory (must not exist).")],
    n: Annotated[int, typer.Option("--n", min=1, help="Number of scenarios.")] = 100,
    seed: Seed = 0,
    family: Annotated[list[str] | None, typer.Option(
        "--family", help="Scene family (repeatable); default: all families.")] = None,
    traffic_side: Annotated[str, typer.Option(
        "--traffic-side", help="Driving convention of the generated traffic: right or left.")]
    = "right",
    overwrite: Overwrite = False,
) -> None:
    """Generate procedural scenarios (with rule-based human-like drivers) into a new store."""
    from sim.generator import generate_store

    manifest = generate_store(out, n=n, seed=seed, families=family, traffic_side=traffic_side,
                              overwrite=overwrite)
    c = manifest["counts"]
    print(f"wrote {c['scenarios']} scenarios ({c['agents']} agents) to {out}")


@data_app.command("info")
def info(store: StorePath, json_output: JsonFlag = False) -> None:
    """Counts of a store: scenarios, agents by type, road features, splits, sources."""
    from sim.data.store import ScenarioStore, store_info

    payload = store_info(ScenarioStore(store))
    if json_output:
        print_json(payload)
        return
    _print_info(payload)


def _print_info(payload: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"scenario store {payload['path']}", show_header=False)
    for key, value in payload.items():
        if key in ("path", "metadata"):
            continue
        if isinstance(value, dict):
            value = ", ".join(f"{k}: {v}" for k, v in value.items())
        table.add_row(key, str(value))
    Console().print(table)


@data_app.command("render")
def render(
    store: StorePath,
    out: Annotated[Path, typer.Option("--out", help="Output picture (.png).")],
    scenario: Annotated[str | None, typer.Option("--scenario", help="Scenario id.")] = None,
    index: Annotated[int | None, typer.Option(
        "--index", help="Scenario position in the store (train, val, test order).")] = None,
    step: Annotated[int | None, typer.Option(
        "--step", help="Step whose boxes are drawn (default: the current time index).")] = None,
) -> None:
    """Top-down picture of one scenario: roads, every agent's box and logged path, the SDC."""
    from sim.data.store import ScenarioStore, select_one
    from sim.render import render_scenario

    s = select_one(ScenarioStore(store), scenario_id=scenario, index=index)
    render_scenario(s, out, step=step)
    print(f"wrote {out}")


@data_app.command("filter-interactive")
def filter_interactive_cmd(
    store: StorePath,
    out: Annotated[Path, typer.Argument(help="Output store directory (must not exist).")],
    top: Annotated[int, typer.Option("--top", help="Number of scenes to keep.")] = 200,
    window_s: Annotated[float, typer.Option(
        "--window-s", help="The two must pass the meeting point within this many seconds.")]
    = 3.0,
    min_angle_deg: Annotated[float, typer.Option(
        "--min-angle-deg", help="Count only crossings at least this steep (0: any).")] = 15.0,
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Keep the scenes whose SDC path most strongly crosses or merges with other agents' paths
    (rule: sim/interactive.py)."""
    from sim.data.interactive import InteractionRule, filter_interactive
    from spiced_cli.options import require_exists

    require_exists(store, "store")
    rule = InteractionRule(window_s=window_s, min_angle_deg=min_angle_deg)
    result = filter_interactive(store, out, top=top, rule=rule, overwrite=overwrite)
    if json_output:
        print_json(result)
        return
    print(f"wrote {result['written']} of {result['scanned']} scenes to {out} "
          f"({result['with_interaction']} have an interacting agent)")


data_app.command("import")(import_command)
