"""Reports: clustered estimates by hand, the paper's table layouts, renderers, completeness,
figures (inspected as matplotlib objects) and the `spiced report` command line."""

from __future__ import annotations

import csv
import io
import json
import math
import re

import numpy as np
import pandas as pd
import pytest

from experiments.reports.figures import (
    anchor_curves_figure,
    delta_v_figure,
    human_data_figure,
    map_scaling_figure,
    training_curves_figure,
)
from experiments.reports.layouts import (
    INTERACTIVE,
    anchors,
    displacement,
    human_data,
    map_scaling,
    realism,
    single_vs_multi,
)
from experiments.reports.records import StageRecord
from experiments.reports.render import (
    Report,
    latex,
    latex_escape,
    latex_table,
    markdown,
    markdown_table,
)
from experiments.reports.report import build_report, render_report
from experiments.reports.stats import clustered_mean, paired_gap, severity, survival
from experiments.reports.tables import Column, Row, Table, Value
from sweeps.results import SweepError, load_study, read_plan
from tests.cli_helpers import assert_clean_error, spiced, tree_digest
from tests.sweep_factory import (
    ANCHORED,
    SweepWriter,
    column_rows,
    episodes,
    fit_summary,
    ppo_history,
    tiny_episodes,
    write_map_sweep,
    write_tiny_sweep,
)


def frame(rows: list[dict]) -> pd.DataFrame:
    return episodes("human-replay", rows).to_pandas()


# ------------------------------------------------------------------ estimates worked by hand


def test_clustered_mean_weights_each_scenario_once_and_drops_invalid_rows():
    # s0: 1, 0, 0 -> 1/3; s1: 1 (and a NaN row, not valid) -> 1; s2: 0, 0 -> 0.
    f = frame([{"scenario_id": "s0", "collision": v} for v in (1.0, 0.0, 0.0)]
              + [{"scenario_id": "s1", "collision": 1.0}, {"scenario_id": "s1",
                                                           "collision": math.nan}]
              + [{"scenario_id": "s2", "collision": 0.0}] * 2)
    est = clustered_mean(f, "collision", "scenes")
    # mean (1/3 + 1 + 0)/3 = 4/9; deviations -1/9, 5/9, -4/9: variance (1+25+16)/81/2 = 21/81;
    # se = sqrt(21)/9/sqrt(3) = sqrt(7)/9.
    assert est.mean == pytest.approx(4 / 9)
    assert est.se == pytest.approx(math.sqrt(7) / 9)
    assert (est.n, est.n_scenarios) == (6, 3)
    # The pooled per-agent mean (2/6) differs: here the scenario is the unit.
    assert est.mean != pytest.approx(2 / 6)
    # Agent-weighted (the default): r = 2/6; residuals Y_s - r N_s = 0, 2/3, -2/3;
    # se^2 = 3/2 * (8/9) / 6^2 = 1/27.
    pooled = clustered_mean(f, "collision")
    assert pooled.mean == pytest.approx(1 / 3)
    assert pooled.se == pytest.approx(1 / math.sqrt(27))
    assert (pooled.n, pooled.n_scenarios) == (6, 3)


def test_clustered_mean_of_one_scenario_has_no_standard_error():
    est = clustered_mean(frame([{"scenario_id": "s0", "ade": 2.0}]), "ade")
    assert (est.mean, est.se, est.n_scenarios) == (2.0, None, 1)
    assert clustered_mean(frame([{"scenario_id": "s0", "ade": math.nan}]), "ade") is None


def test_paired_gap_uses_shared_scenarios():
    first = frame([{"scenario_id": s, "at_fault_collision": v}
                   for s, v in (("a", 0.0), ("b", 0.5), ("c", 1.0))])
    second = frame([{"scenario_id": s, "at_fault_collision": v}
                    for s, v in (("a", 1.0), ("b", 0.5), ("z", 0.0))])
    est = paired_gap(first, second, "at_fault_collision", "scenes")
    # shared a, b: differences 1.0 and 0.0 -> mean 0.5, se |1 - 0| / 2 = 0.5
    assert (est.mean, est.se, est.n_scenarios) == (0.5, 0.5, 2)
    # Pooled: 0.75 - 0.25 = 0.5; influences (1 - .75)/2 - (0 - .25)/2 = 0.25 and -0.25:
    # se = sqrt(2 * 2 * 0.0625) = 0.5 (one agent per scene: the same as scene-weighted).
    pooled = paired_gap(first, second, "at_fault_collision")
    assert pooled.mean == pytest.approx(0.5) and pooled.se == pytest.approx(0.5)


