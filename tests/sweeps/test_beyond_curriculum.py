"""The curriculum grid: its plan (uniform cells are the paper grids' stages), its table worked
by hand on a synthetic sweep, and a smoke run added to the tiny finished sweep."""

from __future__ import annotations

import json
import shutil

import pytest

from experiments.reports.beyond_curriculum import (
    curriculum_figure,
    curriculum_table,
    steps_to_reach,
)
from experiments.reports.render import markdown_table
from experiments.reports.report import build_tables
from sweeps.ledger import Ledger
from sweeps.paper import SCALES
from sweeps.plans import build_plan
from sweeps.results import load_study
from tests.cli_helpers import spiced
from tests.sweep_factory import SweepWriter, column_rows, episodes


def _plan(grid: str, scale: str = "smoke", seeds: int = 2):
    return build_plan(grid, SCALES[scale], range(seeds), "/data/store", "digest-0")


def _cells(plan) -> dict:
    return {c.name: c for c in plan.cells}


def test_plan_names_samplers_and_shares_the_uniform_cells_with_the_paper_grids():
    plan = _plan("curriculum")
    cells = _cells(plan)
    assert sorted(cells) == sorted(
        f"curriculum/sampler={s}/{a}/seed={seed}" for seed in (0, 1)
        for s in ("uniform", "failure") for a in ("kl=0", "anchor=4m/kl=0.075"))
    kl = _cells(_plan("kl-coef"))
    for seed in (0, 1):
        uniform0 = cells[f"curriculum/sampler=uniform/kl=0/seed={seed}"]
        uniform = cells[f"curriculum/sampler=uniform/anchor=4m/kl=0.075/seed={seed}"]
        failure = cells[f"curriculum/sampler=failure/anchor=4m/kl=0.075/seed={seed}"]
        # Same work, same stages: the uniform sampler's default is not keyed.
        assert uniform0.stages["ppo"] == kl[f"kl/kl=0/anchor=none/seed={seed}"].stages["ppo"]
        # Its stages are the paper cell's (the evaluations it reads: human-replay).
        paper_cell = kl[f"kl/kl=0.075/anchor=4m/seed={seed}"].stages
        assert set(uniform.stages) == {"demos", "bc", "anchor-eval/human-replay", "ppo",
                                       "eval/human-replay"}
        assert all(paper_cell[role] == key for role, key in uniform.stages.items())
        # The failure cell trains on the same anchor with the failure sampler.
        assert failure.stages["bc"] == uniform.stages["bc"]
        assert failure.stages["ppo"] != uniform.stages["ppo"]
        ppo = plan.stages[failure.stages["ppo"]].spec.ppo
        assert (ppo.scene_sampler, ppo.kl_coef, ppo.seed) == ("failure", 0.075, seed)
        assert failure.params["scene_sampler"] == "failure"
        assert "eval/human-replay" in failure.stages
    # At the small scale the uniform lambda-0 cell is the human-data grid's.
    small = _cells(_plan("curriculum", "small", 1))
    human = _cells(_plan("human-data-scaling", "small", 1))
    assert small["curriculum/sampler=uniform/kl=0/seed=0"].stages["ppo"] == \
        human["human-data/anchor=none/kl=0/seed=0"].stages["ppo"]


def _history(scores: list[float]) -> list[dict]:
    return [{"update": i + 1, "global_step": 100 * (i + 1), "score": s}
            for i, s in enumerate(scores)]


def test_steps_to_reach_by_hand():
    # Scores 0.05 u at update u (step 100 u), window 200 steps = the last two updates:
    # update 10: (0.45 + 0.5) / 2 = 0.475 < 0.5; update 11: (0.5 + 0.55) / 2 = 0.525.
    rows = _history([0.05 * u for u in range(1, 21)])
    assert steps_to_reach(rows, 0.5, 200) == 1100
    assert steps_to_reach(rows, 0.99, 200) is None
    # Update 1's window (-100, 100] holds update 1 alone.
    assert steps_to_reach(rows, 0.05, 200) == 100


