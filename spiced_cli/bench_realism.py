"""`spiced bench realism`: seconds to score one scene's rollouts with the WOSAC metric."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from experiments.pipeline import limits
from spiced_cli.options import JsonFlag, count_option, print_json, require_exists
from spiced_cli.progress import progress_bar


def bench_realism_command(
    scenarios: Annotated[Path, typer.Option(
        "--scenarios", help="WOMD TFRecord file or scenario store; its first scene is used.")],
    submission: Annotated[Path | None, typer.Option(
        "--submission", help="Score this submission's rollouts of the scene instead of "
                             "constant-velocity ones.")] = None,
    rollouts: Annotated[int, count_option("--rollouts", "Constant-velocity rollouts.",
                                          high=limits.ROLLOUTS_MAX)] = 32,
    repeats: Annotated[int, count_option("--repeats", "Timed repeats.")] = 7,
    json_output: JsonFlag = False,
) -> None:
    """Median wall time of `realism_metrics` for one scene (after one warm-up call)."""
    from sim.bench.realism import bench_realism

    require_exists(scenarios, "scenarios")
    if submission is not None:
        require_exists(submission, "submission")
    with progress_bar("warm-up, then repeats", quiet=json_output,
                      total=repeats + 1) as on_progress:
        result = bench_realism(scenarios, submission, rollouts=rollouts, repeats=repeats,
                               on_progress=on_progress)
    if json_output:
        print_json(result)
    else:
        print(f"realism: {result['seconds_median']:.3f} s per scene x {result['rollouts']} "
              f"rollouts (median of {repeats}, min {result['seconds_min']:.3f} s)")
