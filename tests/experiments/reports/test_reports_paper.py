"""The paper beside every row: its numbers appear in the rendered tables of
hand-made study records, with both scales named, and the data matches ../shared/PAPER.md."""

from __future__ import annotations

import re

import pytest

from experiments.reports import paper_numbers as paper
from experiments.reports.render import markdown_table
from experiments.reports.report import build_report
from sweeps.results import load_study
from tests.paths import SHARED
from tests.sweep_factory import (
    SweepWriter,
    episodes,
    ppo_history,
    write_map_sweep,
    write_tiny_sweep,
)

PAPER_MD = SHARED / "PAPER.md"


def _tables(study) -> dict[str, str]:
    return {t.key: markdown_table(t) for t in build_report(study).tables}


def test_the_papers_numbers_stand_beside_ours_in_the_rendered_tables(tmp_path):
    md = _tables(load_study([write_tiny_sweep(tmp_path / "sweep")]))
    human = md["human-data"]
    assert "| HR score (%) | HR score (%), paper |" in human
    # Table 1, unregularised and regularised 30 min: HR score 0.967 ± 0.006 and 0.968 ±
    # 0.006 (shown in %, as our column), HR at-fault 2.1 ± 0.5 and 0.7 ± 0.3; hero figure.
    for text in ("96.7 ± 0.6", "96.8 ± 0.6", "2.1 ± 0.5", "0.7 ± 0.3", "| 0.979 |", "| 0.994 |"):
        assert text in human, text
    assert ("Scale: ours `smoke` (the sweep's scale preset); paper: Table 1 (20B steps, WOMD, "
            "10k held-out scenes × 10 rollouts)") in human
    for text in ("| 2.09 |", "| 13.71 |", "| 8.09 |", "| 14.3 |", "| 7.5 |"):
        assert text in md["severity"], text
    for text in ("13.327 ± 0.129", "5.559 ± 0.077", "38.0 ± 2.6", "64.0 ± 3.5"):
        assert text in md["displacement"], text
    assert "| 87.3 |" in md["anchors"] and "| 36.1 |" in md["anchors"]
    assert "0.097 ± 0.002" in md["expert"] and "1.2 ± 0.2" in md["expert"]
    # The comparison of the two rows carries the paper's difference: 0.968 - 0.967 = 0.1 pp.
    comparison = md["human-data-comparisons"]
    assert "Δ HR score (pp), paper" in comparison and "| 0.1 |" in comparison
    assert "Table 1 (difference of its rows)" in comparison


def test_map_scaling_and_interactive_rows_match_the_papers_checkpoints(tmp_path):
    md = _tables(load_study([write_map_sweep(tmp_path / "map")]))
    # 10 scenes, unregularised: HR at-fault 14 %, HR collision 25.2 % (the section's text);
    # 100 scenes: the text has no number.
    map_rows = [line for line in md["map-scaling"].splitlines() if line.startswith("| 10")]
    assert "| 14 |" in map_rows[0] and "| 25.2 |" in map_rows[0]
    assert "| — |" in map_rows[1]
    w = SweepWriter(tmp_path / "interactive", grids=("map-scaling",))
    ppo = w.stage("ppo", {"train_scenarios": 10})
    w.history_done(ppo, "run/history.jsonl", ppo_history(kl=False))
    stages = {"ppo": ppo}
    for mode in ("human-replay", "idm"):
        stages[f"eval/{mode}/interactive"] = key = w.stage("eval", {"mode": mode},
                                                           {"policy": ppo})
        w.eval_done(key, episodes(mode, [{"scenario_id": "a", "collision": 1.0}]))
    w.cell("map/scenarios=10/kl=0/seed=0", "map-scaling", {"train_scenarios": 10}, stages)
    interactive = _tables(load_study([w.write_plan()]))["interactive"]
    for text in ("31.2 ± 1.0", "29.6 ± 1.0", "42.8 ± 1.1", "50.1 ± 1.1"):
        assert text in interactive, text
    assert "200 interactive validation scenes × 10" in interactive