def test_severity_by_hand():
    # events: s0 0.3 and 3.0 m/s, s1 10.0 m/s, s2 none.
    f = frame([{"scenario_id": "s0", "at_fault_delta_v_mps": [0.3, 3.0]},
               {"scenario_id": "s1", "at_fault_delta_v_mps": [10.0]},
               {"scenario_id": "s2", "at_fault_delta_v_mps": []}])
    sev = severity(f)
    assert sev["events"].mean == 3 and sev["max_mps"].mean == 10.0
    assert sev["mean_mps"].mean == pytest.approx(13.3 / 3)
    # 1 mph = 0.447 m/s, 5 mph = 2.235 m/s, 15 mph = 6.706 m/s
    assert sev["share_above_1mph"].mean == pytest.approx(2 / 3)
    assert sev["share_above_5mph"].mean == pytest.approx(2 / 3)
    assert sev["share_above_15mph"].mean == pytest.approx(1 / 3)
    # Linearised ratio: totals 3.3, 10, 0; counts 2, 1, 0; r = 13.3/3;
    # residuals 3.3 - 2r, 10 - r, 0; se = sqrt(3/2 * sum^2) / 3.
    r = 13.3 / 3
    expected = math.sqrt(1.5 * ((3.3 - 2 * r) ** 2 + (10 - r) ** 2)) / 3
    assert sev["mean_mps"].se == pytest.approx(expected)
    # shares above 15 mph: totals 0, 1, 0; r = 1/3; residuals -2/3, 2/3, 0
    assert sev["share_above_15mph"].se == pytest.approx(math.sqrt(1.5 * 8 / 9) / 3)


def test_severity_without_events():
    sev = severity(frame([{"scenario_id": "s0"}]))
    assert sev["events"].mean == 0 and sev["mean_mps"] is None and sev["max_mps"] is None


def test_survival_points():
    x, above = survival(np.array([3.0, 1.0, 2.0, 2.0]))
    assert x.tolist() == [1.0, 2.0, 2.0, 3.0]
    assert above.tolist() == [0.75, 0.25, 0.25, 0.0]


# ------------------------------------------------------------------ tables of a tiny sweep


@pytest.fixture
def tiny(tmp_path):
    return write_tiny_sweep(tmp_path / "sweep")


def _row(table: Table, label: str) -> Row:
    return next(r for r in table.rows if r.label == label)


def test_human_data_table_against_hand_computed_values(tiny):
    table = human_data(load_study([tiny]))
    assert [r.label for r in table.rows] == ["λ=0 (no anchor)", "30 min · λ=0.075"]
    # (mean, se) by hand from tests/sweep_factory.TINY (two scenarios; se = |m0 - m1| / 2).
    expected = {
        "30 min · λ=0.075": {"sp_collision": (.25, .25), "sp_offroad": (.25, .25),
                             "sp_progress": (.85, .15), "hr_score": (.75, .25),
                             "hr_collision": (.25, .25), "hr_at_fault": (.25, .25),
                             "hr_offroad": (0, 0), "hr_progress": (.875, .125)},
        "λ=0 (no anchor)": {"sp_collision": (.75, .25), "sp_offroad": (0, 0),
                            "sp_progress": (.5, 0), "hr_score": (.5, .5),
                            "hr_collision": (.5, .5), "hr_at_fault": (.25, .25),
                            "hr_offroad": (0, 0), "hr_progress": (.75, .25)},
    }
    for label, columns in expected.items():
        row = _row(table, label)
        for key, (mean, se) in columns.items():
            est = row.values[key].estimate
            assert (est.mean, est.se) == (pytest.approx(mean), pytest.approx(se)), (label, key)
            assert not row.values[key].incomplete
        assert row.missing == ()


