"""The scenario-curriculum grid: does drawing training scenes in proportion to the policy's
recent failure on them (experiments.training.curriculum) reach the uniform draw's score in
fewer steps, and at what held-out human-replay at-fault rate?

Cells: scene sampler {uniform, failure} x (lambda 0; lambda = kl_coef with the reference
anchor). The uniform cells are the paper grids' cells of the same lambda (the sampler's default
is left out of stage keys), so a study that ran those grids has them already. The failure
sampler runs with PPOSpec's smoothing and floor at every scale. Each cell is evaluated only
where its report reads (human-replay on the test split; the training table reads the PPO
history), which keeps a failure cell at two stages.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import get_args

from experiments.pipeline.vocabulary import SceneSampler
from sweeps.grids import format_number
from sweeps.paper import Cells

SAMPLERS: tuple[str, ...] = get_args(SceneSampler)
EVALUATIONS = ("eval/human-replay",)


def curriculum(cells: Cells, seeds: Sequence[int]) -> None:
    """Scene samplers x (lambda 0, lambda = kl_coef with the reference anchor)."""
    lam, ref = cells.scale.kl_coef, cells.scale.reference_minutes
    for seed in seeds:
        for sampler in SAMPLERS:
            changes = {"scene_sampler": sampler, "seed": seed}
            params = {"scene_sampler": sampler}
            cells.add(f"curriculum/sampler={sampler}/kl=0/seed={seed}", params,
                      {**changes, "kl_coef": 0.0}, None, EVALUATIONS)
            cells.add(f"curriculum/sampler={sampler}/anchor={format_number(ref)}m"
                      f"/kl={format_number(lam)}/seed={seed}", params,
                      {**changes, "kl_coef": lam}, ref, EVALUATIONS)
