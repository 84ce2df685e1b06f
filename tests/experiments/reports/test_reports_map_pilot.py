"""The map-scaling pilot's table, verdicts and page, worked by hand on a synthetic sweep."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import expit, logit, stdtrit

from experiments.reports.beyond_map_pilot import (
    TRAIN,
    difference,
    pilot_table,
    pilot_verdicts,
    verdict_word,
)
from experiments.reports.map_pilot_report import pilot_page
from experiments.reports.render import markdown_table
from experiments.reports.report import build_tables
from experiments.reports.stats import Estimate
from sim.data.store import write_store
from sweeps.results import load_study, store_label
from tests.scenario_factory import random_scenarios
from tests.sweep_factory import SweepWriter, column_rows, episodes, ppo_history

# Per (training scenes, seed), over four scenes with one agent each: the self-play score on
# the training scenes, on the held-out scenes, and the held-out human-replay at-fault flags.
LAMBDA0 = {
    (10, 0): ([1, 1, 1, 1], [0, 0, 0, 0], [1, 1, 0, 0]),      # gap 1.00, at-fault 0.50
    (10, 1): ([1, 1, 1, 0], [0, 0, 0, 0], [1, 0, 0, 0]),      # gap 0.75, at-fault 0.25
    (1000, 0): ([1, 0, 1, 0], [1, 0, 0, 0], [0, 0, 0, 0]),    # gap 0.25, at-fault 0
    (1000, 1): ([1, 1, 1, 0], [1, 1, 0, 0], [0, 0, 0, 0]),    # gap 0.25, at-fault 0
}
# The anchored setting ran one seed only.
ANCHORED = {(10, 0): ([1, 1, 0, 0], [0, 0, 0, 0], [1, 0, 0, 0]),
            (1000, 0): ([1, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0])}


def _scenes(prefix: str, values: list[int], column: str) -> list[dict]:
    return [r for k, v in enumerate(values)
            for r in column_rows(f"{prefix}{k}", **{column: [float(v)]})]


def _add_cell(w: SweepWriter, n: int, seed: int, anchored: bool, values) -> None:
    train, heldout, faults = values
    kl = 0.075 if anchored else 0.0
    ppo = w.stage("ppo", {"train_scenarios": n, "seed": seed, "kl_coef": kl})
    w.history_done(ppo, "run/history.jsonl", ppo_history(updates=4, score0=0.1 * seed))
    stages = {"ppo": ppo}
    for role, spec, mode, rows in (
            (TRAIN, {"split": "train", "limit": min(n, 4)}, "self-play",
             _scenes("train", train, "score")),
            ("eval/self-play", {"split": "test"}, "self-play", _scenes("test", heldout, "score")),
            ("eval/human-replay", {"split": "test"}, "human-replay",
             _scenes("test", faults, "at_fault_collision"))):
        key = w.stage("eval", {"mode": mode, **spec}, {"policy": ppo})
        w.eval_done(key, episodes(mode, rows))
        stages[role] = key
    label = "anchor=30m/kl=0.075" if anchored else "kl=0"
    w.cell(f"map-pilot/scenarios={n}/{label}/seed={seed}", "map-pilot",
           {"seed": seed, "train_scenarios": n, "kl_coef": kl,
            "anchor_minutes": 30.0 if anchored else None}, stages)


def _study(root, store="/synthetic/store"):
    w = SweepWriter(root, grids=("map-pilot",))
    w.plan["store"] = str(store)
    for anchored, table in ((False, LAMBDA0), (True, ANCHORED)):
        for (n, seed), values in table.items():
            _add_cell(w, n, seed, anchored, values)
    return load_study([w.write_plan()]), root


def _logit_interval(values, counts, low, high):
    """By hand: the t-interval over the runs' empirical logits on [low, high], mapped back."""
    u = (np.asarray(values) - low) / (high - low)
    z = logit((u * np.asarray(counts) + 0.5) / (np.asarray(counts) + 1.0))
    half = stdtrit(z.size - 1, 0.975) * z.std(ddof=1) / math.sqrt(z.size)
    return tuple(low + (high - low) * expit(z.mean() + s * half) for s in (-1, 1))


def test_pilot_table_by_hand(tmp_path):
    study, _ = _study(tmp_path / "sweep")
    table = pilot_table(study)
    labels = [r.label for r in table.rows]
    assert labels == ["10 scenes · λ=0 (no anchor)", "1000 scenes · λ=0 (no anchor)",
                      "10 scenes · 30 min · λ=0.075", "1000 scenes · 30 min · λ=0.075"]
    ten, thousand, ten_anchored, _ = table.rows
    v = {k: x.estimate for k, x in ten.values.items()}
    # Training-scene score (1 + 0.75) / 2, held-out 0, gap (1 + 0.75) / 2, at-fault (0.5 +
    # 0.25) / 2, each over two runs.
    assert v["train_score"].mean == pytest.approx(0.875)
    assert v["heldout_score"].mean == pytest.approx(0.0)
    assert v["generalization_gap"].mean == pytest.approx(0.875)
    assert v["generalization_gap"].runs == 2 and v["generalization_gap"].interval == "runs"
    assert v["hr_at_fault"].mean == pytest.approx(0.375)
    # 1000 scenes: gaps 0.5 - 0.25 and 0.75 - 0.5, every run the same: no interval.
    gap = thousand.values["generalization_gap"].estimate
    assert gap.mean == pytest.approx(0.25) and gap.degenerate == "all equal"
    # One anchored run: train 0.5, held-out 0, its interval over its own scenes.
    one = ten_anchored.values["generalization_gap"].estimate
    assert one.mean == pytest.approx(0.5) and one.runs == 1 and one.interval == "scenes"
    # The paper's 10-scene rows, unregularised and with the 30-minute anchor.
    assert ten.paper["hr_at_fault"].text == "14"
    assert ten_anchored.paper["hr_at_fault"].text == "14"
    assert "generalization_gap" not in ten.paper  # its gap is human-replay minus self-play


