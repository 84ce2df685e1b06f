"""Scenes that come from the generator instead of the sweep's store, made from a spec alone.

The convention-switch grid trains and evaluates on the generator's either-way family
(`sim.generator.either_way`): an unmarked road on which no driving side is forced. Its scenes
are made, not read: each split has its own generator seed (`EITHER_WAY_SEEDS`), so the
training scenes and the held-out test scenes never share a scene, and the same spec makes the
same scenes on every machine (the generator is deterministic and fast). A stage that uses them
still reads nothing else of the store; its key holds the store's digest as every stage's does.
"""

from __future__ import annotations

from experiments.pipeline.vocabulary import Split
from sim.errors import SpicedError
from sim.generator import generate_scenarios

EITHER_WAY_FAMILY = "either_way"
EITHER_WAY_SEEDS: dict[str, int] = {"train": 0, "val": 1, "test": 2}


def either_way_scenes(split: Split, count: int | None) -> list:
    """The first `count` either-way scenes of `split` (a count is required: the family has no
    end)."""
    if count is None:
        raise SpicedError("either-way scenes need a count (train_scenarios or limit)")
    return list(generate_scenarios(count, seed=EITHER_WAY_SEEDS[split],
                                   families=[EITHER_WAY_FAMILY]))