EXPECTED_MARKDOWN = """\
### Human data: anchor budget vs self-play (SP) and human-replay (HR)

|  | runs | SP collision (%) | SP collision (%), paper | SP off-road (%) | SP off-road (%), paper \
| SP route progress (%) | SP route progress (%), paper | HR score (%) | HR score (%), paper \
| HR collision (%) | HR collision (%), paper | HR at-fault (%) | HR at-fault (%), paper \
| HR off-road (%) | HR off-road (%), paper | HR route progress (%) | HR route progress (%), paper \
| HR completion (%) | HR safe task completion | HR safe task completion, paper |
|:---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|
| λ=0 (no anchor) | 1 ‡ | 75.0 [n/a: 2 scenes] | 1.0 ± 0.4 | **0.0 [n/a: 2 scenes]** | 0.2 ± 0.2 \
| 50.0 [n/a: 2 scenes] | 99.9 ± 0.1 | 50.0 [n/a: 2 scenes] | 96.7 ± 0.6 | 50.0 [n/a: 2 scenes] \
| 2.7 ± 0.5 | **25.0 [n/a: 2 scenes]** | 2.1 ± 0.5 | **0.0 [n/a: 2 scenes]** | 0.6 ± 0.2 \
| 75.0 [n/a: 2 scenes] | 100.0 ± 0.0 | **100.0 [n/a: 2 scenes]** | **0.750 [n/a: 2 scenes]** \
| 0.979 |
| 30 min · λ=0.075 | 1 ‡ | **25.0 [n/a: 2 scenes]** | 0.2 ± 0.1 | 25.0 [n/a: 2 scenes] | 0.5 ± 0.2 \
| **85.0 [n/a: 2 scenes]** | 99.3 ± 0.3 | **75.0 [n/a: 2 scenes]** | 96.8 ± 0.6 \
| **25.0 [n/a: 2 scenes]** | 2.0 ± 0.4 | **25.0 [n/a: 2 scenes]** | 0.7 ± 0.3 \
| **0.0 [n/a: 2 scenes]** | 1.4 ± 0.4 | **87.5 [n/a: 2 scenes]** | 99.8 ± 0.1 \
| **100.0 [n/a: 2 scenes]** | **0.750 [n/a: 2 scenes]** | 0.994 |

Sample per cell: eval/self-play 2 scenes × 1 rollout; eval/human-replay 2 scenes × 2 rollouts. \
Events at evaluation: continue at collision, continue at off-road.
"""


def test_markdown_of_the_tiny_sweep(tiny):
    assert markdown_table(human_data(load_study([tiny]))) == EXPECTED_MARKDOWN


def test_severity_and_map_scaling_tables(tiny, tmp_path):
    report = build_report(load_study([tiny]))
    severity_table = next(t for t in report.tables if t.key == "severity")
    base = _row(severity_table, "λ=0 (no anchor)").values
    assert base["events"].estimate.mean == 2 and base["max_mps"].estimate.mean == 10.0
    assert base["mean_mps"].estimate.mean == pytest.approx(5.15)
    assert base["share_above_15mph"].estimate.mean == 0.5
    table = map_scaling(load_study([write_map_sweep(tmp_path / "map")]))
    assert [r.label for r in table.rows] == ["10 scenes · λ=0 (no anchor)",
                                             "100 scenes · λ=0 (no anchor)"]
    # Gap HR - SP at-fault per scenario: self-play has none; human-replay 0.5 and 0 -> 0.25.
    for row in table.rows:
        gap = row.values["gap"].estimate
        assert (gap.mean, gap.se) == (pytest.approx(0.25), pytest.approx(0.25))


def test_anchor_table_has_per_head_accuracy_and_the_papers_number(tiny):
    table = anchors(load_study([tiny]))
    (row,) = table.rows
    assert row.label == "30 min"
    assert [row.values[f"top1_{h}"].estimate.mean for h in range(3)] == \
        pytest.approx([0.40, 0.41, 0.42])
    assert row.values["within5"].estimate.mean == pytest.approx(0.81)
    # The paper's BC anchors table: 30 min (0.5 h) top-1 36.1 %, within-5 87.3 %, HR score
    # 0.371 ± 0.011; its columns without one of ours (route, loss) are not shown.
    assert set(row.paper) == {"top1", "within5", "closed_loop_score"}
    assert row.paper["within5"].value == pytest.approx(0.873)
    assert row.paper["within5"].source == "BC anchors table"
    assert row.paper["closed_loop_score"].se == pytest.approx(0.011)
    assert row.values["closed_loop_score"].estimate is None
    md = markdown_table(table)
    assert "within-5 mean (%), paper" in md and "| 87.3 |" in md and "| 37.1 ± 1.1 |" in md


