"""The map-scaling pilot grid: its plan (the map grid's stages plus an evaluation on each cell's
own training scenes, which no paper grid gets), and a smoke run added to the tiny finished sweep
whose training-scene evaluation rolls out exactly the scenes its PPO trained on."""

from __future__ import annotations

import json
import shutil

import pandas as pd
import pytest

from experiments.pipeline.specs import SpecError
from experiments.pipeline.vocabulary import TRAIN_SCENES_ROLE
from experiments.training.rl_run import training_scenes
from sweeps import paper
from sweeps.ledger import Ledger
from sweeps.paper import SCALES, Cells
from sweeps.plans import build_plan
from tests.cli_helpers import spiced

HELD_OUT = ("eval/self-play", "eval/human-replay")


def _plan(grid: str, scale: str = "smoke", seeds: int = 2, train_count: int | None = None):
    return build_plan(grid, SCALES[scale], range(seeds), "/data/store", "digest-0", train_count)


def test_cells_are_the_map_grids_with_a_training_scene_evaluation():
    plan = _plan("map-pilot")
    maps = {c.name.replace("map/", "map-pilot/", 1): c for c in _plan("map-scaling").cells}
    assert sorted(c.name for c in plan.cells) == sorted(maps)
    assert len(plan.cells) == 2 * 3 * 2  # seeds x counts x (lambda 0, anchored)
    for cell in plan.cells:
        # Every stage but the new evaluation is the map-scaling cell's (same key).
        shared = {r: k for r, k in cell.stages.items() if r != TRAIN_SCENES_ROLE}
        assert shared == {r: maps[cell.name].stages[r] for r in shared}
        assert set(cell.stages) - {"demos", "bc", "anchor-eval/human-replay"} == {
            "ppo", *HELD_OUT, TRAIN_SCENES_ROLE}
        assert cell.params == maps[cell.name].params
        ppo = plan.stages[cell.stages["ppo"]].spec.ppo
        held_out = plan.stages[cell.stages["eval/self-play"]].spec
        train = plan.stages[cell.stages[TRAIN_SCENES_ROLE]]
        # Self-play on the first min(n, eval_limit) training scenes, as the held-out one.
        assert (train.spec.mode, train.spec.split, train.spec.scenes) == (
            "self-play", "train", "store")
        assert train.spec.limit == min(ppo.train_scenarios, SCALES["smoke"].eval_limit)
        assert (train.spec.rollouts, train.spec.episode_steps) == (
            held_out.rollouts, held_out.episode_steps)
        assert held_out.split == "test"
        assert dict(train.inputs) == dict(plan.stages[cell.stages["eval/self-play"]].inputs)
    limits = sorted({plan.stages[c.stages[TRAIN_SCENES_ROLE]].spec.limit for c in plan.cells})
    assert limits == [4, 8]  # counts 4, 16, 64 with eval_limit 8


def test_a_count_of_every_training_scene_shares_the_unlimited_ppo_stage():
    plan = _plan("map-pilot", train_count=64)
    cell = next(c for c in plan.cells if c.name == "map-pilot/scenarios=64/kl=0/seed=0")
    assert plan.stages[cell.stages["ppo"]].spec.ppo.train_scenarios is None
    assert cell.params["train_scenarios"] == 64
    # None trains on every training scene; the evaluation still reads the first eval_limit.
    assert plan.stages[cell.stages[TRAIN_SCENES_ROLE]].spec.limit == 8


def test_no_paper_grid_plans_the_training_scene_evaluation():
    for grid in paper.GRIDS:
        plan = _plan(grid)
        assert all(TRAIN_SCENES_ROLE not in c.stages for c in plan.cells), grid
        assert all(n.spec.split == "test" for n in plan.stages.values()
                   if n.kind == "eval"), grid


def test_an_unknown_evaluation_role_names_the_known_ones():
    builder = paper.PlanBuilder("g", "smoke", "/s", "d")
    cells = Cells(builder, SCALES["smoke"])
    with pytest.raises(SpecError, match=f"unknown evaluation roles.*{TRAIN_SCENES_ROLE}"):
        cells.add("x", {}, {"seed": 0}, None, ("eval/nowhere",))


def test_smoke_run_adds_the_pilot_to_a_finished_sweep_and_writes_its_page(
        finished_sweep, sweep_inputs, tmp_path):
    """The tiny sweep's anchors are the pilot's: adding the grid runs its PPO and evaluation
    stages; the training-scene evaluation rolls out the scenes its PPO trained on."""
    store, scale = sweep_inputs
    sweep = shutil.copytree(finished_sweep[0], tmp_path / "sweep")
    done = set(Ledger(sweep).load_plan().stages)
    proc = spiced("sweep", "map-pilot", store, "--scale", scale, "--out", sweep, "--add",
                  "--num-cpus", "2", "--json", timeout_s=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    plan = Ledger(sweep).load_plan()
    pilot = [c for c in plan.cells if c.grid == "map-pilot"]
    assert len(pilot) == 2
    new = {k for c in pilot for k in c.stages.values()} - done
    assert summary["failed"] == 0 and summary["ran"] == len(new) > 0
    for cell in pilot:
        assert cell.stages["ppo"] in new
        if "anchor=" in cell.name:
            assert cell.stages["bc"] in done  # the human-data grid's anchor of the seed
        ppo = plan.stages[cell.stages["ppo"]].spec.ppo
        trained = [s.scenario_id for s in training_scenes(store, ppo)]
        records = sweep / "stages" / cell.stages[TRAIN_SCENES_ROLE] / "out/eval/episodes.parquet"
        evaluated = pd.read_parquet(records)["scenario_id"].unique().tolist()
        assert sorted(evaluated) == sorted(trained) and len(trained) == ppo.train_scenarios
    page = tmp_path / "page"
    proc = spiced("report", "map-pilot", sweep, "--out", page)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = (page / "index.md").read_text()
    assert "## Verdicts" in text and "gap: training − held-out (pp)" in text
    assert "2 scenes · λ=0 (no anchor)" in text and "Written by `spiced report map-pilot" in text
