"""Grids beyond the paper: experiments built from the parts the paper's grids use
(anchors, PPO, evaluations, the ledger), each a function Cells x seeds -> None like those of
sweeps.paper. sweeps.plans registers them beside the paper's."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from sweeps.beyond_convention import convention_switch
from sweeps.beyond_coplayers import anchor_coplayers
from sweeps.beyond_curriculum import curriculum
from sweeps.beyond_map_pilot import map_pilot
from sweeps.paper import Cells

GRIDS: dict[str, Callable[[Cells, Sequence[int]], None]] = {
    "curriculum": curriculum,
    "anchor-coplayers": anchor_coplayers,
    "convention-switch": convention_switch,
    "map-pilot": map_pilot,
}