def test_anchor_closed_loop_score_from_an_eval_of_the_anchor_itself(tmp_path):
    w = SweepWriter(tmp_path / "sweep")
    bc = w.stage("bc", {"seed": 0})
    w.history_done(bc, "history.jsonl", [], fit_summary(0.9))
    ppo = w.stage("ppo", {"kl_coef": 0.075}, {"anchor": bc})
    w.done(ppo)
    bc_eval = w.stage("eval", {"mode": "human-replay"}, {"policy": bc})
    w.eval_done(bc_eval, tiny_episodes("anchored", "human-replay"))
    # A PPO evaluation that names the anchor too (for the KL) is not the anchor's evaluation.
    ppo_eval = w.stage("eval", {"mode": "human-replay"}, {"policy": ppo, "anchor": bc})
    w.eval_done(ppo_eval, tiny_episodes("baseline", "human-replay"))
    w.cell("human-data/anchor=1800m/kl=0.075/seed=0", "human-data-scaling",
           {"anchor_minutes": 1800, "kl_coef": 0.075},
           {"bc": bc, "ppo": ppo, "eval/human-replay": ppo_eval})
    (row,) = anchors(load_study([w.write_plan()])).rows
    assert row.label == "30 h" and row.paper["within5"].value == pytest.approx(0.949)
    assert row.values["closed_loop_score"].estimate.mean == pytest.approx(0.75)


# ------------------------------------------------------------------ completeness


def _eval_rows(scenes: int, rollouts: int) -> list[dict]:
    return [r for i in range(scenes)
            for r in column_rows(f"s{i}", rollouts=rollouts, collision=[0] * rollouts)]


def test_tables_say_what_each_evaluation_rests_on(tmp_path):
    # Real stores mix scenes with and without an SDC: human-replay evaluates fewer scenes than
    # self-play, and the note says so per role, as a range where the cells differ.
    w = SweepWriter(tmp_path / "sweep", grids=("map-scaling",))
    for train, hr_scenes, skipped in ((10, 3, 7), (30, 1, 9)):
        ppo = w.stage("ppo", {"train_scenarios": train})
        w.history_done(ppo, "run/history.jsonl", ppo_history(kl=False))
        sp = w.stage("eval", {"mode": "self-play", "train": train}, {"policy": ppo})
        w.eval_done(sp, episodes("self-play", _eval_rows(10, 4)))
        hr = w.stage("eval", {"mode": "human-replay", "train": train}, {"policy": ppo})
        w.eval_done(hr, episodes("human-replay", _eval_rows(hr_scenes, 4)), skipped)
        w.cell(f"map/scenes={train}/kl=0/seed=0", "map-scaling", {"train_scenarios": train},
               {"ppo": ppo, "eval/self-play": sp, "eval/human-replay": hr})
    table = map_scaling(load_study([w.write_plan()]))
    assert table.notes[0] == ("Sample per cell: eval/self-play 10 scenes × 4 rollouts; "
                              "eval/human-replay 1–3 scenes × 4 rollouts (7–9 scenes without "
                              "an SDC skipped). Events at evaluation: continue at collision, "
                              "continue at off-road.")


def test_a_sweep_with_a_missing_and_a_failed_cell_is_reported_incomplete(tmp_path):
    sweep = write_tiny_sweep(tmp_path / "sweep", {"eval/self-play": "failed",
                                                  "eval/human-replay": "missing"})
    study = load_study([sweep])
    table = human_data(study)
    row = _row(table, "30 min · λ=0.075")
    assert row.seeds == 2
    assert all(v.incomplete for v in row.values.values())
    assert any("seed=1" in m and "eval/self-play" in m and "failed" in m and "log:" in m
               for m in row.missing)
    assert any("seed=1" in m and "eval/human-replay" in m and "missing" in m
               for m in row.missing)
    md = markdown_table(table)
    # Seed 0's run alone: two scenes, so its interval is marked, not printed.
    assert "25.0 [n/a: 2 scenes]†" in md and "**25.0 [n/a: 2 scenes]†**" not in md
    assert "† incomplete" in md
    report = render_report(build_report(study), "md")
    completeness = report.split("## Completeness")[1].split("###")[0]
    assert completeness.count("\n- ") == 2 and "RuntimeError: boom" in completeness
    # The IDM evaluation of seed 1 finished: that table's row is whole.
    idm = next(t for t in build_report(study).tables if t.key == "idm")
    assert not any(v.incomplete for r in idm.rows for v in r.values.values())


