"""Statistics across runs: per-run estimates summarised over seeds, paired
comparisons and the probability of improvement worked by hand, and degenerate intervals
marked instead of printed as zero widths."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from experiments.reports.comparisons import comparison_tables
from experiments.reports.figures import human_data_figure
from experiments.reports.layouts import collision_severity, human_data
from experiments.reports.render import markdown_table
from experiments.reports.report import build_report, render_report
from experiments.reports.runs import (
    across_runs,
    bounded,
    interquartile_mean,
    interval_width,
    probability_of_improvement,
    t_quantile,
    within_run,
)
from experiments.reports.stats import Estimate, clustered_mean
from experiments.reports.tables import format_estimate
from sweeps.results import load_study
from tests.sweep_factory import SweepWriter, episodes


def _hr_rows(collisions: list[float], delta_v: list[list[float]] | None = None) -> list[dict]:
    """One SDC episode per scene s0, s1, ... with these collision flags (at fault likewise)."""
    rows = []
    for i, value in enumerate(collisions):
        row = {"scenario_id": f"s{i}", "collision": value, "at_fault_collision": value,
               "score": 1.0 - value, "goal_reached": 1.0}
        if delta_v is not None:
            row["at_fault_delta_v_mps"] = delta_v[i]
        rows.append(row)
    return rows


def _sweep(root, runs: dict[tuple, list[float]], delta_v: dict | None = None):
    """A human-data sweep: runs[(minutes or None, seed)] = per-scene HR collision flags (self-
    play gets the same flags)."""
    w = SweepWriter(root)
    for (minutes, seed), flags in runs.items():
        kl = 0.075 if minutes else 0.0
        ppo = w.stage("ppo", {"kl_coef": kl, "seed": seed, "minutes": minutes})
        w.done(ppo)
        stages = {"ppo": ppo}
        for mode in ("self-play", "human-replay"):
            key = w.stage("eval", {"mode": mode, "seed": seed, "minutes": minutes},
                          {"policy": ppo})
            dv = (delta_v or {}).get((minutes, seed))
            w.eval_done(key, episodes(mode, _hr_rows(flags, dv)))
            stages[f"eval/{mode}"] = key
        name = (f"human-data/anchor={minutes}m/kl=0.075/seed={seed}" if minutes
                else f"human-data/kl=0/seed={seed}")
        w.cell(name, "human-data-scaling", {"anchor_minutes": minutes, "kl_coef": kl,
                                            "seed": seed}, stages)
    return load_study([w.write_plan()])


def test_two_seeds_whose_means_differ_widen_the_interval_against_the_pooled_one(tmp_path):
    """Seed 0 collides in 1 of 4 scenes (0.25), seed 1 in 3 of 4 (0.75).

    Across runs: mean 0.5; s = |0.75 - 0.25| / sqrt(2) = 0.3536, se = s / sqrt(2) = 0.25,
    half-width t(0.975, 1) * 0.25 = 12.706 * 0.25 = 3.177.
    Pooled over both seeds' episodes, clustered by scene: scene totals 2, 1, 1, 0 of 2 each,
    r = 4/8 = 0.5, residuals 1, 0, 0, -1, se = sqrt(4/3 * 2) / 8 = 0.2041, half-width
    t(0.975, 3) * 0.2041 = 3.182 * 0.2041 = 0.650: the run-to-run spread is invisible there.
    """
    study = _sweep(tmp_path / "sweep", {(30, 0): [1, 0, 0, 0], (30, 1): [1, 1, 1, 0]})
    (row,) = human_data(study).rows
    est = row.values["hr_collision"].estimate
    assert est.mean == pytest.approx(0.5) and est.runs == 2 and est.interval == "runs"
    assert est.se == pytest.approx(0.25)
    assert est.ci95 == pytest.approx((0.5 - 12.7062 * 0.25, 0.5 + 12.7062 * 0.25), abs=1e-3)
    frames = [study.reader.episodes(c.stage("eval/human-replay")) for c in study.cells]
    pooled = clustered_mean(pd.concat(frames, ignore_index=True), "collision")
    assert pooled.mean == pytest.approx(0.5)
    assert pooled.se == pytest.approx(math.sqrt(8 / 3) / 8)
    pooled_interval = within_run(pooled)
    assert interval_width(pooled_interval) == pytest.approx(2 * 3.1824 * pooled.se, rel=1e-3)
    assert interval_width(est) > interval_width(pooled_interval)
    # The table builder keeps the t-interval; the report cuts it to what a rate can be.
    assert "50.0 [-267.7, 367.7]" in markdown_table(human_data(study))
    report = build_report(study)
    assert "50.0 [0.0, 100.0]" in markdown_table(next(t for t in report.tables
                                                      if t.key == "human-data"))


def test_the_row_value_is_the_mean_of_run_estimates_not_of_pooled_episodes(tmp_path):
    # Seed 0 has 4 scenes (0.25), seed 1 only 2 of them (1.0): pooled 3/6 = 0.5, over runs
    # (0.25 + 1.0) / 2 = 0.625 - each run weighs once.
    study = _sweep(tmp_path / "sweep", {(30, 0): [1, 0, 0, 0], (30, 1): [1, 1]})
    (row,) = human_data(study).rows
    assert row.values["hr_collision"].estimate.mean == pytest.approx(0.625)


def test_paired_difference_and_probability_of_improvement_by_hand(tmp_path):
    """HR collision per scene (s0, s1, s2), one SDC episode each:

        lambda 0  seed 0: 1 1 0 (2/3)    seed 1: 1 0 0 (1/3)
        30 min    seed 0: 0 1 0 (1/3)    seed 1: 1 0 0 (1/3)

    Paired by seed over the same scenes: seed 0 1/3 - 2/3 = -1/3, seed 1 1/3 - 1/3 = 0.
    Mean -1/6; s = (1/3) / sqrt(2), se = s / sqrt(2) = 1/6; interval -1/6 ± 12.706 / 6.
    P(30 min better, fewer collisions) over the 4 run pairs: (1/3 vs 2/3) 1, (1/3 vs 1/3) 1/2,
    twice each: (1 + 0.5 + 1 + 0.5) / 4 = 0.75.
    """
    study = _sweep(tmp_path / "sweep", {(None, 0): [1, 1, 0], (None, 1): [1, 0, 0],
                                        (30, 0): [0, 1, 0], (30, 1): [1, 0, 0]})
    table = comparison_tables(study)["human-data"]
    (row,) = table.rows
    assert row.label == "30 min · λ=0.075 − λ=0 (no anchor)" and row.seeds == 2
    diff = row.values["d_hr_collision"].estimate
    assert diff.mean == pytest.approx(-1 / 6) and diff.se == pytest.approx(1 / 6)
    half = 12.7062 / 6
    assert diff.ci95 == pytest.approx((-1 / 6 - half, -1 / 6 + half), abs=1e-3)
    assert row.values["p_hr_collision"].estimate.mean == pytest.approx(0.75)
    # HR score is 1 - collision here: the same pairs, better when higher.
    assert row.values["p_hr_score"].estimate.mean == pytest.approx(0.75)
    assert row.values["d_hr_score"].estimate.mean == pytest.approx(1 / 6)
    # The paper's difference of its rows: reg. 30 min 2.0 % - unreg. 2.7 % = -0.7 pp.
    assert row.paper["d_hr_collision"].value == pytest.approx(-0.007)


def test_comparisons_cover_the_budget_steps(tmp_path):
    study = _sweep(tmp_path / "sweep", {(None, 0): [1, 1, 0], (10, 0): [0, 1, 0],
                                        (30, 0): [0, 0, 0]})
    labels = [r.label for r in comparison_tables(study)["human-data"].rows]
    assert labels == ["10 min · λ=0.075 − λ=0 (no anchor)", "30 min · λ=0.075 − λ=0 (no anchor)",
                      "30 min · λ=0.075 − 10 min · λ=0.075"]


def test_probability_of_improvement_formula():
    # Second [2, 3] against first [1, 2], higher better: 2>1 1, 2=2 1/2, 3>1 1, 3>2 1, so
    # 3.5 / 4; lower better: only the tie counts, 0.5 / 4.
    assert probability_of_improvement([1.0, 2.0], [2.0, 3.0], True) == pytest.approx(0.875)
    assert probability_of_improvement([1.0, 2.0], [2.0, 3.0], False) == pytest.approx(0.125)
    assert probability_of_improvement([], [1.0], True) is None


def test_iqm_only_with_five_runs():
    runs = [Estimate(v, 0.01, 10, 5) for v in (0.1, 0.2, 0.3, 0.4, 10.0)]
    # 25 % of 5 runs is cut as 1 from each end: mean(0.2, 0.3, 0.4).
    assert across_runs(runs).iqm == pytest.approx(0.3)
    assert interquartile_mean([1, 2, 3, 4, 5, 6, 7, 8]) == pytest.approx(4.5)
    assert across_runs(runs[:4]).iqm is None
    assert "(IQM 30.0)" in format_estimate(across_runs(runs), "percent")


def test_one_run_takes_its_interval_over_scenes():
    est = within_run(Estimate(0.4, 0.1, 20, 5))
    half = t_quantile(4) * 0.1
    assert est.ci95 == pytest.approx((0.4 - half, 0.4 + half)) and est.interval == "scenes"
    assert t_quantile(4) == pytest.approx(2.7764, abs=1e-4)


def test_degenerate_intervals_are_marked_not_printed_as_zero(tmp_path):
    # Fewer than 3 scenes behind a one-run interval.
    two = across_runs([Estimate(0.5, 0.5, 2, 2)])
    assert two.degenerate == "2 scenes" and two.ci95 is None
    assert format_estimate(two, "percent") == "50.0 [n/a: 2 scenes]"
    # Every run gave the same value: no zero-width interval.
    same = across_runs([Estimate(0.0, 0.0, 9, 3), Estimate(0.0, 0.0, 9, 3)])
    assert same.degenerate == "all equal" and same.ci95 is None
    assert format_estimate(same, "percent") == "0.0 [n/a: all equal]"
    assert format_estimate(within_run(Estimate(0.0, 0.0, 9, 3)), "percent") == (
        "0.0 [n/a: all equal]")
    # All at-fault events in one scene (of four): the event quantities say so.
    study = _sweep(tmp_path / "sweep", {(None, 0): [1, 0, 0, 0]},
                   {(None, 0): [[3.0, 9.0], [], [], []]})
    (row,) = collision_severity(study).rows
    assert row.values["mean_mps"].estimate.degenerate == "1 scene"
    assert row.values["mean_mps"].estimate.mean == pytest.approx(6.0)
    report = build_report(study)
    md = markdown_table(next(t for t in report.tables if t.key == "severity"))
    assert "6.00 [n/a: 1 scene]" in md and "± 0.0" not in md and "[6.00, 6.00]" not in md
    assert "n/a: no interval (1 scene" in md
    assert "6.00 [n/a: 1 scene]" in render_report(report, "md")


def test_a_rate_interval_on_the_logit_scale_stays_within_0_and_100_percent_by_hand():
    """Three runs at 5 %, 30 % and 10 % of 300 agent episodes each. The t-interval over the
    values is [-17.9 %, 47.9 %], below zero.
    On the logit scale: u_i = (x_i 300 + 1/2) / 301 = 0.051495, 0.300664, 0.101329;
    z_i = logit(u_i) = -2.91340, -0.84414, -2.18255; mean -1.98003, s = 1.04939,
    se = s / sqrt(3) = 0.60587, half = t(0.975, 2) 0.60587 = 4.30265 * 0.60587 = 2.60684;
    expit(-1.98003 -+ 2.60684) = 0.010082, 0.651766: [1.0 %, 65.2 %], the mean 15 % inside."""
    runs = [Estimate(x, 0.01, 300, 100) for x in (0.05, 0.30, 0.10)]
    plain = across_runs(runs)
    assert plain.ci95[0] < 0
    est = bounded(plain, 0.0, 1.0)
    assert est.ci95 == pytest.approx((0.010082, 0.651766), abs=2e-6)
    assert est.mean == pytest.approx(0.15) and est.scale == "logit"


def test_one_runs_rate_interval_uses_the_delta_method_on_the_logit_scale_by_hand():
    """One run at 2 % of 200 episodes over 100 scenes, se 0.015 (t-interval [-1.0 %, 5.0 %]).
    u = (0.02 200 + 1/2) / 201 = 0.0223881, z = logit(u) = -3.776585,
    se_z = 0.015 / (u (1 - u)) = 0.685344, t(0.975, 99) = 1.984217,
    expit(-3.776585 -+ 1.984217 * 0.685344) = 0.005844, 0.081907."""
    one = within_run(Estimate(0.02, 0.015, 200, 100))
    assert one.ci95[0] < 0
    assert bounded(one, 0.0, 1.0).ci95 == pytest.approx((0.005844, 0.081907), abs=2e-6)


def test_a_difference_of_rates_stays_within_plus_minus_100_points_and_keeps_its_mean():
    """Differences live in [-1, 1]: mapped to [0, 1] by (x + 1) / 2 before the logit. Runs
    that disagree strongly still give an interval inside the bounds holding the plain mean."""
    diffs = [Estimate(x, 0.05, 50, 20) for x in (-0.9, 0.8, 0.95)]
    est = bounded(across_runs(diffs), -1.0, 1.0)
    low, high = est.ci95
    assert -1.0 <= low <= est.mean <= high <= 1.0
    assert bounded(across_runs([Estimate(0.2, 0.0, 10, 5)] * 2), 0, 1).degenerate == "all equal"


def _bar_ends(ax) -> list[float]:
    """The y ends of every error bar drawn on a panel."""
    return [float(y) for c in ax.containers for seg in c.lines[2][0].get_segments()
            for y in seg[:, 1]]


def test_figure_bars_of_a_rate_stay_within_0_and_100_percent(tmp_path):
    """Three seeds at 0 %, 0 % and 25 % collision: the t-interval's bar would reach below
    zero (mean 8.3 %, half-width 4.30 * 14.4 / sqrt(3) = 35.9 points); the logit bar does not
    and still spans the mean."""
    flags = {0: [0, 0, 0, 0], 1: [0, 0, 0, 0], 2: [1, 0, 0, 0]}
    study = _sweep(tmp_path / "sweep", {(30, s): f for s, f in flags.items()})
    hr_collision = human_data_figure(study).axes[3]
    ends = _bar_ends(hr_collision)
    assert ends and min(ends) >= 0.0 and max(ends) <= 100.0
    assert min(ends) < 100 / 12 < max(ends)


def test_a_panel_without_variation_is_drawn_as_such(tmp_path):
    """Every run at 0 % collision: the panel shows 0-2 % with a note, not a 1e-17 axis."""
    study = _sweep(tmp_path / "sweep", {(30, 0): [0, 0, 0], (30, 1): [0, 0, 0]})
    hr_collision = human_data_figure(study).axes[3]
    assert hr_collision.get_ylim() == pytest.approx((0.0, 2.0))
    assert any("no variation" in t.get_text() for t in hr_collision.texts)
