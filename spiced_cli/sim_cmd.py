"""`spiced sim ...` (replays on real scenes) and `spiced bench sim` (stepping throughput)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import typer

from experiments.pipeline import limits
from spiced_cli.options import (
    JsonFlag,
    LimitOpt,
    OldLimitOpt,
    SplitName,
    StorePath,
    count_option,
    plural,
    print_json,
    renamed_flag,
    require_exists,
)
from spiced_cli.progress import progress_bar, status

sim_app = typer.Typer(help="Simulator: replay scenes on logs or inferred expert actions.",
                      no_args_is_help=True)

ReplayModeOpt = Annotated[Literal["log", "expert-discrete", "expert-continuous"], typer.Option(
    "--mode", help="log: everyone on the log; expert-discrete / expert-continuous: actions "
                   "inferred from the log, driven through the dynamics (discrete bins or "
                   "continuous values).")]
ReplayAgentsOpt = Annotated[Literal["sdc", "vehicles", "all"] | None, typer.Option(
    "--agents", help="Agents evaluated (and driven by the expert); default sdc for the expert "
                     "modes, all for log.")]
SplitOpt = Annotated[SplitName | None, typer.Option(
    "--split", help="Only this split of the store (default: all, train first).")]


def _scenarios(store: Path, split: str | None, limit: int | None, quiet: bool):
    from sim.data.store import ScenarioStore

    s = ScenarioStore(require_exists(store, "store"))
    ids = s.ids(split)
    with status(f"reading {plural(len(ids[:limit]), 'scenario')}", quiet=quiet):
        return s.read(ids[:limit] if limit else ids)


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.2f} %"


def _m(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.4f} m"


# `sim.core.env.replay_report` keys -> the metric names of `spiced eval` (sim.core.metrics).
EVAL_NAMES = {"collision_rate": "collision", "offroad_rate": "offroad",
              "at_fault_collision_rate": "at_fault_collision", "goal_rate": "goal_reached",
              "route_progress": "route_progress", "ade": "ade",
              "lateral_deviation": "lateral_deviation",
              "longitudinal_deviation": "longitudinal_deviation"}


def eval_shaped(report: dict) -> dict:
    """The replay report with `spiced eval`'s field names: metrics under "metrics" by their
    sim.core.metrics names, each {"mean"} (a replay is deterministic: one sample per agent, pooled);
    per-scenario rows with the same names."""
    out = {k: v for k, v in report.items() if k not in EVAL_NAMES and k != "per_scenario"}
    out["metrics"] = {EVAL_NAMES[k]: {"mean": report[k]} for k in EVAL_NAMES}
    out["per_scenario"] = [{EVAL_NAMES.get(k, k): v for k, v in row.items()}
                           for row in report["per_scenario"]]
    return out


@sim_app.command("replay")
def replay(
    store: StorePath,
    mode: ReplayModeOpt = "expert-discrete",
    agents: ReplayAgentsOpt = None,
    box_scale: Annotated[float, typer.Option(
        "--box-scale", min=0.01, max=limits.BOX_SCALE_MAX,
        help="Scale of collision boxes (GPUDrive: 0.7).")]
    = 1.0,
    split: SplitOpt = None,
    limit: LimitOpt = None,
    old_n: OldLimitOpt = None,
    json_output: JsonFlag = False,
) -> None:
    """Replay scenes and report route progress, collision, off-road, ADE, lateral/long. error."""
    from sim.demos.replay import replay_report

    limit = renamed_flag(limit, old_n, "--limit", "--n")
    scenarios = _scenarios(store, split, limit, json_output)
    with progress_bar("replaying", quiet=json_output, total=len(scenarios)) as on_progress:
        report = replay_report(scenarios, mode=mode, agents=agents, box_scale=box_scale,
                               on_progress=on_progress)
    if json_output:
        print_json(eval_shaped(report))
        return
    print(f"{report['mode']} replay of {plural(report['scenarios'], 'scenario')}, "
          f"{plural(report['agents'], 'agent')} ({report['agents_evaluated']}), box scale "
          f"{box_scale}")
    print(f"  route progress {_pct(report['route_progress'])}  collisions "
          f"{_pct(report['collision_rate'])}  off-road {_pct(report['offroad_rate'])}")
    print(f"  ADE {_m(report['ade'])}  lateral {_m(report['lateral_deviation'])}  "
          f"longitudinal {_m(report['longitudinal_deviation'])}")


def bench_sim_cmd(
    store: StorePath,
    agents: Annotated[int, count_option(
        "--agents", "Controlled agents (scenes are drawn until there are this many).",
        high=limits.AGENTS_MAX)] = 1024,
    steps: Annotated[int, count_option("--steps", "Steps per repeat.",
                                       high=limits.EPISODE_STEPS_MAX)] = 90,
    repeats: Annotated[int, count_option("--repeats", "Timed repeats.")] = 3,
    split: SplitOpt = None,
    limit: LimitOpt = None,
    old_n: OldLimitOpt = None,
    json_output: JsonFlag = False,
) -> None:
    """Self-play stepping with random actions and observations: agent-steps/s (median)."""
    from sim.bench.stepping import bench_sim

    limit = renamed_flag(limit, old_n, "--limit", "--n")
    require_exists(store, "store")
    with progress_bar("warm-up, then repeats", quiet=json_output,
                      total=repeats + 1) as on_progress:
        result = bench_sim(store, agents=agents, steps=steps, repeats=repeats, split=split,
                           max_scenarios=limit, on_progress=on_progress)
    if json_output:
        print_json(result)
        return
    split_ = result["time_split"]
    print(f"sim: {result['agent_steps_per_s']:,.0f} agent-steps/s ({result['agents']} agents in "
          f"{result['worlds']} worlds, {result['threads']} threads, obs {result['obs_dim']})")
    print(f"  dynamics {split_['dynamics']:.0%}, events {split_['events']:.0%}, observations "
          f"{split_['observations']:.0%}; peak RSS {result['peak_rss_mib']:.0f} MiB")