def test_a_changed_record_makes_its_stage_stale(tiny):
    study = load_study([tiny])
    stage = next(c for c in study.cells if c.name == ANCHORED).stage("eval/self-play")
    path = tiny / "stages" / stage.key / "out" / "eval" / "episodes.parquet"
    path.write_bytes(path.read_bytes() + b"x")
    again = next(c for c in load_study([tiny]).cells if c.name == ANCHORED)
    record = again.stage("eval/self-play")
    assert record.state == "stale" and "digest" in record.detail
    assert _row(human_data(load_study([tiny])), "30 min · λ=0.075").values[
        "sp_collision"].estimate is None


def test_two_sweeps_together(tiny, tmp_path):
    study = load_study([tiny, write_map_sweep(tmp_path / "map")])
    keys = {t.key for t in build_report(study).tables}
    assert {"human-data", "map-scaling", "anchors", "idm"} <= keys


# ------------------------------------------------------------------ renderers


def _strip_escaped(text: str) -> str:
    return text.replace(r"\{", "").replace(r"\}", "")


def test_latex_is_balanced_and_escaped(tmp_path):
    sweep = write_tiny_sweep(tmp_path / "sweep_with_under_score", {"eval/idm": "failed"})
    text = latex(build_report(load_study([sweep])))
    assert text.isascii()
    body = _strip_escaped(text)
    assert body.count("{") == body.count("}")
    for env in ("table", "tabular", "itemize"):
        assert text.count(rf"\begin{{{env}}}") == text.count(rf"\end{{{env}}}") > 0
    assert text.count("$") % 2 == 0
    # Every unescaped % starts a comment line; every _ is escaped.
    for line in text.splitlines():
        assert re.search(r"(?<!\\)_", line) is None, line
        assert re.search(r"(?<!\\)%", line) is None or line.startswith("%"), line
    # Rows have as many cells as the column spec.
    tabular = re.findall(r"\\begin\{tabular\}\{(\w+)\}(.*?)\\end\{tabular\}", text, re.S)
    for spec, rows in tabular:
        for line in rows.strip().splitlines():
            if line.endswith(r"\\"):
                assert line.count(" & ") == len(spec) - 1, line


def test_latex_escapes_specials():
    table = Table("t", "50% of a_b & {c}", (Column("x", "x #", "percent", "low"),),
                  (Row("~^\\", 1, {"x": Value(None)}),))
    text = latex_table(table)
    assert r"\caption{50\% of a\_b \& \{c\}}" in text
    assert r"\textasciitilde{}\textasciicircum{}\textbackslash{} & 1 & --" in text
    assert latex_escape("λ ± Δ") == r"$\lambda$ $\pm$ $\Delta$"


def test_csv_is_long_format_with_unscaled_numbers(tiny):
    rows = list(csv.DictReader(io.StringIO(render_report(build_report(load_study([tiny])),
                                                         "csv"))))
    hit = next(r for r in rows if r["table"] == "human-data" and r["column"] == "sp_progress"
               and r["row"] == "30 min · λ=0.075")
    assert float(hit["mean"]) == pytest.approx(0.85) and float(hit["se"]) == pytest.approx(0.15)
    assert hit["status"] == "complete" and hit["best"] == "1" and hit["n_scenarios"] == "2"
    paper = next(r for r in rows if r["table"] == "anchors" and r["column"] == "within5")
    assert float(paper["paper"]) == pytest.approx(0.873) and paper["paper_source"] == (
        "BC anchors table")


# ------------------------------------------------------------------ figures


