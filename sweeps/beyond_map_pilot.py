"""The map-scaling pilot: does a policy's generalization gap (its self-play score on the scenes
it trained on minus that on held-out test scenes) and its held-out human-replay at-fault rate
fall as it trains on more scenes of a generator?

Cells: the map grid's (sweeps.paper `map_cells`): per seed, per count n of the scale's
`map_train_scenarios`, lambda 0 and lambda = kl_coef with the reference anchor, each PPO stage
the map-scaling grid's own (same spec, same key), so a directory holding both runs each once.
Each cell is evaluated where its report reads (experiments.reports.beyond_map_pilot):
- `eval/self-play` on the test split (held out; the map grid's stage),
- `eval/human-replay` on the test split (the at-fault rate with logged co-players),
- `eval/self-play/train` on the first min(n, eval_limit) of the n training scenes the PPO
  trained on (`Cells._train_scenes_eval`), the training-scene score.
Run on two stores (the generator's current version and its first) with the same scale file, the
pilot's report sets the two side by side (`spiced report map-pilot`).
"""

from __future__ import annotations

from collections.abc import Sequence

from experiments.pipeline.vocabulary import TRAIN_SCENES_ROLE
from sweeps.paper import Cells, map_cells

GRID = "map-pilot"
EVALUATIONS = ("eval/self-play", "eval/human-replay", TRAIN_SCENES_ROLE)


def map_pilot(cells: Cells, seeds: Sequence[int]) -> None:
    """Training-scene counts x (lambda 0, lambda = kl_coef with the reference anchor), with the
    training-scene evaluation beside the held-out ones."""
    map_cells(cells, seeds, GRID, EVALUATIONS)