def test_gap_of_independent_scenes_adds_the_standard_errors():
    gap = difference(Estimate(0.2, 0.03, 40, 10), Estimate(0.9, 0.04, 50, 12))
    assert gap.mean == pytest.approx(0.7) and gap.se == pytest.approx(0.05)
    assert (gap.n, gap.n_scenarios) == (40, 10)
    assert difference(Estimate(0.2, None, 1, 1), Estimate(0.9, 0.04, 50, 12)).se is None


def test_pilot_verdicts_by_hand(tmp_path):
    study, _ = _study(tmp_path / "sweep")
    gap0, fault0, gap1, fault1 = pilot_verdicts(study)
    assert gap0.comparison == "1000 scenes · λ=0 (no anchor) − 10 scenes · λ=0 (no anchor)"
    # Gap change per seed: 0.25 - 1.0 and 0.25 - 0.75, on the logit scale of [-2, 2] with
    # n = 4 scenes per run; the t(1) interval holds 0.
    lo, hi = _logit_interval([-0.75, -0.5], [4, 4], -2.0, 2.0)
    assert f"-62.5 pp [{100 * lo:+.1f}, {100 * hi:+.1f}] over 2 seeds" == gap0.ours
    assert lo < 0 < hi and gap0.verdict == "not visible"
    # At-fault per seed over the same test scenes: 0 - 0.5 and 0 - 0.25.
    lo, hi = _logit_interval([-0.5, -0.25], [4, 4], -1.0, 1.0)
    assert fault0.ours == f"-37.5 pp [{100 * lo:+.1f}, {100 * hi:+.1f}] over 2 seeds"
    assert fault0.verdict == "not visible" and "14 %" in fault0.paper
    # One anchored seed: no interval across seeds, whatever its own interval says.
    assert gap1.verdict.startswith("not visible (fewer than 2 paired seeds")
    assert fault1.verdict.startswith("not visible (fewer than 2 paired seeds")
    assert "0.7 %" in fault1.paper


def _runs(mean: float, ci: tuple[float, float], runs: int = 3) -> Estimate:
    return Estimate(mean, 0.01, 100, 10, ci, runs, "runs")


def test_verdict_words():
    assert verdict_word(_runs(-0.1, (-0.2, -0.01))) == "effect visible"
    assert verdict_word(_runs(0.1, (0.01, 0.2))) == "reversed"
    assert verdict_word(_runs(-0.1, (-0.2, 0.05))) == "not visible"
    assert verdict_word(None) == "not measured yet"
    one = Estimate(-0.1, 0.01, 100, 10, (-0.2, -0.05), 1, "scenes")
    assert verdict_word(one).startswith("not visible (fewer than 2")


def test_the_report_shows_the_pilot_table_and_the_page_sets_sweeps_side_by_side(tmp_path):
    store = tmp_path / "store"
    write_store(random_scenarios(3), store,
                metadata={"generator": {"version": 3}})
    v3, v3_dir = _study(tmp_path / "v3", store)
    v1, v1_dir = _study(tmp_path / "v1", "/elsewhere/gen2000")
    assert store_label(v3_dir) == "generator v3 (store)"
    assert store_label(v1_dir) == "gen2000"
    (table,) = [t for t in build_tables(v3) if t.key == "map-pilot"]
    text = markdown_table(table)
    assert "gap: training − held-out (pp)" in text and "held-out HR at-fault (%)" in text
    assert "The generalization gap falls with more training scenes" in text
    page = pilot_page([("generator v3", v3), ("generator v1", v1)], "spiced report map-pilot",
                      "abc123")
    assert "`spiced report map-pilot` at git revision abc123" in page
    assert page.index("## Verdicts") < page.index("## generator v3") < page.index(
        "## generator v1")
    assert page.count("**not visible**") == 4  # two lambda-0 lines per generator
    assert "25.2 %" in page and "0.7 %" in page
    # Each generator's training table: one row per pilot configuration, final scores by hand
    # (the last 10 % of 4 updates is the last update: 0.1 s + 0.4 for seed s).
    assert page.count("PPO training: final score") == 2
    (runs,) = [t for t in build_tables(v3) if t.key == "training"]
    assert runs.rows[0].values["final"].estimate.mean == pytest.approx(0.45)
