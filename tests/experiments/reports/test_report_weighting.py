"""Reports under the evaluation protocol of DESIGN section 7: agent-weighted and paired
estimates by hand, tables that say their weighting, event behaviour and stand-in counts, and the
tables the sweep's interactive-subset and inferred-expert-replay stages fill."""

from __future__ import annotations

import pytest

from experiments.reports.layouts import expert_replay, interactive, map_scaling
from experiments.reports.report import build_report
from experiments.reports.stats import clustered_mean, paired_gap
from sweeps.results import load_study
from tests.sweep_factory import SweepWriter, column_rows, episodes, ppo_history, write_tiny_sweep


def frame(rows: list[dict]):
    return episodes("human-replay", rows).to_pandas()


def _eval_rows(scenes: int, rollouts: int) -> list[dict]:
    return [r for i in range(scenes)
            for r in column_rows(f"s{i}", rollouts=rollouts, collision=[0] * rollouts)]


@pytest.fixture
def tiny(tmp_path):
    return write_tiny_sweep(tmp_path / "sweep")


def test_safe_task_completion_is_derived_for_old_records():
    f = frame([{"scenario_id": "s0", "goal_reached": 1.0, "at_fault_collision": 0.0},
               {"scenario_id": "s0", "goal_reached": 1.0, "at_fault_collision": 1.0},
               {"scenario_id": "s1", "goal_reached": 0.0, "at_fault_collision": 1.0}])
    f = f.drop(columns=[c for c in f.columns if c == "safe_task_completion"])
    # completion 2/3 - at-fault 2/3 = 0, per agent 1, 0, -1
    assert clustered_mean(f, "safe_task_completion").mean == pytest.approx(0.0)


def test_paired_gap_pooled_with_unequal_scene_sizes():
    # first: a 0, 0 (2 agents), b 1; second: a 1, b 1, 1, 1 (3 agents).
    first = frame([{"scenario_id": "a", "collision": 0.0}] * 2
                  + [{"scenario_id": "b", "collision": 1.0}])
    second = frame([{"scenario_id": "a", "collision": 1.0}]
                   + [{"scenario_id": "b", "collision": 1.0}] * 3)
    est = paired_gap(first, second, "collision")
    # r1 = 1/3, r2 = 1: gap 2/3. Influences: second a (1 - 1)/4 = 0, b (3 - 3)/4 = 0;
    # first a (0 - 2/3)/3 = -2/9, b (1 - 1/3)/3 = 2/9; differences 2/9, -2/9:
    # se = sqrt(2 * 8/81) = 4/9.
    assert est.mean == pytest.approx(2 / 3) and est.se == pytest.approx(4 / 9)


def test_every_table_says_its_weighting(tiny):
    for weighting, words in (("agents", "pooled over agent episodes"),
                             ("scenes", "mean of scene means")):
        report = build_report(load_study([tiny]), weighting)
        for table in report.tables:
            assert any(n.startswith("Weighting:") for n in table.notes), table.key
        human = next(t for t in report.tables if t.key == "human-data")
        assert f"Weighting: {weighting}, {words}" in human.notes[0]


def test_tables_count_the_scenes_on_a_stand_in_ego_and_the_event_behaviour(tmp_path):
    w = SweepWriter(tmp_path / "sweep", grids=("map-scaling",))
    ppo = w.stage("ppo", {"train_scenarios": 10})
    w.history_done(ppo, "run/history.jsonl", ppo_history(kl=False))
    hr = w.stage("eval", {"mode": "human-replay"}, {"policy": ppo})
    w.eval_done(hr, episodes("human-replay", _eval_rows(3, 2)), 0,
                {"stand_in_sdc_scenes": 2, "collision_behaviour": "remove",
                 "offroad_behaviour": "stop"})
    sp = w.stage("eval", {"mode": "self-play"}, {"policy": ppo})
    w.eval_done(sp, episodes("self-play", _eval_rows(3, 2)), 0,
                {"collision_behaviour": "remove", "offroad_behaviour": "stop"})
    w.cell("map/scenes=10/kl=0/seed=0", "map-scaling", {"train_scenarios": 10},
           {"ppo": ppo, "eval/self-play": sp, "eval/human-replay": hr})
    table = map_scaling(load_study([w.write_plan()]))
    assert table.notes[0] == ("Sample per cell: eval/self-play 3 scenes × 2 rollouts; "
                              "eval/human-replay 3 scenes × 2 rollouts (2 scenes on a stand-in "
                              "ego). Events at evaluation: remove at collision, stop at "
                              "off-road.")


def test_expert_and_interactive_tables_read_their_stages(tmp_path):
    w = SweepWriter(tmp_path / "sweep", grids=("map-scaling",))
    ppo = w.stage("ppo", {"train_scenarios": 10})
    w.history_done(ppo, "run/history.jsonl", ppo_history(kl=False))
    stages = {"ppo": ppo}
    for mode in ("expert-discrete", "expert-continuous"):
        stages[f"eval/{mode}"] = key = w.stage("eval", {"mode": mode})
        ade = [0.1, 0.3] if mode == "expert-discrete" else [0.0, 0.002]
        w.eval_done(key, episodes(mode, [{"scenario_id": "a", "ade": ade[0]},
                                         {"scenario_id": "b", "ade": ade[1]},
                                         {"scenario_id": "b", "ade": ade[1]}]))
    for mode in ("human-replay", "idm"):
        stages[f"eval/{mode}/interactive"] = key = w.stage("eval", {"mode": mode, "top": 2},
                                                           {"policy": ppo})
        w.eval_done(key, episodes(mode, [{"scenario_id": "a", "collision": 1.0},
                                         {"scenario_id": "b", "collision": 0.0}]))
    w.cell("map/scenes=10/kl=0/seed=0", "map-scaling", {"train_scenarios": 10}, stages)
    study = load_study([w.write_plan()])
    rows = {r.label: r for r in expert_replay(study).rows}
    # Pooled over SDC episodes: (0.1 + 0.3 + 0.3) / 3.
    assert rows["inferred discrete actions"].values["ade"].estimate.mean == pytest.approx(0.7 / 3)
    assert rows["inferred continuous actions"].values["ade"].estimate.mean == pytest.approx(
        0.004 / 3)
    (row,) = interactive(study).rows
    assert row.values["idm_collision"].estimate.mean == 0.5
    assert row.values["hr_collision"].estimate.mean == 0.5
