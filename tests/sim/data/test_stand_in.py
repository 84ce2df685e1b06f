"""The stand-in ego of scenes without an SDC flag: the rule on hand-built scenes, the store's
`sdc_source` column (and stores from before it), and the real store of ../shared/data (that
part skips cleanly without it)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pyarrow.parquet as pq
import pytest

from experiments.evaluation.evaluate import evaluate_checkpoint
from experiments.pipeline.specs import EvalSpec
from sim.data.importer import import_scenarios
from sim.data.stand_in import fully_valid_vehicles, stand_in_ego, with_stand_in_ego
from sim.data.store import ScenarioStore, write_store
from sim.realism.metric import evaluated_agent_indices
from tests.paths import SHARED_DATA
from tests.sim_fixtures import Track, make_scenario, straight_road, straight_track

DATA = SHARED_DATA


def _scene(sdc_index: int = -1):
    """Agent 0: a vehicle 30 m from the centre, driving 90 m. 1: a parked vehicle at the centre.
    2: a pedestrian at the centre, walking. 3: a vehicle 5 m from the centre, driving, valid
    from step 0 to 60 only. 4: a vehicle 12 m from the centre, driving, valid at every step.
    The centre of the agents' bounding box at step 10 is at x = 0."""
    tracks = [straight_track(-30.0 - 10.0, -2.0, 0.0, 10.0),
              straight_track(0.0, 2.0, 0.0, 0.0),
              straight_track(0.0 - 1.0, 4.0, 0.0, 1.0),
              straight_track(5.0 - 6.0, -2.0, 0.0, 6.0),
              straight_track(12.0 - 6.0, 2.0, 0.0, 6.0),
              straight_track(30.0, 2.0, 0.0, 0.0)]
    tracks[2] = dataclasses.replace(tracks[2], agent_type=2)
    valid = tracks[3].valid.copy()
    valid[61:] = False
    tracks[3] = dataclasses.replace(tracks[3], valid=valid)
    return make_scenario(tracks, straight_road(), sdc_index=sdc_index, scenario_id="stand-in")


def test_rule_prefers_the_fully_valid_moving_vehicle_nearest_the_centre():
    s = _scene()
    # Candidates (vehicles valid at steps 0 and 10 travelling >= 10 m): 0, 3, 4; valid at every
    # step: 0 and 4; nearest the centre: 4 (12 m) before 0 (30 m). 3 is nearer but its log ends.
    assert stand_in_ego(s) == 4
    chosen = with_stand_in_ego(s)
    assert (chosen.sdc_index, chosen.sdc_source, chosen.sdc_stand_in) == (4, "stand-in", True)
    assert fully_valid_vehicles(s).tolist() == [0, 1, 4, 5]


def test_partly_valid_candidates_count_only_when_no_candidate_is_fully_valid():
    s = _scene()
    valid = s.valid.copy()
    valid[[0, 4], 80:] = False
    assert stand_in_ego(dataclasses.replace(s, valid=valid)) == 3


def test_flagged_sdc_is_kept_and_a_scene_without_candidates_keeps_none():
    flagged = _scene(sdc_index=1)
    assert with_stand_in_ego(flagged) is flagged and flagged.sdc_source == "logged"
    parked = make_scenario([straight_track(0.0, 2.0, 0.0, 0.0), Track(
        *[np.zeros(91)] * 3, np.ones(91, bool))], sdc_index=-1)
    assert stand_in_ego(parked) == -1
    assert with_stand_in_ego(parked).sdc_source == "none"


def test_store_keeps_the_sdc_source_and_reads_stores_from_before_the_column(tmp_path):
    scenes = [with_stand_in_ego(dataclasses.replace(_scene(), scenario_id="a")),
              dataclasses.replace(_scene(sdc_index=1), scenario_id="b"),
              dataclasses.replace(_scene(), scenario_id="c")]
    manifest = write_store(scenes, tmp_path / "store", fractions=(1.0, 0.0, 0.0))
    assert manifest["counts"]["scenarios_with_stand_in_sdc"] == 1
    assert manifest["counts"]["scenarios_with_logged_sdc"] == 1
    store = ScenarioStore(tmp_path / "store")
    back = {s.scenario_id: s for s in store.read_split("train")}
    assert {k: s.sdc_source for k, s in back.items()} == {"a": "stand-in", "b": "logged",
                                                          "c": "none"}
    assert all(back[s.scenario_id].equals(s) for s in scenes)
    # A store written before the column existed: a flagged SDC reads as the source's own.
    for entry in store.manifest["splits"]["train"]["files"]:
        path = tmp_path / "store" / entry["file"]
        pq.write_table(pq.read_table(path).drop(["sdc_source"]), path)
    old = {s.scenario_id: s for s in ScenarioStore(tmp_path / "store").read_split("train")}
    assert {k: s.sdc_source for k, s in old.items()} == {"a": "logged", "b": "logged",
                                                         "c": "none"}


def test_realism_evaluates_the_stand_in_and_the_fully_valid_vehicles():
    s = with_stand_in_ego(_scene())
    assert evaluated_agent_indices(s).tolist() == [0, 1, 4, 5]
    logged = dataclasses.replace(_scene(sdc_index=4))
    assert evaluated_agent_indices(logged).tolist() == [4]


@pytest.mark.shared_data
@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is absent")
def test_real_store_gives_most_scenes_an_ego_and_human_replay_skips_none(tmp_path):
    import_scenarios([DATA], tmp_path / "real")
    store = ScenarioStore(tmp_path / "real")
    counts = store.counts
    assert counts["scenarios"] == 78
    assert counts["scenarios_with_sdc"] >= 60
    assert counts["scenarios_with_logged_sdc"] == 12
    assert (counts["scenarios_with_logged_sdc"] + counts["scenarios_with_stand_in_sdc"]
            == counts["scenarios_with_sdc"])
    womd = [s for s in store.read(store.ids()) if s.source == "womd"]
    assert womd and all(s.sdc_source == "logged" for s in womd)
    result = evaluate_checkpoint("random", tmp_path / "real",
                                 EvalSpec(episode_steps=5, sdc_scenes_only=True))
    assert result["skipped_without_sdc"] == 0
    assert result["scenarios"] == len(store.ids("test"))
    assert result["stand_in_sdc_scenes"] > 0
