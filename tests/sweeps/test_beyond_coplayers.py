"""The anchor-coplayers grid's plan: its cells, their anchors, and the p = 0 cells that are the
paper grids' cells (the same stages, so a study runs them once)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from experiments.pipeline.specs import SpecError
from sweeps.grids import PlanBuilder
from sweeps.ledger import Ledger
from sweeps.paper import SCALES, Cells
from sweeps.plans import build_plan
from tests.cli_helpers import spiced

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
            # The evaluations its report reads, each the paper cell's own stage.
            assert set(mine.stages) - set(by_name[twin].stages) == set()
            assert {"ppo", "eval/self-play", "eval/human-replay", "eval/realism"} <= set(
                mine.stages)
            assert all(by_name[twin].stages[role] == key for role, key in mine.stages.items())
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


# ------------------------------------------------------------------ a tiny sweep on real Ray


def _history(sweep: Path, key: str) -> list[dict]:
    path = sweep / "stages" / key / "out" / "run" / "history.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_the_grid_runs_beside_the_human_data_sweep_and_reports(finished_sweep, sweep_inputs,
                                                               tmp_path):
    """Added to a copy of the tiny human-data sweep (its scale: p in {0, 0.5}): the p = 0 cells
    are that sweep's cells and stay done; only the p = 0.5 cells' stages run."""
    store, scale = sweep_inputs
    sweep = tmp_path / "sweep"
    shutil.copytree(finished_sweep[0], sweep)
    before = set(Ledger(sweep).load_plan().stages)
    proc = spiced("sweep", "anchor-coplayers", store, "--scale", scale, "--out", sweep, "--add",
                  "--num-cpus", "2", "--json", timeout_s=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    plan = Ledger(sweep).load_plan()
    mine = [c for c in plan.cells if c.grid == "anchor-coplayers"]
    assert len(mine) == 4
    new = {k for c in mine for k in c.stages.values()} - before
    assert new and all(c.params["anchor_co_player_share"] == 0.5 for c in mine
                       if set(c.stages.values()) & new)
    summary = json.loads(proc.stdout)
    assert summary["ran"] == len(new) and summary["failed"] == 0
    for cell in mine:
        rows = _history(sweep, cell.stages["ppo"])
        driven = [r.get("anchor_driven_fraction", 0.0) for r in rows]
        # The anchor drove some slot-steps of the p = 0.5 runs and none of the others.
        assert (max(driven) > 0) == (cell.params["anchor_co_player_share"] > 0)
    report = tmp_path / "report"
    tables = spiced("report", "tables", sweep, "--out", report, timeout_s=600)
    assert tables.returncode == 0, tables.stderr
    text = (report / "tables.md").read_text()
    for label in ("p=0 · λ=0 (no anchor)", "p=0.5 · λ=0 (0.6 min anchor)",
                  "p=0.5 · λ=0.075 (0.6 min anchor)"):
        assert label in text
    figures = spiced("report", "figures", sweep, "--out", report, "--json", timeout_s=600)
    assert figures.returncode == 0, figures.stderr
    assert str(report / "anchor_coplayers.png") in json.loads(figures.stdout)["written"]
