"""`spiced data ...`: generate, inspect and render scenario stores."""

from __future__ import annotations

import time
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Literal

import typer

from experiments.pipeline import limits
from sim.data.store_places import refuse_overlapping_output
from sim.errors import SpicedError
from spiced_cli.data_import import import_command
from spiced_cli.options import (
    JsonFlag,
    LimitOpt,
    Overwrite,
    SceneIdOpt,
    SceneIndexOpt,
    Seed,
    SplitName,
    StorePath,
    check_output,
    check_store_output,
    count_option,
    one_scenario,
    pick_scenario,
    plural,
    print_json,
    require_exists,
)
from spiced_cli.progress import progress_bar

data_app = typer.Typer(help="Scenario stores: generate, import, inspect, render.",
                       no_args_is_help=True)



class Family(StrEnum):
    """Scene families of the generator (a repeatable flag: Typer takes an Enum, not a Literal,
    in a list)."""

    straight = "straight"
    four_way = "four_way"
    t_junction = "t_junction"
    curved = "curved"
    on_ramp = "on_ramp"
    skewed = "skewed"
    roundabout = "roundabout"
    either_way = "either_way"  # opt-in: no default mix draws it (sim.generator.either_way)
    junction_grid = "junction_grid"  # opt-in (sim.generator.grid)


