"""The convention-switch grid: its plan (cells, stages, what they train and measure on, the
anchor shared with the paper grids) and a tiny end-to-end sweep on real Ray, reported."""

from __future__ import annotations

import json

from sweeps.paper import SCALES
from sweeps.plans import build_plan
from tests.cli_helpers import spiced


def _plan(seeds: int = 2, scale: str = "smoke", grid: str = "convention-switch"):
    return build_plan(grid, SCALES[scale], range(seeds), "/data/store", "digest-0")


def test_cells_and_what_they_train_and_measure_on():
    plan = _plan()
    assert [c.name for c in plan.cells] == [
        "convention/kl=0/anchor=none/seed=0", "convention/kl=0.075/anchor=4m/seed=0",
        "convention/kl=0/anchor=none/seed=1", "convention/kl=0.075/anchor=4m/seed=1"]
    scale = SCALES["smoke"]
    for cell in plan.cells:
        ppo = plan.stages[cell.stages["ppo"]].spec.ppo
        assert ppo.training_scenes == "either-way"
        assert ppo.train_scenarios == scale.convention_train_scenes
        assert ppo.kl_coef == cell.params["kl_coef"] and ppo.seed == cell.params["seed"]
        side = plan.stages[cell.stages["eval/either-way"]]
        assert side.spec.scenes == "either-way" and side.spec.mode == "self-play"
        assert side.spec.limit == scale.convention_eval_scenes
        assert side.spec.split == "test"  # held out: the test seed, not the training one
        replay = plan.stages[cell.stages["eval/human-replay"]].spec
        assert replay.scenes == "store" and replay.mode == "human-replay"
        anchored = ppo.kl_coef > 0
        assert ("bc" in cell.stages) == anchored
        assert (plan.stages[cell.stages["ppo"]].inputs.get("anchor") is not None) == anchored
    ppo_keys = {c.stages["ppo"] for c in plan.cells}
    assert len(ppo_keys) == 4


def test_the_anchor_is_the_paper_grids_reference_anchor():
    conv, hd = _plan(), _plan(grid="human-data-scaling")
    mine = next(c for c in conv.cells if c.name == "convention/kl=0.075/anchor=4m/seed=1")
    theirs = next(c for c in hd.cells if c.name == "human-data/anchor=4m/kl=0.075/seed=1")
    for role in ("demos", "bc", "anchor-eval/human-replay"):
        assert mine.stages[role] == theirs.stages[role]
    assert mine.stages["ppo"] != theirs.stages["ppo"]


def test_small_scale_plans_with_a_cost(sweep_inputs, tmp_path):
    store, _ = sweep_inputs
    proc = spiced("sweep", "convention-switch", store, "--scale", "small", "--seeds", "2",
                  "--out", tmp_path / "plan", "--plan", "--allow-short")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "convention/kl=0.075/anchor=30m/seed=1" in proc.stdout and "to run:" in proc.stdout
    assert "either-way scenes" in proc.stdout


def _tiny_scale(base: str) -> str:
    """The sweep tests' tiny scale with a handful of either-way scenes."""
    head, tables = base.split("[bc]", 1)
    return head + "convention_train_scenes = 3\nconvention_eval_scenes = 2\n[bc]" + tables


def test_tiny_sweep_runs_and_reports(sweep_inputs, tmp_path):
    store, scale = sweep_inputs
    tiny = tmp_path / "tiny.toml"
    tiny.write_text(_tiny_scale(scale.read_text()))
    out = tmp_path / "sweep"
    proc = spiced("sweep", "convention-switch", store, "--scale", tiny, "--out", out,
                  "--num-cpus", "2", "--json", timeout_s=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["failed"] == 0 and summary["ran"] == 9
    side = [json.loads(p.read_text())["metrics"]["driving_side"]
            for p in (out / "stages").glob("*/done.json")
            if "driving_side" in json.loads(p.read_text())["metrics"]]
    assert len(side) == 2 and all(len(s["shares"]) == 2 for s in side)
    reports = tmp_path / "reports"
    proc = spiced("report", "tables", out, "--out", reports)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = next(reports.glob("tables.*")).read_text()
    assert "Convention switch" in text and "λ=0 (no anchor) · seed 0" in text
    assert "λ=0.075 (reference anchor) · across seeds" in text
    proc = spiced("report", "figures", out, "--out", reports)
    assert proc.returncode == 0, proc.stderr[-2000:]
