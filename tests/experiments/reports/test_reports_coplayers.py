"""The anchor-coplayers table and figure on a synthetic sweep whose numbers are worked out by
hand (tests/sweep_factory.py's tiny records: two test scenes)."""

from __future__ import annotations

import json

import pytest

from experiments.reports.beyond_coplayers import coplayers_figure, coplayers_table
from experiments.reports.report import build_report, render_report
from sweeps.results import load_study
from tests.sweep_factory import SweepWriter, tiny_episodes

REALISM = {"baseline": (0.5, 0.7), "anchored": (0.6, 0.8)}


def _cell(w: SweepWriter, share: float, which: str) -> None:
    ppo = w.stage("ppo", {"kl_coef": 0.0, "anchor_co_player_share": share})
    w.done(ppo)
    stages = {"ppo": ppo}
    for mode in ("self-play", "human-replay"):
        stages[f"eval/{mode}"] = key = w.stage("eval", {"mode": mode}, {"policy": ppo})
        w.eval_done(key, tiny_episodes(which, mode))
    stages["eval/realism"] = real = w.stage("eval", {"mode": "realism"}, {"policy": ppo})
    scenes = [{"scenario_id": f"s{k}", "metametric": v} for k, v in enumerate(REALISM[which])]
    (w.out(real) / "realism.json").write_text(json.dumps({"scenes": scenes, "rollouts": 4}))
    w.done(real)
    w.cell(f"coplayers/share={share:g}/kl=0/seed=0", "anchor-coplayers",
           {"anchor_co_player_share": share, "anchor_minutes": 30 if share else None}, stages)


@pytest.fixture
def study(tmp_path):
    w = SweepWriter(tmp_path / "sweep", grids=("anchor-coplayers",))
    _cell(w, 0.5, "anchored")
    _cell(w, 0.0, "baseline")
    return load_study([w.write_plan()])


def test_the_table_has_a_row_per_share_and_lambda_worked_by_hand(study):
    table = coplayers_table(study)
    assert [r.label for r in table.rows] == ["p=0 · λ=0 (no anchor)",
                                             "p=0.5 · λ=0 (30 min anchor)"]
    base, shared = ({k: v.estimate.mean for k, v in r.values.items()} for r in table.rows)
    # Human-replay score: baseline s0 0, 0 and s1 1, 1 -> 0.5; anchored 1, 1, 1, 0 -> 0.75.
    assert (base["hr_score"], shared["hr_score"]) == (0.5, 0.75)
    # At-fault in human-replay: one of four in both; in self-play none (the records' default),
    # so the gap is +25 points in both rows.
    assert base["hr_at_fault"] == shared["hr_at_fault"] == 0.25
    assert base["sp_at_fault"] == 0.0 and base["gap"] == pytest.approx(0.25)
    # Realism: the mean over the two scenes.
    assert (base["metametric"], shared["metametric"]) == (pytest.approx(0.6),
                                                         pytest.approx(0.7))
    text = render_report(build_report(study), "md")
    assert "The anchor as a co-player" in text and "p=0.5 · λ=0 (30 min anchor)" in text


def test_the_figure_draws_each_panel_over_the_share(study):
    fig = coplayers_figure(study)
    axes = fig.axes
    assert len(axes) == 6
    hr_score = axes[1].lines[0]
    assert list(hr_score.get_xdata()) == [0.0, 0.5]
    assert list(hr_score.get_ydata()) == pytest.approx([50.0, 75.0])
    assert list(axes[5].lines[0].get_ydata()) == pytest.approx([0.6, 0.7])
    assert [t.get_text() for t in axes[0].get_legend().get_texts()] == ["λ=0"]


def test_no_cells_no_table_rows_and_no_figure(tmp_path):
    w = SweepWriter(tmp_path / "other")
    ppo = w.stage("ppo", {"kl_coef": 0.0})
    w.done(ppo)
    w.cell("human-data/kl=0/seed=0", "human-data-scaling", {}, {"ppo": ppo})
    study = load_study([w.write_plan()])
    assert coplayers_table(study).rows == () and coplayers_figure(study) is None
    assert any(a.startswith("anchor-coplayers") for a in build_report(study).absent)
