"""`spiced bench realism`: seconds to score one scene's rollouts with the WOSAC metric."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from sim.bench.harness import Stopwatch, machine, median, tick
from sim.data.scenario import Scenario
from sim.realism import constant_velocity_rollouts, realism_metrics
from sim.realism.submission import (
    SubmissionError,
    first_scenario,
    load_scenarios,
    read_submission,
    rollout_arrays,
)


def bench_realism(scenarios: str | Path, submission: str | Path | None = None,
                  rollouts: int = 32, repeats: int = 7,
                  on_progress: Callable[[int, int], None] | None = None) -> dict:
    """Wall seconds of `realism_metrics` for one scene, median over `repeats` after one untimed
    warm-up call (numba compilation, caches).

    The scene is the first of `scenarios` (a WOMD TFRecord file or a scenario store) scored on
    `rollouts` constant-velocity rollouts, or, with `submission`, the submission's first scene
    scored on its own rollouts. `on_progress(done, repeats + 1)` is called after the warm-up and
    after each repeat.
    """
    scene, arrays = _scene_and_rollouts(scenarios, submission, rollouts)
    realism_metrics(scene, **arrays)
    tick(on_progress, 1, repeats + 1)
    times = []
    for r in range(repeats):
        with Stopwatch() as watch:
            realism_metrics(scene, **arrays)
        times.append(watch.wall_s)
        tick(on_progress, r + 2, repeats + 1)
    return {"benchmark": "realism", "scenario_id": scene.scenario_id,
            "rollouts": int(arrays["x"].shape[0]), "agents": int(scene.num_agents),
            "repeats": repeats, "seconds_median": median(times),
            "seconds_min": float(min(times)), **machine()}


def _scene_and_rollouts(scenarios: str | Path, submission: str | Path | None, rollouts: int
                        ) -> tuple[Scenario, dict[str, np.ndarray]]:
    if submission is None:
        scene = first_scenario(scenarios)
        return scene, constant_velocity_rollouts(scene, rollouts, noise_m=0.05)
    first = read_submission(submission).scenario_rollouts[0]
    scene = load_scenarios(scenarios, [first.scenario_id]).get(first.scenario_id)
    if scene is None:
        raise SubmissionError(f"scenario {first.scenario_id!r} is not in {scenarios}")
    return scene, rollout_arrays(first, scene, expected_rollouts=None)
