"""The convention-switch table and figure on a hand-made study: per-seed shares with their
episode intervals, per-lambda spread across seeds and the seeds mostly on the right."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from experiments.evaluation.driving_sides import summarise_shares
from experiments.reports.beyond_convention import (
    GRID,
    HUMAN_REPLAY_ROLE,
    SIDE_ROLE,
    convention_figure,
    convention_table,
)
from experiments.reports.records import CellRecord, StageRecord, Study


class Reader:
    def __init__(self, metrics: dict, episodes: dict):
        self._metrics, self._episodes = metrics, episodes

    def metrics(self, stage):
        return self._metrics.get(stage.key, {})

    def episodes(self, stage):
        return self._episodes[stage.key]


def _cell(kl: float, seed: int, shares: list[float] | None, faults: list[int]):
    side = StageRecord(SIDE_ROLE, f"side-{kl}-{seed}", "eval",
                       "done" if shares is not None else "missing")
    replay = StageRecord(HUMAN_REPLAY_ROLE, f"hr-{kl}-{seed}", "eval", "done")
    cell = CellRecord(f"convention/kl={kl:g}/seed={seed}", GRID,
                      {"kl_coef": kl, "seed": seed}, "tiny",
                      {SIDE_ROLE: side, HUMAN_REPLAY_ROLE: replay})
    metrics = {side.key: {"driving_side": summarise_shares(shares or [], 1.0, 1.0)}}
    episodes = {replay.key: pd.DataFrame({
        "scenario_id": [f"s{i}" for i in range(len(faults))],
        "at_fault_collision": [float(f) for f in faults]})}
    return cell, metrics, episodes


def _study(specs) -> Study:
    cells, metrics, episodes = [], {}, {}
    for spec in specs:
        cell, m, e = _cell(*spec)
        cells.append(cell)
        metrics.update(m)
        episodes.update(e)
    return Study(("x",), tuple(cells), (), Reader(metrics, episodes))


def test_rows_per_seed_and_across_seeds():
    study = _study([(0.0, 0, [1.0, 1.0, 0.0, 1.0], [0, 1, 0, 0]),
                    (0.0, 1, [0.0, 0.0, 0.0, 1.0], [0, 0, 0, 0]),
                    (0.075, 0, [1.0, 1.0, 1.0, 1.0], [0, 0, 0, 0]),
                    (0.075, 1, None, [1, 0, 0, 0])])
    table = convention_table(study)
    labels = [r.label for r in table.rows]
    assert labels == ["λ=0 (no anchor) · seed 0", "λ=0 (no anchor) · seed 1",
                      "λ=0 (no anchor) · across seeds", "λ=0.075 (reference anchor) · seed 0",
                      "λ=0.075 (reference anchor) · seed 1",
                      "λ=0.075 (reference anchor) · across seeds"]
    seed0 = table.rows[0].values["right_share"].estimate
    se = math.sqrt(0.25) / 2  # sd of (1, 1, 0, 1) is 0.5, over 4 episodes
    assert seed0.mean == pytest.approx(0.75) and seed0.se == pytest.approx(se)
    assert seed0.ci95 == pytest.approx((0.75 - 1.96 * se, 1.0))
    assert table.rows[0].values["hr_at_fault"].estimate.mean == pytest.approx(0.25)
    across = table.rows[2].values
    assert across["right_share"].estimate.mean == pytest.approx(0.5)
    assert across["seed_sd"].estimate.mean == pytest.approx(math.sqrt(0.125))
    assert across["right_seeds"].estimate.mean == 1
    anchored = table.rows[5].values
    assert anchored["right_share"].incomplete and anchored["right_seeds"].estimate.mean == 1
    assert table.rows[4].missing and table.rows[4].values["right_share"].estimate is None


def test_figure_only_with_shares():
    assert convention_figure(_study([(0.0, 0, None, [0])])) is None
    fig = convention_figure(_study([(0.0, 0, [1.0, 0.0], [0]), (0.075, 0, [1.0], [0])]))
    assert fig is not None and len(fig.axes[0].lines) >= 1
