"""Did each PPO run plateau: the final-score and last-quarter-gain windows worked by hand, the
training table's across-run values, and the training-curves figure's panel per configuration
with a line per seed."""

from __future__ import annotations

import pytest

from experiments.reports.figures import training_curves_figure
from experiments.reports.layouts import training
from experiments.reports.render import markdown_table
from experiments.reports.report import build_tables
from experiments.reports.training import plateau, window_score
from sweeps.results import load_study
from tests.sweep_factory import SweepWriter


def _history(scores: list[float], episodes: list[int] | None = None, step: int = 100):
    """One update per score, every `step` agent steps; `episodes` per update when given."""
    return [{"update": i + 1, "global_step": step * (i + 1), "score": s,
             **({"episodes": episodes[i]} if episodes else {})} for i, s in enumerate(scores)]


def test_window_score_weighs_updates_by_their_episodes_and_skips_unscored_ones():
    rows = _history([0.2, 0.8], episodes=[1, 3]) + [{"global_step": 300}]
    # (0.2 * 1 + 0.8 * 3) / 4 = 0.65; the update at 300 logged no score and weighs nothing.
    assert window_score(rows, 0, 300) == pytest.approx(0.65)
    assert window_score(rows, 100, 200) == pytest.approx(0.8)  # (start, end]
    assert window_score(rows, 200, 300) is None


def test_plateau_windows_by_hand():
    """20 updates of 100 steps, T = 2000: final window (1800, 2000] = updates 19, 20; the
    window a quarter earlier (1300, 1500] = updates 14, 15."""
    scores = [0.01 * i for i in range(1, 21)]  # update u scores 0.01 u
    summary = plateau(_history(scores))
    assert summary.steps == 2000
    assert summary.final_score == pytest.approx((0.19 + 0.20) / 2)
    assert summary.gain == pytest.approx((0.19 + 0.20) / 2 - (0.14 + 0.15) / 2)
    flat = plateau(_history([0.5] * 20))
    assert flat.final_score == pytest.approx(0.5) and flat.gain == pytest.approx(0.0)
    assert plateau([]) is None


def _sweep(root, runs: dict[int, list[float]]):
    """A human-data sweep of lambda-0 cells, one per seed, with these training scores."""
    w = SweepWriter(root)
    for seed, scores in runs.items():
        ppo = w.stage("ppo", {"kl_coef": 0.0, "seed": seed})
        w.history_done(ppo, "run/history.jsonl", _history(scores))
        w.cell(f"human-data/kl=0/seed={seed}", "human-data-scaling", {"seed": seed},
               {"ppo": ppo})
    return load_study([w.write_plan()])


def test_training_table_across_two_seeds(tmp_path):
    """Seed 0 flat at 0.5 (gain 0); seed 1 rising 0.01 per update (final 0.195, gain 0.05).
    Final: mean 0.3475, s = |0.5 - 0.195| / sqrt(2), half-width t(0.975, 1) s / sqrt(2)."""
    study = _sweep(tmp_path / "sweep", {0: [0.5] * 20, 1: [0.01 * i for i in range(1, 21)]})
    (row,) = training(study).rows
    assert row.label == "human-data-scaling: λ=0 (no anchor)" and row.seeds == 2
    final = row.values["final"].estimate
    assert final.mean == pytest.approx((0.5 + 0.195) / 2) and final.runs == 2
    half = 12.7062 * abs(0.5 - 0.195) / 2
    assert final.ci95 == pytest.approx((final.mean - half, final.mean + half), abs=1e-3)
    assert row.values["gain"].estimate.mean == pytest.approx(0.025)
    assert row.values["largest_gain"].estimate.mean == pytest.approx(0.05)
    assert row.values["largest_gain"].estimate.ci95 is None
    assert row.values["steps"].estimate.mean == 2000


def test_training_table_in_the_report_says_what_it_is(tmp_path):
    study = _sweep(tmp_path / "sweep", {0: [0.5] * 20})
    (table,) = [t for t in build_tables(study) if t.key == "training"]
    text = markdown_table(table)
    assert "final training score (%)" in text and "last-quarter gain (pp)" in text
    assert "| 1 ‡ |" in text and "‡ 1 run: its value alone" in text
    assert "episodes that ended" in text and "training curves as figures" in text
    assert "t-interval over its scenes" not in text  # the generic one-run line does not apply


def test_training_curves_one_panel_per_configuration_one_line_per_seed(tmp_path):
    w = SweepWriter(tmp_path / "sweep")
    for seed in (0, 1):
        for kl in (0.0, 0.075):
            ppo = w.stage("ppo", {"kl_coef": kl, "seed": seed})
            rows = [{**r, "kl_to_anchor": 0.1} if kl else r for r in _history([0.1, 0.2])]
            w.history_done(ppo, "run/history.jsonl", rows)
            w.cell(f"c/kl={kl}/seed={seed}", "human-data-scaling",
                   {"seed": seed, "kl_coef": kl, "anchor_minutes": 30 if kl else None},
                   {"ppo": ppo})
    fig = training_curves_figure(load_study([w.write_plan()]))
    base_ax, anchored_ax, kl_ax = fig.axes
    for ax in (base_ax, anchored_ax):
        assert [ln.get_label() for ln in ax.lines] == ["seed 0", "seed 1"]
    assert base_ax.lines[1].get_color() == anchored_ax.lines[1].get_color()
    assert base_ax.lines[0].get_color() != base_ax.lines[1].get_color()
    assert len(kl_ax.lines) == 2
