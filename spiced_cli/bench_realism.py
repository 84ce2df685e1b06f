"""`spiced bench realism`: seconds to score one scene's rollouts with the WOSAC metric."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spiced_cli.options import JsonFlag, print_json, require_exists
from spiced_cli.progress import progress_bar


def bench_realism_command(
    scenarios: Annotated[Path, typer.Option(
        "--scenarios", help="WOMD TFRecord file or scenario store; its first scene is used.")],
    submission: Annotated[Path | None, typer.Option(
        "--submission", help="Score this submission's rollouts of the scene instead of "
                             "constant-velocity ones.")] = None,
    rollouts: Annotated[int, typer.Option("--rollouts", min=1,
                                          help="Constant-velocity rollouts.")] = 32,
    repeats: Annotated[int, typer.Option("--repeats", min=1, help="Timed repeats.")] = 7,
    json_output: JsonFlag = False,
) -> None:
    """Median wall time of `realism_metrics` for one scene (after one warm-up call)."""
    from sim.bench.harness import Stopwatch, machine, median, tick
    from sim.realism import constant_velocity_rollouts, realism_metrics
    from sim.realism.submission import (
        first_scenario,
        load_scenarios,
        read_submission,
        rollout_arrays,
    )

    require_exists(scenarios, "scenarios")
    if submission is not None:
        first = read_submission(require_exists(submission, "submission")).scenario_rollouts[0]
        scene = load_scenarios(scenarios, [first.scenario_id]).get(first.scenario_id)
        if scene is None:
            from sim.errors import SpicedError

            raise SpicedError(f"scenario {first.scenario_id!r} is not in {scenarios}")
        arrays = rollout_arrays(first, scene, expected_rollouts=None)
    else:
        scene = first_scenario(scenarios)
        arrays = constant_velocity_rollouts(scene, rollouts, noise_m=0.05)
    times = []
    with progress_bar("warm-up, then repeats", quiet=json_output,
                      total=repeats + 1) as on_progress:
        realism_metrics(scene, **arrays)
        tick(on_progress, 1, repeats + 1)
        for r in range(repeats):
            with Stopwatch() as watch:
                realism_metrics(scene, **arrays)
            times.append(watch.wall_s)
            tick(on_progress, r + 2, repeats + 1)
    result = {"scenario_id": scene.scenario_id, "rollouts": int(arrays["x"].shape[0]),
              "agents": int(scene.num_agents), "repeats": repeats,
              "seconds_median": median(times), "seconds_min": float(min(times)), **machine()}
    if json_output:
        print_json(result)
    else:
        print(f"realism: {result['seconds_median']:.3f} s per scene x {result['rollouts']} "
              f"rollouts (median of {repeats}, min {result['seconds_min']:.3f} s)")