def _labels(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def test_human_data_figure_axes_and_series(tmp_path):
    sweep = write_tiny_sweep(tmp_path / "sweep", {"eval/self-play": "failed"})
    fig = human_data_figure(load_study([sweep]))
    sp_collision, hr_collision = fig.axes[0], fig.axes[3]
    for ax in fig.axes:
        assert ax.get_xscale() == "log" and ax.get_xlabel() == "human data (minutes)"
    assert sp_collision.get_ylabel() == "self-play collision (%)"
    assert _labels(sp_collision) == ["λ=0 (no anchor)", "λ=0.075 (incomplete)"]
    assert _labels(hr_collision) == ["λ=0 (no anchor)", "λ=0.075"]
    (baseline,) = [ln for ln in sp_collision.lines if ln.get_label() == "λ=0 (no anchor)"]
    assert list(baseline.get_ydata()) == [75.0, 75.0]
    (series,) = sp_collision.containers
    assert series.lines[0].get_xdata().tolist() == [30.0]
    assert series.lines[0].get_ydata().tolist() == [25.0]


def test_map_scaling_figure_has_three_log_panels(tmp_path):
    fig = map_scaling_figure(load_study([write_map_sweep(tmp_path / "map")]))
    assert len(fig.axes) == 3
    assert [ax.get_xscale() for ax in fig.axes] == ["log"] * 3
    assert fig.axes[2].get_ylabel() == "human-replay − self-play at-fault (pp)"
    (gap,) = fig.axes[2].containers
    assert gap.lines[0].get_xdata().tolist() == [10.0, 100.0]
    assert gap.lines[0].get_ydata().tolist() == pytest.approx([25.0, 25.0])
    assert [label.get_text() for label in fig.axes[0].get_xticklabels()] == ["10", "100"]


def test_no_map_scaling_figure_before_a_self_play_evaluation_finishes(tmp_path):
    root = write_map_sweep(tmp_path / "map")
    for cell in load_study([root]).cells:
        (root / "stages" / cell.stage("eval/self-play").key / "done.json").unlink()
    assert map_scaling_figure(load_study([root])) is None


def test_delta_v_figure_ecdf_and_survival(tiny):
    fig = delta_v_figure(load_study([tiny]))
    ecdf, surv = fig.axes
    (base_ecdf, anchored_ecdf) = [ln for ln in ecdf.lines if ln.get_label() in _labels(ecdf)]
    assert base_ecdf.get_xdata().tolist() == [0.3, 10.0]
    assert base_ecdf.get_ydata().tolist() == [0.5, 1.0]
    (base_surv, _) = [ln for ln in surv.lines if ln.get_label() in _labels(surv)]
    assert base_surv.get_ydata().tolist() == [0.5, 0.0]
    assert "survival" in surv.get_ylabel() and "ECDF" in ecdf.get_ylabel()
    thresholds = sorted({ln.get_xdata()[0] for ln in ecdf.lines if ln.get_linestyle() == ":"})
    assert thresholds == pytest.approx([0.44704, 2.2352, 6.7056])


def test_anchor_and_training_curves(tiny):
    study = load_study([tiny])
    fig = anchor_curves_figure(study)
    assert [ax.get_title() for ax in fig.axes] == ["head dx", "head dy", "head dpsi"]
    (curve,) = fig.axes[1].lines
    # val_within5_1 = 0.5 + 0.1 epoch + 0.01 (tests/sweep_factory.bc_history)
    assert curve.get_ydata().tolist() == pytest.approx([61.0, 71.0, 81.0])
    fig = training_curves_figure(study)
    # One panel per configuration (lambda 0, then the anchored one with its KL twin axis).
    base_ax, anchored_ax, kl_ax = fig.axes
    assert base_ax.get_title() == "human-data-scaling: λ=0 (no anchor)"
    assert anchored_ax.get_title().startswith("human-data-scaling: ")
    assert base_ax.get_xlabel() == "agent steps" and kl_ax.get_ylabel().startswith("KL")
    # One line per seed; the lambda-0 run logs no KL, so only the anchored panel has a twin.
    assert [ln.get_label() for ln in base_ax.lines] == ["seed 0"]
    assert [ln.get_label() for ln in anchored_ax.lines] == ["seed 0"]
    assert [ln.get_linestyle() for ln in kl_ax.lines] == ["--"]
    assert kl_ax.lines[0].get_color() == anchored_ax.lines[0].get_color()
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == ["seed 0"]


def test_curves_from_todays_trainer_histories(tmp_path):
    """bc.py logs only the mean within-5 and ppo.py logs `kl_to_anchor` and a score only in
    updates where episodes ended: the figures fall back and skip the gaps."""
    w = SweepWriter(tmp_path / "sweep")
    bc = w.stage("bc", {})
    w.history_done(bc, "history.jsonl", [{"epoch": e, "train_nll": 1.0, "val_nll": 1.0,
                                          "val_top1": 0.3, "val_within5": 0.1 * e}
                                         for e in (1, 2)], fit_summary(0.8))
    ppo = w.stage("ppo", {}, {"anchor": bc})
    rows = [{"global_step": 100, "kl_to_anchor": 0.3}, {"global_step": 200, "score": 0.5,
                                                        "kl_to_anchor": 0.2},
            {"global_step": 300, "kl_to_anchor": 0.1}, {"global_step": 400, "score": 0.7}]
    w.history_done(ppo, "run/history.jsonl", rows)
    ev = w.stage("eval", {"mode": "self-play"}, {"policy": ppo})
    w.eval_done(ev, tiny_episodes("anchored", "self-play"))
    w.cell("c", "human-data-scaling", {"anchor_minutes": 10, "kl_coef": 0.075},
           {"bc": bc, "ppo": ppo, "eval/self-play": ev})
    study = load_study([w.write_plan()])
    (ax,) = anchor_curves_figure(study).axes
    assert ax.get_title() == "mean over heads"
    assert ax.lines[0].get_ydata().tolist() == pytest.approx([10.0, 20.0])
    score_ax, kl_ax = training_curves_figure(study).axes
    assert score_ax.lines[0].get_xdata().tolist() == [200.0, 400.0]
    assert kl_ax.lines[0].get_ydata().tolist() == [0.3, 0.2, 0.1]


# ------------------------------------------------------------------ command line


def test_cli_tables_and_figures(tiny, tmp_path):
    proc = spiced("report", "tables", tiny)
    assert proc.returncode == 0, proc.stderr
    assert EXPECTED_MARKDOWN.splitlines()[4] in proc.stdout
    out = tmp_path / "report"
    proc = spiced("report", "tables", tiny, "--format", "latex", "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert (out / "tables.tex").read_text().startswith("% spiced report")
    before = tree_digest(out)
    assert_clean_error(spiced("report", "tables", tiny, "--format", "latex", "--out", out),
                       "exists", "--overwrite")
    assert tree_digest(out) == before
    proc = spiced("report", "tables", tiny, "--format", "latex", "--out", out, "--overwrite")
    assert proc.returncode == 0, proc.stderr
    proc = spiced("report", "figures", tiny, "--out", out)
    assert proc.returncode == 0, proc.stderr
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == ["anchor_curves.png", "delta_v.png", "human_data_scaling.png",
                     "training_curves.png"]
    assert "no data for: map_scaling" in proc.stdout
    assert all((out / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in names)
    assert_clean_error(spiced("report", "figures", tiny, "--out", out), "exists")
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    assert_clean_error(spiced("report", "tables", tiny, "--out", blocker), "cannot write")
    assert_clean_error(spiced("report", "figures", tiny, "--out", blocker), "cannot write")


def test_cli_bad_input(tiny, tmp_path):
    assert_clean_error(spiced("report", "tables", tmp_path), "not a sweep directory")
    assert_clean_error(spiced("report", "tables", tmp_path / "nope"), "not a directory")
    assert_clean_error(spiced("report", "tables", tiny, "--format", "html"),
                       "--format", "'html' is not one of")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "sweep.json").write_text("{not json")
    assert_clean_error(spiced("report", "figures", tmp_path / "bad"), "not valid JSON")
    w = SweepWriter(tmp_path / "unfinished")
    ppo = w.stage("ppo", {"seed": 0})
    w.fail(ppo)
    w.cell("human-data/kl=0/seed=0", "human-data-scaling", {},
           {"ppo": ppo, "eval/self-play": w.stage("eval", {"mode": "self-play"})})
    before = tree_digest(w.write_plan())
    assert_clean_error(spiced("report", "tables", w.root), "no finished evaluation")
    assert_clean_error(spiced("report", "figures", w.root), "no finished evaluation")
    assert tree_digest(w.root) == before


def test_malformed_plans_are_refused(tmp_path):
    (tmp_path / "sweep.json").write_text(json.dumps({"format": 7, "cells": [], "stages": {}}))
    assert_clean_error(spiced("report", "tables", tmp_path), "unknown sweep format 7")
    for plan, message in (([], "not a sweep plan"), ({"format": 1, "stages": {}}, "`cells`"),
                          ({"format": 1, "cells": [3], "stages": {}}, "JSON object")):
        (tmp_path / "sweep.json").write_text(json.dumps(plan))
        with pytest.raises(SweepError, match=message):
            read_plan(tmp_path)


def test_stage_record_describes_itself():
    record = StageRecord("eval/idm", "abc", "eval", "failed", "boom", "/x/log.txt")
    assert record.describe() == "eval/idm (stage abc, eval) failed: boom; log: /x/log.txt"


def test_realism_single_vs_multi_and_interactive_tables(tmp_path):
    w = SweepWriter(tmp_path / "sweep", grids=("single-vs-multi",))
    for co_players in ("self-play", "human-replay"):
        ppo = w.stage("ppo", {"co_players": co_players})
        w.done(ppo)
        hr = w.stage("eval", {"mode": "human-replay"}, {"policy": ppo})
        w.eval_done(hr, tiny_episodes("anchored", "human-replay"))
        real = w.stage("eval", {"mode": "realism"}, {"policy": ppo})
        scenes = [{"scenario_id": "s0", "metametric": 0.7, "kinematic_metrics": 0.4,
                   "interactive_metrics": 0.8, "map_based_metrics": 0.9},
                  {"scenario_id": "s1", "metametric": 0.5, "kinematic_metrics": 0.4,
                   "interactive_metrics": 0.6, "map_based_metrics": 0.9}]
        skipped = 7 if co_players == "self-play" else 0
        (w.out(real) / "realism.json").write_text(json.dumps(
            {"config": "2025", "scenes": scenes, "rollouts": 32,
             "skipped_without_targets": skipped}))
        w.done(real)
        w.cell(f"single-vs-multi/{co_players}/kl=0/seed=0", "single-vs-multi",
               {"co_players": co_players},
               {"ppo": ppo, "eval/human-replay": hr, "eval/realism": real})
    study = load_study([w.write_plan()])
    labels = [r.label for r in single_vs_multi(study).rows]
    assert labels == ["single-agent (vs logs) · λ=0 (no anchor)",
                      "multi-agent (self-play) · λ=0 (no anchor)"]
    row = realism(study).rows[0]
    assert realism(study).notes[0] == ("Sample per cell: 2 scenes × 32 rollouts (0–7 scenes "
                                       "without an SDC or tracks_to_predict skipped).")
    assert row.values["metametric"].estimate.mean == pytest.approx(0.6)
    assert row.values["metametric"].estimate.se == pytest.approx(0.1)
    assert row.values["map_based_metrics"].estimate.mean == pytest.approx(0.9)
    # No human-data cells: the displacement table has no rows and the report names it absent.
    assert displacement(study).rows == ()
    assert any(a.startswith("displacement") for a in build_report(study).absent)


def test_displacement_reads_the_interactive_subset_when_planned(tiny):
    plan = json.loads((tiny / "sweep.json").read_text())
    for cell in plan["cells"]:
        cell["stages"][INTERACTIVE] = cell["stages"]["eval/human-replay"]
    (tiny / "sweep.json").write_text(json.dumps(plan))
    table = displacement(load_study([tiny]))
    assert table.notes[1].startswith("Scenes: the interactive subset")
    assert _row(table, "λ=0 (no anchor)").values["at_fault"].estimate.mean == 0.25


def test_report_header_names_revisions_and_sources(tiny):
    text = render_report(build_report(load_study([tiny])), "md")
    assert f"Sweeps: {tiny}; scale: smoke." in text
    assert "git revision synthetic (" in text


def test_an_unfinished_study_says_partial_k_of_n_in_its_header():
    partial = Report(("docs/results/small/storage",), ("small",), {}, (), (), (), (3, 5))
    assert "**partial: 3 of 5 stages done;" in markdown(partial)
    assert "% partial: 3 of 5 stages done;" in latex(partial)
    complete = Report(("s",), ("small",), {}, (), (), (), (5, 5))
    assert "partial" not in markdown(complete) and "partial" not in latex(complete)