@data_app.command("generate")
def generate(
    out: Annotated[Path, typer.Argument(
        help="Output store directory (refused if it exists, unless --overwrite).")],
    n: Annotated[int, count_option("--n", "Number of scenarios to generate.")] = 100,
    seed: Seed = 0,
    family: Annotated[list[Family] | None, typer.Option(
        "--family", help="Scene family (repeatable); default: the generator version's mix.")]
        = None,
    traffic_side: Annotated[Literal["right", "left"], typer.Option(
        "--traffic-side", help="Driving convention of the generated traffic.")] = "right",
    geometry_spread: Annotated[float | None, typer.Option(
        "--geometry-spread", min=0.0, max=1.0,
        help="How widely road geometry varies (0 narrow .. 1 wide; default 1), recorded in "
             "the manifest.")] = None,
    density: Annotated[float | None, typer.Option(
        "--density", min=limits.GENERATOR_DENSITY_MIN, max=limits.GENERATOR_DENSITY_MAX,
        help="Traffic density: a multiplier on the agents placed per scene (default 1), "
             "recorded in the manifest.")] = None,
    agent_mix: Annotated[Literal["mixed", "vehicles", "vru_heavy"] | None, typer.Option(
        "--agent-mix",
        help="Agent mix: mixed (default), vehicles (no pedestrians or cyclists) or vru_heavy "
             "(3 x the cyclists, 2.5 x the pedestrians), recorded in the manifest.")] = None,
    generator_version: Annotated[int, typer.Option(
        "--generator-version", min=1, max=limits.GENERATOR_VERSION_MAX,
        help="Generator version (default the newest); an older one rewrites the stores it "
             "made scene for scene (version 1: three straight-road families).")]
        = limits.GENERATOR_VERSION_MAX,
    workers: Annotated[int, count_option(
        "--workers", "Worker processes generating scenes (the store is the same for any "
        "number).", high=limits.THREADS_MAX)] = 1,
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Generate procedural scenarios (with rule-based human-like drivers) into a new store."""
    refuse_overlapping_output(out, [], "OUT")
    check_store_output(out, overwrite=overwrite, flag="OUT")
    from sim.generator import generate_store

    started = time.perf_counter()
    with progress_bar("generating", quiet=json_output, total=n) as on_progress:
        families = [f.value for f in family] if family else None
        manifest = generate_store(out, n=n, seed=seed, families=families,
                                  traffic_side=traffic_side, overwrite=overwrite,
                                  on_progress=on_progress, geometry_spread=geometry_spread,
                                  density=density, agent_mix=agent_mix, workers=workers,
                                  version=generator_version)
    c = manifest["counts"]
    g = manifest["metadata"]["generator"]
    splits = {name: len(split["ids"]) for name, split in manifest["splits"].items()}
    if json_output:
        print_json({"out": str(out), "scenarios": c["scenarios"], "agents": c["agents"],
                    "splits": splits, "seed": seed, "families": g["families"],
                    "traffic_side": traffic_side, "version": g["version"],
                    "geometry_spread": g.get("geometry_spread"), "density": g.get("density"),
                    "agent_mix": g.get("agent_mix"), "workers": workers,
                    "seconds": time.perf_counter() - started})
        return
    print(f"wrote {plural(c['scenarios'], 'scenario')} ({plural(c['agents'], 'agent')}) to "
          f"{out} in {time.perf_counter() - started:.1f} s")


@data_app.command("info")
def info(
    store: StorePath,
    check: Annotated[bool, typer.Option(
        "--check", metavar="",
        help="Also check every row group of every Parquet file (page checksums, decoding) "
             "and report damage (slow on big stores).")] = False,
    json_output: JsonFlag = False,
) -> None:
    """Counts of a store (scenarios, agents by type, road features, splits, sources) from its
    manifest, and its content digest (what sweeps key stages by), which reads the scenarios."""
    from sim.data.diversity import store_diversity
    from sim.data.store import ScenarioStore, check_store, store_info

    handle = ScenarioStore(store)
    payload = store_info(handle)
    if check:  # first, so that damage is reported as such
        with progress_bar("checking", quiet=json_output) as on_progress:
            payload["check"] = check_store(handle, on_progress=on_progress)
    with progress_bar("digest", quiet=json_output) as on_progress:
        payload["content_digest"] = handle.content_digest(on_progress)
    payload["diversity"] = store_diversity(handle)
    if json_output:
        print_json(payload)
        return
    _print_info(payload)


def _print_info(payload: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    checked = payload.get("check")
    caption = ("every row group checked: healthy" if checked else
               "counts from the manifest; --check checks every row group")
    table = Table(title=f"scenario store {payload['path']}", show_header=False,
                  caption=caption)
    table.add_column(style="bold")
    table.add_column(overflow="fold")
    for key, value in _info_rows(payload):
        table.add_row(key, value)
    Console().print(table)


def _info_rows(payload: dict) -> list[tuple[str, str]]:
    rows = [("scenarios", f"{payload['scenarios']:,}")]
    steps = (str(payload["steps"]) if payload["steps"] == payload["steps_min"]
             else f"{payload['steps_min']}-{payload['steps']}")
    rows.append(("steps per scenario", steps))
    skip = {"path", "metadata", "scenarios", "steps", "steps_min", "splits", "sources", "check",
            "diversity"}
    rows += [(key.replace("_", " "), f"{value:,}" if isinstance(value, int) else str(value))
             for key, value in payload.items() if key not in skip]
    rows.append(("splits", ", ".join(f"{k} {v:,}" for k, v in payload["splits"].items())))
    rows.append(("sources", "; ".join(
        f"{name}: {plural(c['scenarios'], 'scenario')}, {plural(c['agents'], 'agent')}"
        for name, c in payload["sources"].items())))
    if "diversity" in payload:
        rows.append(("layouts", _diversity_line(payload["diversity"])))
    made_by = _made_by(payload.get("metadata") or {})
    if made_by:
        rows.append(("made by", made_by))
    if "check" in payload:
        c = payload["check"]
        rows.append(("check", f"read {plural(c['files'], 'file')}, "
                              f"{plural(c['row_groups'], 'row group')}, "
                              f"{plural(c['scenarios'], 'scenario')}"))
    return rows


def _diversity_line(d: dict) -> str:
    """Distinct layout signatures and how close test scenes come to training ones."""
    line = f"{d['distinct']:,} distinct signatures of {d['signatures']:,}"
    near = d.get("test_nearest_train")
    if near:
        line += (f"; test to nearest train: mean {near['mean']:.2f}, median "
                 f"{near['median']:g}, {100 * near['zero_share']:.0f} % at 0")
    return line


def _made_by(metadata: dict) -> str:
    """One line on how the store was made, from its manifest's metadata."""
    if "generator" in metadata:
        g = metadata["generator"]
        dials = (f", density {g['density']:g}, agent mix {g['agent_mix']}"
                 if "density" in g else "")
        return (f"generator v{g.get('version')}, seed {g.get('seed')}, traffic "
                f"{g.get('traffic_side')}, families {', '.join(g.get('families', []))}{dials}")
    if "importer" in metadata:
        i = metadata["importer"]
        return (f"import ({i.get('format')}, min steps {i.get('min_steps')}) of "
                f"{', '.join(i.get('sources', []))}")
    if "filtered_from" in metadata:
        return f"filter-interactive of {metadata['filtered_from']} (top {metadata.get('top')})"
    return ", ".join(metadata)


@data_app.command("render")
def render(
    store: StorePath,
    out: Annotated[Path, typer.Option("--out", help="Output picture (.png).")],
    scenario: SceneIdOpt = None,
    index: SceneIndexOpt = None,
    step: Annotated[int | None, typer.Option(
        "--step", min=0, max=limits.COUNT_MAX,
        help="Step whose boxes are drawn (default: the current time index).")]
    = None,
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Top-down picture of one scenario: roads, every agent's box and logged path, the SDC."""
    one_scenario(scenario, index)
    refuse_overlapping_output(out, [store], "--out")
    check_output(out, overwrite=overwrite, flag="--out", inputs=[store])
    if out.suffix.lower() != ".png":
        raise SpicedError(f"--out {out}: pictures are written as .png")
    from sim.render import render_scenario

    s = pick_scenario(store, scenario, index)
    if step is not None and step >= s.num_steps:
        raise SpicedError(f"--step {step} outside the {s.num_steps} steps of {s.scenario_id}")
    render_scenario(s, out, step=step)
    if json_output:
        print_json({"out": str(out), "scenario_id": s.scenario_id,
                    "step": s.current_time_index if step is None else step})
        return
    print(f"wrote {out}")


@data_app.command("filter-interactive")
def filter_interactive_cmd(
    store: StorePath,
    out: Annotated[Path, typer.Argument(
        help="Output store directory (refused if it exists, unless --overwrite).")],
    top: Annotated[int, count_option("--top", "Number of scenes to keep.")] = 200,
    window_s: Annotated[float, typer.Option(
        "--window-s", min=0.0, max=limits.WINDOW_S_MAX,
        help="The two must pass the meeting point within this many seconds.")] = 3.0,
    min_angle_deg: Annotated[float, typer.Option(
        "--min-angle-deg", min=0.0, max=90.0,
        help="Count only crossings at least this steep, 0-90 (0: any).")] = 15.0,
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Keep the scenes whose SDC path most strongly crosses or merges with other agents' paths
    (rule: sim/data/interactive.py)."""
    require_exists(store, "store")
    refuse_overlapping_output(out, [store], "OUT")
    check_store_output(out, overwrite=overwrite, flag="OUT", inputs=[store])
    from sim.data.interactive import InteractionRule, filter_interactive

    rule = InteractionRule(window_s=window_s, min_angle_deg=min_angle_deg)
    with progress_bar("scoring scenes", quiet=json_output) as on_progress:
        result = filter_interactive(store, out, top=top, rule=rule, overwrite=overwrite,
                                    on_progress=on_progress)
    if json_output:
        print_json(result)
        return
    print(f"wrote {result['written']} of {plural(result['scanned'], 'scene')} to {out} "
          f"({result['with_interaction']} have an interacting agent)")


@data_app.command("export")
def export_cmd(
    store: StorePath,
    out: Annotated[Path, typer.Argument(
        help="Output directory, one JSON file per scene (refused if it exists, unless "
             "--overwrite).")],
    fmt: Annotated[Literal["gpudrive-json"], typer.Option(
        "--format", help="Output format: GPUDrive JSON, the newer schema (GPUDrive, "
                         "PufferDrive).")] = "gpudrive-json",
    split: Annotated[SplitName | None, typer.Option(
        "--split", help="Only this split of the store (default: all, train first).")] = None,
    limit: LimitOpt = None,
    overwrite: Overwrite = False,
    json_output: JsonFlag = False,
) -> None:
    """Write a store's scenes as files other simulators read (GPUDrive JSON)."""
    require_exists(store, "store")
    refuse_overlapping_output(out, [store], "OUT")
    check_output(out, overwrite=overwrite, flag="OUT", inputs=[store])
    from sim.data.gpudrive_export import export_store

    with progress_bar("exporting", quiet=json_output) as on_progress:
        result = export_store(store, out, split=split, limit=limit, overwrite=overwrite,
                              on_progress=on_progress)
    if json_output:
        print_json(result | {"format": fmt})
        return
    print(f"wrote {plural(result['files'], 'GPUDrive JSON file')} to {out}")


data_app.command("import")(import_command)
