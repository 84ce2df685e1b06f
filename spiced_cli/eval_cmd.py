"""`spiced eval ...`: evaluation commands; `spiced eval realism` scores WOSAC submissions."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import typer

from spiced_cli.options import JsonFlag, print_json, require_exists

eval_app = typer.Typer(help="Evaluation: WOSAC realism of rollouts and submissions.",
                       no_args_is_help=True)

ConfigName = Literal["2024", "2025"]


@eval_app.command("realism")
def eval_realism(
    scenarios: Annotated[Path, typer.Option(
        "--scenarios", help="WOMD TFRecord file (exact official inputs) or scenario store.")],
    submission: Annotated[Path, typer.Option(
        "--submission", help="SimAgentsChallengeSubmission binproto.")],
    config: Annotated[ConfigName, typer.Option("--config", help="Challenge config.")] = "2025",
    json_output: JsonFlag = False,
) -> None:
    """WOSAC sim-agents realism of a submission: per-scene metrics and their mean."""
    from sim.realism import aggregate_results, get_config
    from sim.wosac_submission import load_scenarios, read_submission, score_submission

    require_exists(scenarios, "scenarios")
    parsed = read_submission(require_exists(submission, "submission"))
    scenes = load_scenarios(scenarios, [r.scenario_id for r in parsed.scenario_rollouts])
    results = score_submission(parsed, scenes, get_config(config))
    summary = aggregate_results(results)
    if json_output:
        print_json({"config": config, "scenes": [r.to_dict() for r in results],
                    "mean": summary})
        return
    for r in results:
        print(f"{r.scenario_id}: metametric {r.metametric:.4f}  "
              f"(kinematic {r.kinematic_metrics:.4f}, interactive {r.interactive_metrics:.4f}, "
              f"map {r.map_based_metrics:.4f}, minADE {r.min_average_displacement_error:.3f} m)")
    print(f"mean over {len(results)} scene(s), config {config}:")
    for name, value in summary.items():
        print(f"  {name:40s} {value:.6f}")
