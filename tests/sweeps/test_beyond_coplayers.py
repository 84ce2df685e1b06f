"""The anchor-coplayers grid's plan: its cells, their anchors, and the p = 0 cells that are the
paper grids' cells (the same stages, so a study runs them once)."""

from __future__ import annotations

import pytest

from experiments.pipeline.specs import SpecError
from sweeps.grids import PlanBuilder
from sweeps.paper import SCALES, Cells
from sweeps.plans import build_plan

SHARES, KL = (0, 0.25, 0.5), (0, 0.075)


def _plans(scale: str, seeds: int = 2):
    return (build_plan(grid, SCALES[scale], range(seeds), "/data/store", "digest-0")
            for grid in ("anchor-coplayers", "human-data-scaling"))


def _ppo(plan, cell):
    return plan.stages[cell.stages["ppo"]].spec.ppo


@pytest.mark.parametrize("scale", ["smoke", "small"])
def test_the_grid_is_shares_by_lambda_by_seed(scale):
    plan, _ = _plans(scale)
    names = [c.name for c in plan.cells]
    assert names == [f"coplayers/share={p:g}/kl={k:g}/seed={s}" for s in (0, 1)
                     for p in SHARES for k in KL]
    for cell in plan.cells:
        ppo = _ppo(plan, cell)
        assert ppo.anchor_co_player_share == cell.params["anchor_co_player_share"]
        assert ppo.kl_coef == cell.params["kl_coef"] and ppo.seed == cell.params["seed"]
        # Every cell with co-players or a KL term trains with the reference anchor of its seed.
        uses_anchor = ppo.anchor_co_player_share > 0 or ppo.kl_coef > 0
        assert ("bc" in cell.stages) == uses_anchor
        assert cell.params["anchor_minutes"] == (SCALES[scale].reference_minutes if uses_anchor
                                                 else None)
        assert {"eval/self-play", "eval/human-replay", "eval/realism"} <= set(cell.stages)


@pytest.mark.parametrize("scale", ["smoke", "small"])
def test_the_p0_cells_are_the_human_data_grids_cells(scale):
    plan, paper = _plans(scale)
    ref = SCALES[scale].reference_minutes
    by_name = {c.name: c for c in paper.cells}
    for seed in (0, 1):
        for kl, twin in ((0, f"human-data/anchor=none/kl=0/seed={seed}"),
                         (0.075, f"human-data/anchor={ref:g}m/kl=0.075/seed={seed}")):
            mine = next(c for c in plan.cells if c.name == f"coplayers/share=0/kl={kl:g}"
                        f"/seed={seed}")
            assert dict(mine.stages) == dict(by_name[twin].stages)
    # The p > 0 cells are new work, with the same anchor as the p = 0 cell of their seed.
    shared = {k for c in paper.cells for k in c.stages.values()}
    for cell in plan.cells:
        if cell.params["anchor_co_player_share"] > 0:
            assert cell.stages["ppo"] not in shared
            assert cell.stages["bc"] in shared


def test_a_co_player_cell_without_an_anchor_is_refused():
    cells = Cells(PlanBuilder("anchor-coplayers", "smoke", "/data/store", "digest-0"),
                  SCALES["smoke"])
    with pytest.raises(SpecError, match="cell x: anchor_co_player_share > 0 needs an anchor"):
        cells.add("x", {}, {"anchor_co_player_share": 0.25}, None)