def test_rows_the_paper_did_not_run_show_no_paper_number(tmp_path):
    w = SweepWriter(tmp_path / "sweep")
    ppo = w.stage("ppo", {"kl_coef": 0.075})
    w.done(ppo)
    hr = w.stage("eval", {"mode": "human-replay"}, {"policy": ppo})
    w.eval_done(hr, episodes("human-replay", [{"scenario_id": "a"}]))
    w.cell("human-data/anchor=2m/kl=0.075/seed=0", "human-data-scaling",
           {"anchor_minutes": 2, "kl_coef": 0.075}, {"ppo": ppo, "eval/human-replay": hr})
    (table,) = [t for t in build_report(load_study([w.write_plan()])).tables
                if t.key == "human-data"]
    assert table.rows[0].paper == {}
    assert "paper: no number (no row of these sweeps matches" in table.notes[-1]


# ------------------------------------------------------------------ transcription


def _pipe_rows(text: str, heading: str) -> list[list[str]]:
    """The body rows (after header and rule) of the first Markdown table after `heading`."""
    block: list[str] = []
    for line in text.split(heading, 1)[1].splitlines():
        if line.startswith("|"):
            block.append(line)
        elif block:
            break
    return [[c.strip() for c in line.strip("|").split("|")] for line in block[2:]]


def _number(cell: str) -> tuple[float, float | None]:
    numbers = [float(x) for x in re.findall(r"-?\d+\.?\d*", cell)]
    return numbers[0], numbers[1] if len(numbers) > 1 else None


def _check(held: paper.PaperValue, cell: str, percent: bool) -> None:
    value, se = _number(cell)
    scale = 100.0 if percent else 1.0
    assert held.value * scale == pytest.approx(value, abs=1e-9), (held, cell)
    if se is not None:
        assert held.se * scale == pytest.approx(se, abs=1e-9), (held, cell)


MINUTES = {"none": None, "10 min": 10.0, "30 min": 30.0, "3 h": 180.0, "30 h": 1800.0}


@pytest.mark.skipif(not PAPER_MD.is_file(), reason=f"{PAPER_MD} is not here")
def test_the_data_matches_paper_md():
    text = PAPER_MD.read_text()
    rows = [r for r in _pipe_rows(text, "## Table 1") if r[1] in ("unreg.", "reg.")]
    assert len(rows) == 5
    for demos, _, *cells in rows:
        held = paper.TABLE1[MINUTES[demos]]
        for key, cell in zip(paper.TABLE1_COLUMNS, cells, strict=True):
            _check(held[key], cell, key != "hr_score")
    for method, *cells in _pipe_rows(text, "## Table 2"):
        held = paper.TABLE2[None if method == "unreg." else 30.0]
        for key, cell in zip(paper.TABLE2_COLUMNS, cells, strict=True):
            _check(held[key], cell, key == "at_fault")
    maps = {"10": 10, "100": 100, "1k": 1000, "10k": 10000, "50k": 50000}
    interactive = _pipe_rows(text, "## Interactive evaluation")
    assert len(interactive) == len(paper.INTERACTIVE) == 19
    for m, anchor, *cells in interactive:
        held = paper.INTERACTIVE[(maps[m], None if anchor == "unreg." else MINUTES[anchor])]
        for key, cell in zip(paper.INTERACTIVE_COLUMNS, cells, strict=True):
            _check(held[key], cell, key not in ("hr_score", "idm_score"))
    hours = {"0.2": 10.0, "0.5": 30.0, "3.0": 180.0, "30.0": 1800.0}
    for h, top1, within5, loss, *closed in _pipe_rows(text, "## BC anchors"):
        held = paper.ANCHORS[hours[h]]
        _check(held["top1"], top1, True)
        _check(held["within5"], within5, True)
        assert paper.ANCHOR_LOSS[hours[h]] == float(loss)
        for key, cell in zip(paper.ANCHOR_COLUMNS[2:], closed, strict=True):
            _check(held[key], cell, False)
    for method, events, *cells in _pipe_rows(text, "## Collision severity"):
        held = paper.SEVERITY[None if method == "unreg." else 30.0]
        assert held["events"].value == float(events.split()[0])
        for key, cell in zip(paper.SEVERITY_COLUMNS[1:], cells, strict=True):
            _check(held[key], cell, key.startswith("share"))
    for kind, *cells in _pipe_rows(text, "## Inferred expert"):
        for key, cell in zip(paper.EXPERT_COLUMNS, cells, strict=True):
            _check(paper.EXPERT[kind][key], cell, key in ("route_progress", "collision",
                                                           "offroad"))
