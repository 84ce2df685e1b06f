"""The anchor as a co-player: PPO where a share p of each self-play world's other agents is
driven by the frozen BC anchor instead of the learner (PPOSpec's `anchor_co_player_share`),
p over the scale's `co_player_shares` x lambda in {0, kl_coef}, with the reference anchor.

The question: does meeting human-like co-players in training close the gap between self-play
and human-replay (at-fault collisions with logged co-players) more cheaply than the KL term?
Each cell is evaluated where its report reads: self-play and human-replay on the test split,
and realism of its own rollouts (each the paper cell's stage where the cell is one).

The p = 0 cells are the paper grids' cells: lambda 0 trains without an anchor (the
human-data grid's `anchor=none/kl=0` cell) and lambda = kl_coef with the reference anchor (its
reference-minutes cell); the share is key-neutral at 0, so they are the same stages and run
once. A cell with p > 0 needs the anchor at lambda 0 too (it drives the co-players), so
every p > 0 cell takes the reference anchor of its seed.
"""

from __future__ import annotations

from collections.abc import Sequence

from sweeps.grids import format_number
from sweeps.paper import Cells

EVALUATIONS = ("eval/self-play", "eval/human-replay", "eval/realism")


def cell_name(share: float, kl: float, seed: int) -> str:
    return f"coplayers/share={format_number(share)}/kl={format_number(kl)}/seed={seed}"


def anchor_coplayers(cells: Cells, seeds: Sequence[int]) -> None:
    """Co-player shares x lambda in {0, kl_coef}, the reference anchor wherever one is used."""
    lam, ref = cells.scale.kl_coef, cells.scale.reference_minutes
    for seed in seeds:
        for share in cells.scale.co_player_shares:
            for kl in (0.0, lam):
                anchor = ref if share > 0 or kl > 0 else None
                cells.add(cell_name(share, kl, seed), {"anchor_co_player_share": share},
                          {"kl_coef": kl, "seed": seed, "anchor_co_player_share": share},
                          anchor, EVALUATIONS)