def _synthetic(root):
    """lambda 0, two seeds. Uniform: flat 0.5 (seed 0), flat 0.9 (seed 1). Failure: rising
    0.05 per update (seed 0: reaches 0.5 at step 1100), flat 0.3 (seed 1: never reaches 0.9).
    Human-replay at-fault over four scenes: uniform 1/4 and 0/4, failure 0/4 and 2/4."""
    w = SweepWriter(root, grids=("curriculum",))
    scores = {("uniform", 0): [0.5] * 20, ("uniform", 1): [0.9] * 20,
              ("failure", 0): [0.05 * u for u in range(1, 21)], ("failure", 1): [0.3] * 20}
    faults = {("uniform", 0): [1, 0, 0, 0], ("uniform", 1): [0, 0, 0, 0],
              ("failure", 0): [0, 0, 0, 0], ("failure", 1): [1, 1, 0, 0]}
    for (sampler, seed), rows in scores.items():
        ppo = w.stage("ppo", {"scene_sampler": sampler, "seed": seed})
        w.history_done(ppo, "run/history.jsonl", _history(rows))
        hr = w.stage("eval", {"mode": "human-replay", "seed": seed}, {"policy": ppo})
        table = [r for k, f in enumerate(faults[(sampler, seed)])
                 for r in column_rows(f"s{k}", at_fault_collision=[float(f)],
                                      collision=[float(f)])]
        w.eval_done(hr, episodes("human-replay", table))
        w.cell(f"curriculum/sampler={sampler}/kl=0/seed={seed}", "curriculum",
               {"seed": seed, "scene_sampler": sampler},
               {"ppo": ppo, "eval/human-replay": hr})
    return load_study([w.write_plan()])


def test_curriculum_table_by_hand(tmp_path):
    study = _synthetic(tmp_path / "sweep")
    uniform, failure = curriculum_table(study).rows
    assert uniform.label.startswith("uniform sampler") and failure.label.startswith("failure")
    # Uniform runs reach their own final score at their first update (flat curves).
    assert uniform.values["steps_to_target"].estimate.mean == 100
    assert uniform.values["not_reached"].estimate.mean == 0
    # Failure: seed 0 at 1100 (the one seed that reaches), seed 1 not reached.
    assert failure.values["steps_to_target"].estimate.mean == 1100
    assert failure.values["not_reached"].estimate.mean == 1
    # Final scores: failure seed 0 (0.95 + 1.0) / 2 = 0.975, seed 1 0.3: mean 0.6375.
    assert failure.values["final"].estimate.mean == pytest.approx(0.6375)
    # At-fault: uniform (0.25 + 0) / 2, failure (0 + 0.5) / 2, each with a 2-run interval.
    assert uniform.values["hr_at_fault"].estimate.mean == pytest.approx(0.125)
    assert failure.values["hr_at_fault"].estimate.mean == pytest.approx(0.25)
    assert failure.values["hr_at_fault"].estimate.runs == 2
    (table,) = [t for t in build_tables(study) if t.key == "curriculum"]
    text = markdown_table(table)
    assert "steps to the uniform final score" in text and "HR at-fault (%)" in text
    assert "seed 0: 1,100; seed 1: not reached" in text
    fig = curriculum_figure(study)
    assert fig is not None and len(fig.axes) == 2


def test_no_curriculum_cells_no_figure_and_the_table_is_absent(tmp_path):
    w = SweepWriter(tmp_path / "sweep")
    w.cell("human-data/kl=0/seed=0", "human-data-scaling", {}, {})
    study = load_study([w.write_plan()])
    assert curriculum_figure(study) is None and curriculum_table(study).rows == ()


def test_smoke_run_adds_the_failure_cells_to_a_finished_sweep(finished_sweep, sweep_inputs,
                                                              tmp_path):
    """The tiny sweep's lambda-0 and anchored cells are this grid's uniform cells: adding the
    grid runs the failure sampler's PPO and evaluation stages only, then reports them."""
    store, scale = sweep_inputs
    sweep = shutil.copytree(finished_sweep[0], tmp_path / "sweep")
    done = set(Ledger(sweep).load_plan().stages)
    proc = spiced("sweep", "curriculum", store, "--scale", scale, "--out", sweep, "--add",
                  "--num-cpus", "2", "--json", timeout_s=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    plan = Ledger(sweep).load_plan()
    failure = [c for c in plan.cells if c.params.get("scene_sampler") == "failure"]
    new = {k for c in failure for k in c.stages.values()} - done
    assert summary["failed"] == 0 and summary["ran"] == len(new) > 0
    for cell in plan.cells:
        if cell.params.get("scene_sampler") == "uniform":
            assert set(cell.stages.values()) <= done
    history = sweep / "stages" / failure[0].stages["ppo"] / "out"
    rows = [json.loads(line) for p in history.rglob("history.jsonl")
            for line in p.read_text().splitlines()]
    assert rows and all("sampler_entropy_bits" in r for r in rows)
    report = tmp_path / "report"
    tables = spiced("report", "tables", sweep, "--out", report)
    assert tables.returncode == 0, tables.stderr[-2000:]
    text = next(report.glob("tables.*")).read_text()
    assert "Scenario curriculum" in text and "failure sampler" in text
    figures = spiced("report", "figures", sweep, "--out", report / "figures")
    assert figures.returncode == 0, figures.stderr[-2000:]
    assert (report / "figures" / "curriculum.png").exists()
